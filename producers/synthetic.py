"""Synthetic missions: a test and demo data source, not a simulator.

Writes a store that looks like a recorded mission (Detection, Prediction, Outcome and,
optionally, Trajectory segments) without pybullet, so reports, replays and benchmarks
can be exercised at any size:

- σ per the paper's eq. 8: σ_k = |N(0, s_k²)|, s = [.015, .015, .015, .04, .04, .04]
  (m for x y z, rad for roll pitch yaw);
- the estimation offset per eq. 9 (δ_k ~ N(0, σ_k²)) and the estimate per eq. 10;
- the outcome from the offset by a *stand-in* rule (not physics): a normalised offset
  ``d = ‖δ / tol‖`` decides a missed grasp (translation dominated), a tipped or
  inaccurately placed part (rotation dominated), and a few parts drop in transport at
  random. Success therefore falls with Σσ, and σ alone carries only part of the
  information (as in the paper: ~64 % successes, ~67 % prequential accuracy);
- predictions prequentially (predict before learn) with river's ``GaussianNB``
  (``engine="river"``), or with a vectorised numpy re-implementation of the same
  formulas (``engine="numpy"``, for million-interaction benchmarks; it matches river to
  ~1e-9 in P(success), see tests). The first interaction is ``untrained`` and while only
  one class has been seen the status is ``one_class``; both carry null probabilities.

Deterministic for a given ``seed``. Interaction ids are 1..n in mission order.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from imrisk.consumers.core.prequential import prequential_numpy, prequential_river
from imrisk.schemas.vocabulary import PAPER_XI0_POSE, S_EQ8
from imrisk.schemas import SCHEMA_VERSION, SIGMA_NAMES, arrow_schema, from_table
from imrisk.storage.layout import mission_dir, segment_name

__all__ = [
    "S_PAPER", "XI0_POSE", "THRESHOLD_M", "ROT_PENALTY_M_PER_RAD", "COST_OF_FAILURE", "SyntheticMission",
    "sample_sigma", "sample_outcomes", "mission_tables",
    "mission_events", "write_tables", "write_mission", "MODES",
]

S_PAPER = np.array(S_EQ8)
XI0_POSE = PAPER_XI0_POSE  # the paper's ξ₀: roll 0, pitch −π, yaw 0
THRESHOLD_M = 0.05  # f_a acceptance radius (eq. 6)
ROT_PENALTY_M_PER_RAD = 0.10
COST_OF_FAILURE = 10.0
MODES = ("none", "missed_grasp", "dropped", "inaccurate", "tipped")
MODEL_KEY = "pump-part/pick-place/panda-sim"
# Stand-in tolerances of the grasp/placement (m, m, m, rad, rad, rad): an offset of one
# tolerance in every axis at once is a normalised offset d = sqrt(6).
_TOL = np.array([0.010, 0.018, 0.014, 0.09, 0.09, 0.12])
_D_FAIL = 2.2
_P_DROP = 0.05
_HOME_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04, 0.04])
_GRASP_Q = np.array([0.08, 0.35, 0.0, -2.05, 0.0, 2.40, 0.87, 0.04, 0.04])
_PLACE_Q = np.array([0.35, 0.55, 0.0, -1.75, 0.0, 2.30, 2.44, 0.02, 0.02])


@dataclass(frozen=True)
class SyntheticMission:
    """The arrays behind a synthetic mission (row i = interaction i + 1)."""

    sigma: np.ndarray          # (n, 6)
    offset: np.ndarray         # (n, 6) δ of eq. 9
    success: np.ndarray        # (n,) bool
    failure_mode: np.ndarray   # (n,) str
    p_success: np.ndarray      # (n,) float, NaN where status != ok
    status: np.ndarray         # (n,) str


def sample_sigma(rng: np.random.Generator, n: int) -> np.ndarray:
    """Eq. 8: σ_k = |N(0, s_k²)| per interaction (n, 6)."""
    return np.abs(rng.normal(0.0, S_PAPER, size=(n, 6)))


def sample_outcomes(rng: np.random.Generator, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 9 offsets and the stand-in outcome rule → (offset, success, failure_mode)."""
    n = len(sigma)
    offset = rng.normal(0.0, 1.0, size=(n, 6)) * sigma
    z = offset / _TOL
    d_t = np.sqrt((z[:, :3] ** 2).sum(axis=1))
    d_r = np.sqrt((z[:, 3:] ** 2).sum(axis=1))
    d = np.sqrt(d_t ** 2 + d_r ** 2)
    fail = d > _D_FAIL
    drop = (~fail) & (rng.random(n) < _P_DROP + 0.1 * np.clip(d / _D_FAIL, 0, 1) ** 2)
    mode = np.full(n, "none", dtype=object)
    trans = fail & (d_t >= d_r)
    mode[trans & (d > 1.25 * _D_FAIL)] = "missed_grasp"
    mode[trans & (d <= 1.25 * _D_FAIL)] = "inaccurate"
    rot = fail & (d_t < d_r)
    mode[rot & (np.abs(z[:, 3]) + np.abs(z[:, 4]) > np.abs(z[:, 5]))] = "tipped"
    mode[rot & (np.abs(z[:, 3]) + np.abs(z[:, 4]) <= np.abs(z[:, 5]))] = "inaccurate"
    mode[drop] = "dropped"
    success = mode == "none"
    return offset, success, mode


# ----------------------------------------------------------------------------- prequential GNB

def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) quaternions in (x, y, z, w) order."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def _rotvec_quat(v: np.ndarray) -> np.ndarray:
    ang = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = np.where(ang > 0, v / np.where(ang > 0, ang, 1.0), 0.0)
    q = np.concatenate([axis * np.sin(ang / 2), np.cos(ang / 2)], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    qv = np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], axis=-1)
    qc = q * np.array([-1, -1, -1, 1.0])
    return _quat_mul(_quat_mul(q, qv), qc)[..., :3]


def _compose(pose: np.ndarray, delta6: np.ndarray) -> np.ndarray:
    """pose (7,) or (n,7) ∘ T(δ) with δ = (dx dy dz in the object frame, rotation vector)."""
    pose = np.broadcast_to(pose, delta6.shape[:-1] + (7,))
    pos = pose[..., :3] + _rotate(pose[..., 3:], delta6[..., :3])
    q = _quat_mul(pose[..., 3:], _rotvec_quat(delta6[..., 3:]))
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.concatenate([pos, q], axis=-1)


def _angle_between(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    dot = np.abs((qa * qb).sum(axis=-1))
    return 2 * np.arccos(np.clip(dot, -1.0, 1.0))


# ----------------------------------------------------------------------------- tables

def _mission_arrays(n: int, seed: int, engine: str) -> SyntheticMission:
    rng = np.random.default_rng(seed)
    sigma = sample_sigma(rng, n)
    offset, success, mode = sample_outcomes(rng, sigma)
    pred = prequential_river if engine == "river" else prequential_numpy
    p, status = pred(sigma, success)
    return SyntheticMission(sigma, offset, success, mode, p, status)


def _envelope(source: str, mission_id: str, n: int, t0_ns: int, dt_ns: int, lag_ns: int) -> dict[str, pa.Array]:
    ids = np.arange(1, n + 1, dtype=np.uint64)
    return {"source": pa.array([source] * n, pa.string()), "seq": pa.array(ids, pa.uint64()),
            "mission_id": pa.array([mission_id] * n, pa.string()), "interaction_id": pa.array(ids, pa.uint64()),
            "t_ns": pa.array(t0_ns + lag_ns + dt_ns * np.arange(n, dtype=np.int64), pa.int64()),
            "schema_version": pa.array(np.full(n, SCHEMA_VERSION, dtype=np.uint16), pa.uint16())}


def _table(kind: str, cols: dict[str, pa.Array]) -> pa.Table:
    """The columns given, nulls for the nullable ones not given (e.g. v2's real-operation fields)."""
    schema = arrow_schema(kind)
    n = len(cols["seq"])
    return pa.Table.from_arrays([cols[f.name] if f.name in cols or not f.nullable else pa.nulls(n, f.type)
                                 for f in schema], schema=schema)


def _pose_cols(prefix: str, poses: np.ndarray) -> dict[str, pa.Array]:
    names = ("x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")
    return {prefix + nm: pa.array(poses[:, k], pa.float64()) for k, nm in enumerate(names)}


def _trajectory_columns(true_pose: np.ndarray, end_pose: np.ndarray, mode: np.ndarray,
                        samples: int, rng: np.random.Generator) -> dict[str, pa.Array]:
    n = len(true_pose)
    t = np.linspace(0.0, 4.0, samples)                 # s since task start
    u = t / t[-1]
    # joints: home → grasp (0..0.35) → close (0.35..0.45) → place (0.45..0.8) → open, retreat
    q = np.empty((samples, 9))
    for k, uk in enumerate(u):
        if uk < 0.35:
            q[k] = _HOME_Q + (_GRASP_Q - _HOME_Q) * (uk / 0.35)
        elif uk < 0.45:
            q[k] = _GRASP_Q
            q[k, 7:] = 0.04 - 0.02 * (uk - 0.35) / 0.10
        elif uk < 0.8:
            q[k] = _GRASP_Q + (_PLACE_Q - _GRASP_Q) * ((uk - 0.45) / 0.35)
        else:
            q[k] = _PLACE_Q
            q[k, 7:] = 0.02 + 0.02 * min(1.0, (uk - 0.8) / 0.1)
    carry = np.clip((u - 0.45) / 0.35, 0.0, 1.0)       # fraction of transport done
    flat_q = np.tile(q.ravel(), n)
    jitter = rng.normal(0, 0.01, size=(n, 1, 9))
    jitter[..., 7:] = 0
    flat_q = (flat_q.reshape(n, samples, 9) + jitter).ravel()
    w = np.where((mode == "missed_grasp")[:, None], 0.0, carry[None, :])           # (n, samples)
    w = np.where((mode == "dropped")[:, None], np.minimum(w, 0.6) / 0.6, w)
    pos = true_pose[:, None, :3] + w[..., None] * (end_pose[:, None, :3] - true_pose[:, None, :3])
    quat = np.where(w[..., None] < 0.5, true_pose[:, None, 3:], end_pose[:, None, 3:])
    obj = np.concatenate([pos, quat], axis=-1)
    offsets = pa.array(np.arange(0, (n + 1) * samples, samples, dtype=np.int32))
    q_list = pa.FixedSizeListArray.from_arrays(pa.array(flat_q, pa.float64()), 9)
    p_list = pa.FixedSizeListArray.from_arrays(pa.array(obj.ravel(), pa.float64()), 7)
    return {"t_s": pa.ListArray.from_arrays(offsets, pa.array(np.tile(t, n), pa.float64())),
            "q_rad": pa.ListArray.from_arrays(offsets, q_list),
            "object_pose": pa.ListArray.from_arrays(offsets, p_list)}


def mission_tables(mission_id: str = "m-synthetic", n: int = 1000, seed: int = 0, *,
                   engine: Literal["river", "numpy"] = "river", trajectories: bool = False,
                   samples_per_interaction: int = 60, t0_ns: int = 1_765_000_000_000_000_000) -> dict[str, pa.Table]:
    """A synthetic mission as Arrow tables with the contract schemas, by kind.

    Sources: ``perception-1`` (detections), ``predictor-1``, ``sim-1`` (outcomes and
    trajectories); seq = interaction_id = 1..n; interactions 5 s apart.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    a = _mission_arrays(n, seed, engine)
    rng = np.random.default_rng([seed, 1])
    xi0 = np.array(XI0_POSE)
    true_pose = np.broadcast_to(xi0, (n, 7)).copy()
    est = _compose(xi0, a.offset)
    desired = _compose(xi0, np.array([0.2, 0, 0, 0, 0, np.pi / 2]))
    desired_n = np.broadcast_to(desired, (n, 7))
    # end pose: near the target on success; by failure mode otherwise
    noise = rng.normal(0, 0.008, size=(n, 6))
    noise[:, 3:] *= 0.5
    end = _compose(desired, noise)
    m = a.failure_mode
    end[m == "missed_grasp"] = _compose(xi0, noise[m == "missed_grasp"] * 0.2)
    drop = m == "dropped"
    end[drop, :3] = 0.5 * (xi0[:3] + desired[:3]) + noise[drop, :3] * 5
    end[drop, 2] = xi0[2]
    inacc = m == "inaccurate"
    end[inacc] = _compose(desired, np.c_[rng.uniform(0.06, 0.10, inacc.sum()), noise[inacc, 1:]])
    tip = m == "tipped"
    end[tip] = _compose(desired, np.c_[noise[tip, :3], np.full(tip.sum(), np.pi / 2), noise[tip, 4:]])
    fa = np.linalg.norm(end[:, :3] - desired[:3], axis=1) + ROT_PENALTY_M_PER_RAD * _angle_between(end[:, 3:], desired[3:])
    # keep f_a consistent with the label (a stand-in, not physics)
    fa = np.where(a.success, np.minimum(fa, THRESHOLD_M * 0.99), np.maximum(fa, THRESHOLD_M * 1.01))

    dt = 5_000_000_000
    det = _envelope("perception-1", mission_id, n, t0_ns, dt, 0)
    det.update({"object_key": pa.array(["pump-part"] * n), "task_key": pa.array(["pick-place"] * n),
                "config_key": pa.array(["panda-sim"] * n), **_pose_cols("est_", est)})
    det.update({nm: pa.array(a.sigma[:, k], pa.float64()) for k, nm in enumerate(SIGMA_NAMES)})
    det.update({"covariance": pa.nulls(n, arrow_schema("detection").field("covariance").type),
                "n_candidates": pa.array(np.zeros(n, dtype=np.uint32)), "perception": pa.array(["sampled"] * n),
                "frame_id": pa.array(["world"] * n)})

    ok = a.status == "ok"
    pf = 1.0 - a.p_success
    rec = np.where(~ok, "re-observe", np.where(pf < 0.4, "proceed", np.where(pf > 0.7, "abort", "re-observe")))
    pred = _envelope("predictor-1", mission_id, n, t0_ns, dt, 1_000_000)
    pred.update({
        "detection_source": pa.array(["perception-1"] * n), "detection_seq": pa.array(np.arange(1, n + 1, dtype=np.uint64)),
        "model_key": pa.array([MODEL_KEY] * n), "model_version": pa.array(np.arange(n, dtype=np.uint64)),
        "status": pa.array(a.status.astype(str)),
        "p_success": pa.array(a.p_success, pa.float64(), mask=~ok), "p_failure": pa.array(pf, pa.float64(), mask=~ok),
        "p_success_calibrated": pa.nulls(n, pa.float64()), "ood_score": pa.nulls(n, pa.float64()),
        "ood_flag": pa.array(np.zeros(n, dtype=bool)),
        "expected_cost": pa.array(pf * COST_OF_FAILURE, pa.float64(), mask=~ok),
        "recommendation": pa.array(rec.astype(str)),
        "reason": pa.array(np.where(ok, "synthetic", "no usable model yet").astype(str)),
        "protocol": pa.array(["prequential"] * n)})

    out = _envelope("sim-1", mission_id, n, t0_ns, dt, 3_000_000_000)
    out.update({"success": pa.array(a.success), "failure_mode": pa.array(m.astype(str)),
                "fa_distance_m": pa.array(fa, pa.float64()), **_pose_cols("end_", end),
                **_pose_cols("desired_", np.ascontiguousarray(desired_n)), **_pose_cols("true_", true_pose),
                "sim_steps": pa.array(np.full(n, 1450, dtype=np.uint32)), "worker": pa.array(["synthetic"] * n)})
    tables = {"detection": _table("detection", det), "prediction": _table("prediction", pred),
              "outcome": _table("outcome", out)}
    if trajectories:
        tr = _envelope("sim-1", mission_id, n, t0_ns, dt, 3_000_000_000)
        tr.update(_trajectory_columns(true_pose, end, m, samples_per_interaction, rng))
        tables["trajectory"] = _table("trajectory", tr)
    return tables


def mission_events(mission_id: str = "m-synthetic", n: int = 1000, seed: int = 0, **kw) -> dict[str, list]:
    """The same mission as event values (`imrisk.schemas` dataclasses), by kind."""
    return {kind: from_table(t, kind) for kind, t in mission_tables(mission_id, n, seed, **kw).items()}


def write_tables(store: str | Path, mission_id: str, tables: dict[str, pa.Table], segment_rows: int = 100_000) -> list[Path]:
    """Write tables as immutable store segments (temp name + rename), split every `segment_rows`."""
    paths = []
    for kind, table in tables.items():
        d = mission_dir(store, kind, mission_id)
        d.mkdir(parents=True, exist_ok=True)
        for start in range(0, table.num_rows, segment_rows):
            part = table.slice(start, segment_rows)
            seqs = part.column("seq").to_numpy()
            source = part.column("source")[0].as_py()
            path = d / segment_name(source, int(seqs[0]), int(seqs[-1]))
            tmp = d / f".{path.name}.tmp"
            pq.write_table(part, tmp)
            tmp.replace(path)
            paths.append(path)
    return paths


def write_mission(store: str | Path, mission_id: str = "m-synthetic", n: int = 1000, seed: int = 0, *,
                  segment_rows: int = 100_000, **kw) -> dict[str, pa.Table]:
    """Generate a synthetic mission and write it into `store`; returns the tables written."""
    tables = mission_tables(mission_id, n, seed, **kw)
    write_tables(store, mission_id, tables, segment_rows)
    return tables
