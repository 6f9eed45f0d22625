"""Rerun recordings of missions: the robot, the object, the estimate, the target, and
per interaction σ, P(success), recommendation, outcome and failure mode.

Entities (world frame, metres, quaternions x y z w):

    world/robot/...            the Panda (pybullet_data franka_panda/panda.urdf, rerun's
                               built-in URDF loader, static); joints animated by
    world/robot/joints/<joint> Transform3D per trajectory sample (rerun.urdf joint
                               transforms with parent/child frames)
    world/object (+ /box)      the true object, pose per trajectory sample (a box stand-in)
    world/estimate (+ /box)    the estimated pose ξ̂₀ of the detection (translucent ghost)
    world/target               desired pose ξ_d; /acceptance: sphere of radius f_a threshold
    world/grasp, world/place   grasp frame (= ξ̂₀, where the arm aims) and planned place
                               frame (ξ̂₀ ξ₀⁻¹ ξ_d), as axes
    metrics/sigma/<axis>       σ per interaction (m, rad)
    metrics/p_success, metrics/outcome_success, metrics/running_accuracy,
    metrics/running_brier, metrics/calibration_error_last100   scalars per interaction
    log/interactions           one text line per interaction (σ, P, recommendation, outcome)

Timelines: ``interaction`` (sequence = interaction_id) on everything; ``sim_time``
(duration, s) on a mission sim clock: interaction i starts where the previous recorded
trajectory ended (+0.5 s), and its samples sit at start + t_s, so the clock is monotonic
across a mission while ``t_s`` within an interaction is kept as recorded. With one
interaction, sim_time equals t_s.

`RerunLogger` logs live events one at a time (`log_detection`, `log_prediction`,
`log_outcome`, `log_trajectory`); `record_mission` replays a stored mission in bulk with
``send_columns`` (one call per entity, not one ``log`` per sample).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from imrisk.schemas import SIGMA_NAMES
from imrisk.schemas.errors import ConfigError, StoreError
from imrisk.storage.catalog import retrying

__all__ = ["RerunLogger", "RecordStats", "record_mission", "panda_urdf_path", "open_recording", "has_display",
           "OBJECT_HALF_SIZES_M", "THRESHOLD_M"]

THRESHOLD_M = 0.05
OBJECT_HALF_SIZES_M = (0.06, 0.035, 0.02)  # a box stand-in for the brass part
_GAP_S = 0.5
_ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
_FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")


def panda_urdf_path() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_recording(target: str, *, application_id: str = "imrisk", recording_id: str | None = None):
    """A RecordingStream for ``save:FILE``, ``spawn`` or ``connect[:ADDR]``.

    ``spawn`` needs a display; headless it raises ConfigError (record to a file instead)."""
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if target.startswith("save:"):
        path = Path(target[5:])
        if not target[5:]:
            raise ConfigError("save:FILE needs a file name", reason="bad_argument", field="rerun", value=target)
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(path))
    elif target == "spawn":
        if not has_display():
            raise ConfigError("no display here (headless: neither DISPLAY nor WAYLAND_DISPLAY is set); record with "
                              "save:FILE and open the .rrd in a rerun viewer elsewhere", reason="no_display",
                              field="rerun", value=target)
        rec.spawn()
    elif target == "connect" or target.startswith("connect:"):
        rec.connect_grpc(target[8:] or None)
    else:
        raise ConfigError("expected save:FILE, spawn or connect[:ADDR]", reason="bad_argument", field="rerun", value=target)
    return rec


# ----------------------------------------------------------------------------- pose helpers

def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def _qconj(q: np.ndarray) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def _qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return _qmul(_qmul(q, np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], axis=-1)), _qconj(q))[..., :3]


def _planned_place(est: np.ndarray, true: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """ξ̂₀ · ξ₀⁻¹ · ξ_d for (n, 7) poses: where the arm places, believing the estimate."""
    q_rel = _qmul(_qconj(true[:, 3:]), desired[:, 3:])
    p_rel = _qrot(_qconj(true[:, 3:]), desired[:, :3] - true[:, :3])
    q = _qmul(est[:, 3:], q_rel)
    return np.concatenate([est[:, :3] + _qrot(est[:, 3:], p_rel), q / np.linalg.norm(q, axis=-1, keepdims=True)], axis=-1)


def _running(p: np.ndarray, y: np.ndarray, window: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Running accuracy, running Brier, and |mean P̂ − success rate| over the last
    `window` usable predictions, per interaction (NaN before the first usable one)."""
    ok = ~np.isnan(p)
    pz = np.where(ok, p, 0.0)
    m = np.cumsum(ok)
    correct = np.cumsum(ok & ((pz >= 0.5) == y))
    sq = np.cumsum(np.where(ok, (pz - y) ** 2, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.where(m > 0, correct / np.maximum(m, 1), np.nan)
        brier = np.where(m > 0, sq / np.maximum(m, 1), np.nan)
    # trailing window over usable predictions only
    idx = np.flatnonzero(ok)
    gap = np.full(len(p), np.nan)
    if len(idx):
        cp = np.concatenate([[0.0], np.cumsum(p[idx])])
        cy = np.concatenate([[0.0], np.cumsum(y[idx].astype(float))])
        j = np.arange(1, len(idx) + 1)
        lo = np.maximum(0, j - window)
        g = np.abs((cp[j] - cp[lo]) - (cy[j] - cy[lo])) / (j - lo)
        last = m - 1  # index into usable list of the latest usable prediction at i
        has = m > 0
        gap[has] = g[last[has]]
    return acc, brier, gap


@dataclass
class RecordStats:
    """What `record_mission` wrote."""

    path: str
    interactions: int
    samples: int
    bytes: int
    seconds: float


class RerunLogger:
    """Logs imrisk events into a rerun RecordingStream (see the module doc for entities).

    Usable live: construct with a stream (`open_recording("save:FILE"|"spawn"|"connect:ADDR")`),
    call `log_scene()` once, then `log_detection`, `log_prediction`, `log_outcome`,
    `log_trajectory` as events arrive (any order within an interaction). Not thread-safe.
    """

    def __init__(self, rec, *, robot: bool = True, threshold_m: float = THRESHOLD_M,
                 object_half_sizes_m: Sequence[float] = OBJECT_HALF_SIZES_M):
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.robot = robot
        self.threshold_m = float(threshold_m)
        self.object_half_sizes_m = tuple(float(x) for x in object_half_sizes_m)
        self._tree = None
        self._start_s: dict[int, float] = {}
        self._clock_s = 0.0
        self._est: dict[int, np.ndarray] = {}
        self._pred: dict[int, tuple[float, str, str]] = {}
        self._p: list[float] = []
        self._y: list[bool] = []
        self._with_traj: set[int] = set()

    # ------------------------------------------------------------------ static scene
    def log_scene(self) -> None:
        """Static parts: the robot model, the boxes, the acceptance sphere, frame axes."""
        rr, rec = self.rr, self.rec
        if self.robot:
            urdf = panda_urdf_path()
            # the URDF's meshes are package://meshes/...; the package root is its directory
            prev = os.environ.get("ROS_PACKAGE_PATH")
            os.environ["ROS_PACKAGE_PATH"] = str(urdf.parent) + (os.pathsep + prev if prev else "")
            try:
                rec.log_file_from_path(str(urdf), entity_path_prefix="world/robot", static=True)
                self._tree = rr.urdf.UrdfTree.from_file_path(str(urdf), entity_path_prefix="world/robot")
            finally:
                if prev is None:
                    os.environ.pop("ROS_PACKAGE_PATH", None)
                else:
                    os.environ["ROS_PACKAGE_PATH"] = prev
        hs = [self.object_half_sizes_m]
        rec.log("world/object/box", rr.Boxes3D(half_sizes=hs, colors=[(200, 140, 60, 255)], fill_mode="solid",
                                               labels=["true object"]), static=True)
        rec.log("world/estimate/box", rr.Boxes3D(half_sizes=hs, colors=[(80, 160, 255, 90)], fill_mode="solid",
                                                 labels=["estimate ξ̂₀"]), static=True)
        r = self.threshold_m
        rec.log("world/target/acceptance", rr.Ellipsoids3D(half_sizes=[(r, r, r)], colors=[(40, 200, 80, 50)],
                                                           fill_mode="solid", labels=[f"f_a ≤ {r * 100:.0f} cm"]),
                static=True)
        for e in ("world/target", "world/grasp", "world/place"):
            rec.log(e, rr.TransformAxes3D(0.08), static=True)
        rec.log("metrics/p_success", rr.SeriesLines(names=["P(success)"]), static=True)
        rec.log("metrics/outcome_success", rr.SeriesPoints(names=["outcome (1 = success)"], markers=["circle"]),
                static=True)

    # ------------------------------------------------------------------ timelines
    def _start(self, interaction_id: int) -> float:
        if interaction_id not in self._start_s:
            self._start_s[interaction_id] = self._clock_s
        return self._start_s[interaction_id]

    def _idx(self, ids: Sequence[int], sim_s: Sequence[float]):
        rr = self.rr
        return [rr.TimeColumn("interaction", sequence=np.asarray(ids, dtype=np.int64)),
                rr.TimeColumn("sim_time", duration=np.asarray(sim_s, dtype=np.float64))]

    def _poses(self, entity: str, ids, sim_s, poses: np.ndarray) -> None:
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
        self.rec.send_columns(entity, indexes=self._idx(ids, sim_s),
                              columns=self.rr.Transform3D.columns(translation=poses[:, :3], quaternion=poses[:, 3:]))

    def _scalars(self, entity: str, ids, sim_s, values) -> None:
        self.rec.send_columns(entity, indexes=self._idx(ids, sim_s),
                              columns=self.rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))

    # ------------------------------------------------------------------ bulk (columns)
    def send_detections(self, ids, est_pose: np.ndarray, sigma: np.ndarray, starts=None) -> None:
        """Per interaction: the estimate ghost, the grasp frame and σ (n rows)."""
        starts = [self._start(int(i)) for i in ids] if starts is None else starts
        self._poses("world/estimate", ids, starts, est_pose)
        self._poses("world/grasp", ids, starts, est_pose)
        for k, name in enumerate(SIGMA_NAMES):
            self._scalars(f"metrics/sigma/{name.removeprefix('sigma_')}", ids, starts, np.asarray(sigma)[:, k])

    def send_predictions(self, ids, p_success: np.ndarray, starts=None) -> None:
        starts = [self._start(int(i)) for i in ids] if starts is None else starts
        p = np.asarray(p_success, dtype=np.float64)
        ok = ~np.isnan(p)
        if ok.any():
            self._scalars("metrics/p_success", np.asarray(ids)[ok], np.asarray(starts)[ok], p[ok])

    def send_outcomes(self, ids, ends, est_pose, true_pose, desired_pose, success, p_success, texts,
                      object_end_pose=None) -> None:
        """Per interaction at its end time: target, planned place frame, outcome, running metrics, text.
        `object_end_pose` (n, 7) with NaN rows: the object's end pose for interactions with no
        recorded trajectory (others are moved by their samples)."""
        ids = np.asarray(ids)
        self._poses("world/target", ids, ends, desired_pose)
        if est_pose is not None:
            self._poses("world/place", ids, ends, _planned_place(np.asarray(est_pose).reshape(-1, 7),
                                                                 np.asarray(true_pose).reshape(-1, 7),
                                                                 np.asarray(desired_pose).reshape(-1, 7)))
        if object_end_pose is not None:
            ob = np.asarray(object_end_pose, dtype=np.float64).reshape(-1, 7)
            ok = ~np.isnan(ob).any(axis=1)
            if ok.any():
                self._poses("world/object", ids[ok], np.asarray(ends)[ok], ob[ok])
        self._scalars("metrics/outcome_success", ids, ends, np.asarray(success, dtype=np.float64))
        acc, brier, gap = _running(np.asarray(p_success, dtype=np.float64), np.asarray(success, dtype=bool))
        for name, v in (("running_accuracy", acc), ("running_brier", brier), ("calibration_error_last100", gap)):
            ok = ~np.isnan(v)
            if ok.any():
                self._scalars(f"metrics/{name}", ids[ok], np.asarray(ends)[ok], v[ok])
        self.rec.send_columns("log/interactions", indexes=self._idx(ids, ends),
                              columns=self.rr.TextLog.columns(text=list(texts), level=[
                                  "INFO" if s else "WARN" for s in success]))

    def send_samples(self, ids, sim_s, q_rad: np.ndarray, object_pose: np.ndarray) -> None:
        """Trajectory samples (rows): joints and the true object pose."""
        q = np.asarray(q_rad, dtype=np.float64).reshape(-1, 9)
        if self._tree is not None:
            import warnings

            names = _ARM_JOINTS + _FINGER_JOINTS
            for k, name in enumerate(names):
                joint = self._tree.get_joint_by_name(name)
                if joint is None:
                    continue
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)  # clamping at limits
                    cols = joint.compute_transform_columns(q[:, k].tolist(), clamp=True)
                self.rec.send_columns(f"world/robot/joints/{name}", indexes=self._idx(ids, sim_s), columns=cols)
        self._poses("world/object", ids, sim_s, object_pose)

    # ------------------------------------------------------------------ live (one event)
    def log_detection(self, det) -> None:
        i = int(det.interaction_id)
        est = det.estimated_pose.as_array()
        self._est[i] = est
        self.send_detections([i], est[None], np.asarray(det.sigma, dtype=np.float64)[None])

    def log_prediction(self, pred) -> None:
        i = int(pred.interaction_id)
        p = np.nan if pred.p_success is None else float(pred.p_success)
        self._pred[i] = (p, pred.recommendation, pred.status)
        self.send_predictions([i], np.array([p]))

    def log_outcome(self, out) -> None:
        i = int(out.interaction_id)
        p, rec, status = self._pred.get(i, (np.nan, "?", "missing"))
        self._p.append(p)
        self._y.append(bool(out.success))
        end = max(self._clock_s, self._start(i))
        true = out.true_start_pose.as_array()
        est = self._est.get(i)
        text = _line(i, p, rec, status, bool(out.success), out.failure_mode, out.fa_distance_m)
        # running metrics need the history: compute on the whole sequence, send the last row
        acc, brier, gap = _running(np.array(self._p), np.array(self._y))
        self._poses("world/target", [i], [end], out.desired_pose.as_array())
        if est is not None:
            self._poses("world/place", [i], [end], _planned_place(est[None], true[None], out.desired_pose.as_array()[None]))
        self._scalars("metrics/outcome_success", [i], [end], [float(out.success)])
        for name, v in (("running_accuracy", acc), ("running_brier", brier), ("calibration_error_last100", gap)):
            if not np.isnan(v[-1]):
                self._scalars(f"metrics/{name}", [i], [end], [v[-1]])
        if i not in self._with_traj:
            self._poses("world/object", [i], [end], out.end_pose.as_array())
        self.rec.log("log/interactions", self.rr.TextLog(text, level="INFO" if out.success else "WARN"))
        self._clock_s = max(self._clock_s, end + _GAP_S)

    def log_trajectory(self, traj) -> None:
        i = int(traj.interaction_id)
        t = np.asarray(traj.t_s, dtype=np.float64)
        if not len(t):
            return
        start = self._start(i)
        self._with_traj.add(i)
        self.send_samples(np.full(len(t), i), start + t, np.asarray(traj.q_rad), np.asarray(traj.object_pose))
        self._clock_s = max(self._clock_s, start + float(t[-1]) + _GAP_S)

    def flush(self) -> None:
        self.rec.flush()


def _line(i: int, p: float, rec: str, status: str, success: bool, mode: str, fa_m: float) -> str:
    ps = "—" if np.isnan(p) else f"{p:.2f}"
    out = "success" if success else f"FAILURE ({mode})"
    return f"interaction {i}: P(success)={ps} [{status}] → {rec}; outcome {out}, f_a={fa_m * 100:.1f} cm"


# ----------------------------------------------------------------------------- bulk replay

def record_mission(store: str | Path, mission: str, rrd_path: str | Path, *, interaction: int | None = None,
                   robot: bool = True, spawn: bool = False, con=None) -> RecordStats:
    """Replay `mission` of `store` into a .rrd file (send_columns per entity).

    `interaction`: only that one. `spawn`: also stream to a viewer (needs a display;
    headless → ConfigError). StoreError for a missing store, unknown mission or
    interaction."""
    import rerun as rr

    from imrisk.consumers.analysis.report import open_store

    t0 = time.perf_counter()
    con = con or open_store(store)
    missions = [r[0] for r in retrying(lambda: con.execute("SELECT DISTINCT mission_id FROM detections").fetchall(),
                                       "SELECT DISTINCT mission_id FROM detections")]
    if not missions:
        raise StoreError("the store holds no interactions", reason="empty_store", field="store", value=str(store))
    if mission not in missions:
        raise StoreError("no such mission in the store", reason="unknown_mission", field="mission", value=mission)
    if spawn and not has_display():
        raise ConfigError("cannot open a viewer: no display here (headless); record to a file "
                          "(spawn=False) and open it with `rerun FILE` where a display exists", reason="no_display",
                          field="spawn", value=True)
    where = "mission_id = ?" + (" AND interaction_id = ?" if interaction is not None else "")
    params: list[Any] = [mission] + ([int(interaction)] if interaction is not None else [])
    sig = ", ".join(SIGMA_NAMES)
    sql_it = f"""
        SELECT interaction_id, {sig}, est_x_m, est_y_m, est_z_m, est_qx, est_qy, est_qz, est_qw,
               coalesce(p_success, 'NaN'::DOUBLE) AS p, coalesce(recommendation, '?') AS rec,
               coalesce(prediction_status, 'missing') AS status, success, failure_mode, fa_distance_m,
               true_x_m, true_y_m, true_z_m, true_qx, true_qy, true_qz, true_qw,
               end_x_m, end_y_m, end_z_m, end_qx, end_qy, end_qz, end_qw
        FROM interactions WHERE {where} ORDER BY interaction_id"""
    it = retrying(lambda: con.execute(sql_it, params).fetchnumpy(), sql_it)
    ids = np.asarray(it["interaction_id"], dtype=np.int64)
    if interaction is not None and not len(ids):
        raise StoreError("no such interaction in the mission", reason="unknown_interaction", field="interaction",
                         value=interaction)
    sql_des = f"""SELECT interaction_id, desired_x_m, desired_y_m, desired_z_m, desired_qx, desired_qy,
        desired_qz, desired_qw FROM outcomes WHERE {where}
        QUALIFY row_number() OVER (PARTITION BY interaction_id ORDER BY t_ns, source, seq) = 1
        ORDER BY interaction_id"""
    des = retrying(lambda: con.execute(sql_des, params).fetchnumpy(), sql_des)
    sql_tr = f"""SELECT interaction_id, t_s, q_rad, object_pose FROM trajectories WHERE {where}
        ORDER BY interaction_id, t_ns, source, seq"""
    tr = retrying(lambda: con.sql(sql_tr, params=params).to_arrow_table(), sql_tr)

    # mission sim clock: each interaction starts after the previous trajectory (+ gap)
    dur = {}
    if tr.num_rows:
        tid = tr.column("interaction_id").to_numpy()
        last = [x[-1] if x else 0.0 for x in tr.column("t_s").to_pylist()]
        for i, t_end in zip(tid, last):
            dur[int(i)] = max(dur.get(int(i), 0.0), float(t_end))
    starts = np.empty(len(ids))
    clock = 0.0
    for k, i in enumerate(ids):
        starts[k] = clock
        clock += dur.get(int(i), 0.0) + _GAP_S
    ends = starts + np.array([dur.get(int(i), 0.0) for i in ids])
    start_of = dict(zip(ids.tolist(), starts.tolist()))

    rrd_path = Path(rrd_path)
    rrd_path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("imrisk", recording_id=f"{mission}" + (f"-{interaction}" if interaction is not None else ""))
    if spawn:
        rec.spawn()
        rec.set_sinks(rr.FileSink(str(rrd_path)), rr.GrpcSink())
    else:
        rec.save(str(rrd_path))
    lg = RerunLogger(rec, robot=robot)
    lg.log_scene()
    rec.log("mission", rr.TextDocument(f"mission {mission}: {len(ids)} interaction(s) from {store}"), static=True)
    if len(ids):
        sigma = np.column_stack([np.asarray(it[c], dtype=np.float64) for c in SIGMA_NAMES])
        est = np.column_stack([np.asarray(it[c], dtype=np.float64) for c in
                               ("est_x_m", "est_y_m", "est_z_m", "est_qx", "est_qy", "est_qz", "est_qw")])
        p = np.asarray(it["p"], dtype=np.float64)
        lg.send_detections(ids, est, sigma, starts)
        lg.send_predictions(ids, p, starts)
        has_out = ~np.ma.getmaskarray(np.ma.asarray(it["success"]))
        if has_out.any():
            o_ids = ids[has_out]
            true = np.column_stack([np.ma.asarray(it[c]).filled(np.nan).astype(np.float64) for c in
                                    ("true_x_m", "true_y_m", "true_z_m", "true_qx", "true_qy", "true_qz", "true_qw")])[has_out]
            dmap = {int(i): row for i, row in zip(des["interaction_id"], np.column_stack(
                [np.asarray(des[c], dtype=np.float64) for c in ("desired_x_m", "desired_y_m", "desired_z_m",
                                                                "desired_qx", "desired_qy", "desired_qz", "desired_qw")]))}
            desired = np.array([dmap[int(i)] for i in o_ids])
            succ = np.ma.asarray(it["success"]).filled(False).astype(bool)[has_out]
            modes = np.ma.asarray(it["failure_mode"]).filled("")[has_out]
            fa = np.ma.asarray(it["fa_distance_m"]).filled(np.nan).astype(np.float64)[has_out]
            texts = [_line(int(i), float(pp), str(r), str(s), bool(y), str(m), float(f)) for i, pp, r, s, y, m, f in
                     zip(o_ids, p[has_out], it["rec"][has_out], it["status"][has_out], succ, modes, fa)]
            endp = np.column_stack([np.ma.asarray(it[c]).filled(np.nan).astype(np.float64) for c in
                                    ("end_x_m", "end_y_m", "end_z_m", "end_qx", "end_qy", "end_qz", "end_qw")])[has_out]
            no_traj = np.array([int(i) not in dur for i in o_ids])
            endp[~no_traj] = np.nan
            lg.send_outcomes(o_ids, ends[has_out], est[has_out], true, desired, succ, p[has_out], texts,
                             object_end_pose=endp)
    n_samples = 0
    if tr.num_rows:
        import pyarrow.compute as pc

        lens = pc.list_value_length(tr.column("t_s")).to_numpy(zero_copy_only=False)
        rid = np.repeat(tr.column("interaction_id").to_numpy().astype(np.int64), lens)
        t = pc.list_flatten(tr.column("t_s")).to_numpy()
        q = pc.list_flatten(pc.list_flatten(tr.column("q_rad"))).to_numpy().reshape(-1, 9)
        ob = pc.list_flatten(pc.list_flatten(tr.column("object_pose"))).to_numpy().reshape(-1, 7)
        sim = t + _lookup(start_of, rid)
        n_samples = len(t)
        if n_samples:
            lg.send_samples(rid, sim, q, ob)
    rec.flush()
    rec.disconnect()
    size = rrd_path.stat().st_size if rrd_path.exists() else 0
    return RecordStats(str(rrd_path), int(len(ids)), int(n_samples), int(size), time.perf_counter() - t0)


def _lookup(mapping: dict[int, float], keys: np.ndarray) -> np.ndarray:
    """Vectorised dict lookup for many sample rows (interaction id → start time)."""
    ks = np.fromiter(mapping.keys(), dtype=np.int64, count=len(mapping))
    vs = np.fromiter(mapping.values(), dtype=np.float64, count=len(mapping))
    order = np.argsort(ks)
    pos = np.searchsorted(ks[order], keys)
    return vs[order][np.clip(pos, 0, len(ks) - 1)]
