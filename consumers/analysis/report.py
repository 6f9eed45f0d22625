"""Post-mission analysis: the paper's Tables 1-2 and the data behind Figures 4-6,
computed with DuckDB over the store's views (`imrisk.storage.catalog.connect`).

Definitions (one interaction = one row of the ``interactions`` view, mission order =
``interaction_id`` order):

- *interactions*, *successes*: interactions with an outcome, and those with
  ``success``.
- *usable prediction*: the interaction's first Prediction has a P(success)
  (``status = ok``); ``untrained``/``one_class`` predictions (null P) are not counted —
  the paper counts 999 of 1000.
- *predicted success*: P̂(success) ≥ 0.5 (river's argmax of a two-class answer; an
  exact tie is called success).
- Table 1: confusion matrix actual→predicted, ``FS`` = actual failure predicted
  success; accuracy = (FF+SS)/N, precision = SS/(FS+SS), recall = SS/(SF+SS)
  (success is the positive class).
- Table 2: discard the first ``discard_first`` usable predictions of each mission
  (the initial learning phase), sort the rest by P̂ (ties by mission, interaction), cut
  into ``bins`` equal-count bins with SQL ``ntile`` (sizes differ by at most one; the
  larger bins come first). Per bin: P̂ range [lower, upper], n, s, the median M(P̂)
  (interpolated, as numpy's median), R = s/n (eq. 12), Δ = M(P̂) − R.
- On the same evaluation set: Brier score = mean (P̂ − y)²; log loss = mean
  −[y ln P̂ + (1−y) ln(1−P̂)] with P̂ clipped to [1e-15, 1 − 1e-15];
  expected calibration error ECE = Σ_b (n_b / N) · |mean(P̂)_b − R_b| over the same
  equal-count bins (the mean, not the median, so ECE is the usual definition).
- Failure modes: counts of ``failure_mode`` over interactions that failed.

Several missions: each mission is computed alone (its own prequential sequence), and a
pooled result sums the confusion matrices and bins the union of the missions'
evaluation sets (each mission's first ``discard_first`` dropped).

Everything is read from the Parquet files by DuckDB at query time; nothing is copied.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from imrisk.schemas import SIGMA_NAMES
from imrisk.schemas.errors import ConfigError, StoreError
from imrisk.storage.catalog import retrying

__all__ = [
    "PAPER_TABLE1", "PAPER_TABLE2", "PAPER_ACCURACY", "PAPER_PRECISION", "PAPER_RECALL",
    "CalibrationBin", "MissionReport", "Report", "open_store", "list_missions", "resolve_missions",
    "compute", "build_report", "running_accuracy", "features_and_outcomes", "shuffled_accuracy_curves",
    "sigma_sums", "PAPER_FIGURES", "wilson_ci95", "replication", "PROBABILITIES", "skill_captured",
    "identical_missions",
]

PAPER_TABLE1 = {"FF": 127, "FS": 231, "SF": 98, "SS": 543}
PAPER_ACCURACY = 670 / 999
PAPER_PRECISION = 543 / 774
PAPER_RECALL = 543 / 641
#: The paper's figures as binomial counts (k of n): section 4 and Table 1.
PAPER_FIGURES: dict[str, tuple[int, int]] = {
    "success rate": (641, 1000), "accuracy": (670, 999), "precision": (543, 774), "recall": (543, 641),
    "FF share": (127, 999), "FS share": (231, 999), "SF share": (98, 999), "SS share": (543, 999),
}


def wilson_ci95(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score 95 % interval of the binomial proportion ``k / n`` (``(0, 1)`` for n = 0)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def replication(r: "MissionReport") -> list[dict[str, Any]]:
    """Each paper figure (:data:`PAPER_FIGURES`) with its Wilson 95 % interval, ours beside it.

    ``inside`` says whether our proportion lies in the paper's interval — the range the
    paper's own campaign could have produced by sampling alone — so False means a
    difference that chance in the paper's 1000 interactions does not explain (our own
    sampling spread adds to it: two honest campaigns disagree more often than 5 %).
    Ours: successes / interactions, the Table 1 ratios, confusion cells / predicted.
    """
    c, n = r.confusion, r.predicted
    ours = {"success rate": _ratio(r.successes, r.interactions), "accuracy": r.accuracy,
            "precision": r.precision, "recall": r.recall}
    ours.update({f"{k} share": _ratio(c[k], n) for k in ("FF", "FS", "SF", "SS")})
    out = []
    for name, (k, m) in PAPER_FIGURES.items():
        lo, hi = wilson_ci95(k, m)
        v = ours[name]
        out.append(dict(figure=name, paper=k / m, paper_k=k, paper_n=m, ci95=(lo, hi), ours=v,
                        inside=None if v is None else bool(lo <= v <= hi)))
    return out


# Table 2 of the paper: (lower, upper, n, s, M(P̂), R, Δ)
PAPER_TABLE2 = (
    (0.00, 0.23, 90, 33, 0.09, 0.37, -0.27), (0.23, 0.45, 90, 43, 0.36, 0.48, -0.12),
    (0.45, 0.59, 90, 42, 0.54, 0.47, 0.07), (0.59, 0.69, 90, 53, 0.64, 0.59, 0.05),
    (0.69, 0.75, 90, 57, 0.73, 0.63, 0.09), (0.75, 0.79, 89, 62, 0.78, 0.70, 0.08),
    (0.79, 0.82, 90, 62, 0.81, 0.69, 0.12), (0.82, 0.85, 90, 70, 0.84, 0.78, 0.06),
    (0.85, 0.87, 90, 72, 0.86, 0.80, 0.06), (0.87, 0.97, 90, 80, 0.90, 0.89, 0.01),
)
_EPS = 1e-15


@dataclass(frozen=True)
class CalibrationBin:
    """One row of Table 2 (probabilities unitless, in [0, 1])."""

    bin: int
    p_lower: float
    p_upper: float
    n: int
    s: int
    median_p: float
    rate: float
    delta: float
    mean_p: float


@dataclass(frozen=True)
class MissionReport:
    """Tables 1-2 and the calibration scores of one mission (or of several pooled)."""

    mission_ids: tuple[str, ...]
    interactions: int
    successes: int
    predicted: int
    accuracy: float | None
    precision: float | None
    recall: float | None
    confusion: dict[str, int]
    calibration: list[CalibrationBin]
    evaluated: int
    brier: float | None
    log_loss: float | None
    ece: float | None
    failure_modes: dict[str, int]
    discard_first: int
    bins: int

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["mission_ids"] = list(self.mission_ids)
        return d


@dataclass(frozen=True)
class Report:
    """The pooled result over the selected missions and one result per mission."""

    store: str
    pooled: MissionReport
    per_mission: dict[str, MissionReport] = field(default_factory=dict)
    identical: list[list[str]] = field(default_factory=list)  # groups of missions with the same data
    #: the same, for the paper's GNB (``p_success_gnb``) beside the published probability
    gnb_pooled: MissionReport | None = None
    gnb_per_mission: dict[str, MissionReport] = field(default_factory=dict)

    def to_json_obj(self) -> dict[str, Any]:
        """The ``--json`` object: the pooled fields (published probability); ``gnb``: the
        pooled fields of the paper's GNB; ``identical_missions`` (groups the pooled result
        counts more than once); plus ``missions`` {id: fields} when several."""
        obj = self.pooled.to_dict()
        obj["store"] = self.store
        obj["identical_missions"] = [list(g) for g in self.identical]
        if self.gnb_pooled is not None:
            obj["gnb"] = self.gnb_pooled.to_dict()
        if len(self.per_mission) > 1:
            obj["missions"] = {m: r.to_dict() for m, r in self.per_mission.items()}
        return obj


# ----------------------------------------------------------------------------- store access

def open_store(store: str | Path):
    """A DuckDB connection over `store`'s views. StoreError if there is no store there."""
    from imrisk.storage.catalog import connect

    return connect(Path(store))  # StoreError naming the path if it is not a store directory


def _rows(con, sql: str, params: Sequence[Any] = ()) -> list[tuple]:
    return retrying(lambda: con.execute(sql, list(params)).fetchall(), sql)


def list_missions(con) -> list[str]:
    """Missions that have at least one detection (an interaction), sorted."""
    return [r[0] for r in _rows(con, "SELECT DISTINCT mission_id FROM detections ORDER BY 1")]


def resolve_missions(con, store: str | Path, requested: Sequence[str] | None) -> list[str]:
    """The missions to report: `requested` (each must exist) or all in the store."""
    have = list_missions(con)
    if not have:
        raise StoreError("the store holds no interactions (no detection segments)", reason="empty_store",
                         field="store", value=str(store))
    if not requested:
        return have
    out = []
    for m in requested:
        if m not in have:
            raise StoreError(f"no such mission in the store (have: {', '.join(have[:10])}"
                             f"{', ...' if len(have) > 10 else ''})", reason="unknown_mission", field="mission", value=m)
        if m not in out:
            out.append(m)
    return out


def _check_params(discard_first: int, bins: int) -> None:
    if not isinstance(bins, int) or bins < 1:
        raise ConfigError("must be an integer >= 1", reason="bad_argument", field="bins", value=bins)
    if not isinstance(discard_first, int) or discard_first < 0:
        raise ConfigError("must be an integer >= 0", reason="bad_argument", field="discard_first", value=discard_first)


# ----------------------------------------------------------------------------- the computation

_BASE_SELECT = """
  SELECT mission_id, interaction_id, p_success, success, failure_mode
  FROM interactions
  WHERE list_contains(?::VARCHAR[], mission_id) AND success IS NOT NULL
"""
#: Which probability a report is about: the published one (``p_success``, schema v2: the
#: experts' aggregate) or the paper's GNB (``p_success_gnb``; for version-1 rows the
#: store's view falls back to ``p_success``, which was the GNB then).
PROBABILITIES = {"published": "p_success", "gnb": "p_success_gnb"}
_BASE = "WITH base AS (SELECT * FROM _report_base)\n"

_EVAL = _BASE + """
, usable AS (
  SELECT mission_id, interaction_id, p_success AS p, success::INTEGER AS y,
         row_number() OVER (PARTITION BY mission_id ORDER BY interaction_id) AS k
  FROM base WHERE p_success IS NOT NULL
), ev AS (
  SELECT *, ntile(?) OVER (ORDER BY p, mission_id, interaction_id) AS b FROM usable WHERE k > ?
)
"""


def _ratio(a: int, b: int) -> float | None:
    return a / b if b else None


def compute(con, missions: Sequence[str], discard_first: int = 100, bins: int = 10,
            probability: str = "published") -> MissionReport:
    """Tables 1-2, calibration scores and failure modes of `missions` (pooled if several),
    for the ``probability`` of :data:`PROBABILITIES` ("published" or "gnb")."""
    _check_params(discard_first, bins)
    if probability not in PROBABILITIES:
        raise ConfigError(f"one of {sorted(PROBABILITIES)}", reason="bad_argument", field="probability", value=probability)
    ms = list(missions)
    # the interactions view (three de-duplicating windows and two joins) is evaluated once:
    # its few columns for these missions are the input of every query below
    sel = _BASE_SELECT.replace("interaction_id, p_success,", f"interaction_id, {PROBABILITIES[probability]} AS p_success,")
    con.register("_report_base", retrying(lambda: con.sql(sel, params=[ms]).to_arrow_table(), sel))
    n_int, n_succ = _rows(con, _BASE + "SELECT count(*), count_if(success) FROM base")[0]
    cm = _rows(con, _BASE + """
        SELECT count_if(NOT success AND p_success < 0.5), count_if(NOT success AND p_success >= 0.5),
               count_if(success AND p_success < 0.5), count_if(success AND p_success >= 0.5)
        FROM base WHERE p_success IS NOT NULL""")[0]
    ff, fs, sf, ss = (int(x or 0) for x in cm)
    n_pred = ff + fs + sf + ss
    rows = _rows(con, _EVAL + """
        SELECT b, min(p), max(p), count(*), sum(y), median(p), avg(p) FROM ev GROUP BY b ORDER BY b""",
                 [bins, discard_first])
    cal = []
    for b, lo, hi, n, s, med, mean in rows:
        rate = s / n
        cal.append(CalibrationBin(int(b), float(lo), float(hi), int(n), int(s), float(med), rate,
                                  float(med) - rate, float(mean)))
    n_eval, brier, logloss = _rows(con, _EVAL + f"""
        SELECT count(*), avg((p - y) * (p - y)),
               avg(-(y * ln(pc) + (1 - y) * ln(1 - pc)))
        FROM (SELECT *, least(greatest(p, {_EPS}), 1 - {_EPS}) AS pc FROM ev)""", [bins, discard_first])[0]
    ece = sum(c.n / n_eval * abs(c.mean_p - c.rate) for c in cal) if n_eval else None
    modes = dict(_rows(con, _BASE + "SELECT failure_mode, count(*) FROM base WHERE NOT success "
                                    "GROUP BY 1 ORDER BY 2 DESC, 1"))
    con.unregister("_report_base")
    return MissionReport(
        mission_ids=tuple(ms), interactions=int(n_int), successes=int(n_succ), predicted=n_pred,
        accuracy=_ratio(ff + ss, n_pred), precision=_ratio(ss, fs + ss), recall=_ratio(ss, sf + ss),
        confusion={"FF": ff, "FS": fs, "SF": sf, "SS": ss}, calibration=cal, evaluated=int(n_eval),
        brier=None if brier is None else float(brier), log_loss=None if logloss is None else float(logloss),
        ece=ece, failure_modes={str(k): int(v) for k, v in modes.items()}, discard_first=discard_first, bins=bins)


def build_report(store: str | Path, missions: Sequence[str] | None = None, discard_first: int = 100,
                 bins: int = 10, con=None) -> Report:
    """Open `store`, resolve `missions` (default: all) and compute the pooled and per-mission results."""
    _check_params(discard_first, bins)
    con = con or open_store(store)
    ms = resolve_missions(con, store, missions)
    per = {m: compute(con, [m], discard_first, bins) for m in ms}
    pooled = per[ms[0]] if len(ms) == 1 else compute(con, ms, discard_first, bins)
    if pooled.interactions == 0:
        raise StoreError("no interaction of these missions has an outcome", reason="empty_store",
                         field="mission", value=ms if len(ms) > 1 else ms[0])
    identical = identical_missions(con, ms) if len(ms) > 1 else []
    gper = {m: compute(con, [m], discard_first, bins, "gnb") for m in ms}
    gpooled = gper[ms[0]] if len(ms) == 1 else compute(con, ms, discard_first, bins, "gnb")
    if gpooled.predicted == 0:  # no GNB column anywhere (e.g. hand-made predictions): nothing to show
        return Report(str(store), pooled, per, identical)
    return Report(str(store), pooled, per, identical, gpooled, {m: g for m, g in gper.items() if g.predicted})


def identical_missions(con, missions: Sequence[str]) -> list[list[str]]:
    """Groups (of 2 or more) of `missions` whose interactions are the same: the same σ,
    estimated pose and outcome for every interaction id, in order — what two missions
    run with the same seed and config give. A pooled report counts such a group's
    interactions once per mission, as if they were independent; the caller warns."""
    cols = ", ".join(["interaction_id", *SIGMA_NAMES, "est_x_m", "est_y_m", "est_z_m", "est_qx", "est_qy", "est_qz",
                      "est_qw", "success", "failure_mode"])
    sql = (f"SELECT mission_id, md5(string_agg(concat_ws(',', {cols}), ';' ORDER BY interaction_id)) AS h "
           f"FROM interactions WHERE list_contains(?::VARCHAR[], mission_id) AND success IS NOT NULL GROUP BY mission_id")
    by_hash: dict[str, list[str]] = {}
    for mission, h in _rows(con, sql, [list(missions)]):
        by_hash.setdefault(h, []).append(mission)
    return sorted(sorted(g) for g in by_hash.values() if len(g) > 1)


def skill_captured(brier: float | None, oracle: dict[str, Any]) -> float | None:
    """``(Brier_const - Brier) / (Brier_const - Brier_oracle)`` with the constant and oracle
    Brier of an ``imrisk bench oracle`` file: the share of the skill σ allows (1 = the
    σ-only limit, 0 = no better than ignoring σ)."""
    if brier is None:
        return None
    bc, bo = float(oracle["constant_brier"]), float(oracle["oracle_brier"])
    return (bc - brier) / (bc - bo) if bc > bo else None


# ----------------------------------------------------------------------------- figure data

def running_accuracy(con, mission: str) -> tuple[np.ndarray, np.ndarray]:
    """Figure 5, recorded order: (interaction ordinal 1..n among interactions with an
    outcome, running prequential accuracy so far; NaN before the first usable prediction)."""
    sql = "WITH base AS (" + _BASE_SELECT + ")" + """
        SELECT row_number() OVER w AS k,
               sum(CASE WHEN p_success IS NULL THEN 0 WHEN (p_success >= 0.5) = success THEN 1 ELSE 0 END) OVER w AS c,
               count(p_success) OVER w AS m
        FROM base WINDOW w AS (ORDER BY interaction_id ROWS UNBOUNDED PRECEDING) ORDER BY interaction_id"""
    t = retrying(lambda: con.execute(sql, [[mission]]).fetchnumpy(), sql)
    k = np.asarray(t["k"], dtype=np.int64)
    c = np.asarray(t["c"], dtype=np.float64)
    m = np.asarray(t["m"], dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.where(m > 0, c / np.where(m > 0, m, 1), np.nan)
    return k, acc


def features_and_outcomes(con, missions: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(σ (n, 6) in SIGMA_NAMES order, success (n,) bool, failure_mode (n,) str) of the
    interactions with an outcome, in mission then interaction order."""
    cols = ", ".join(SIGMA_NAMES)
    sql = f"""SELECT {cols}, success, failure_mode FROM interactions
        WHERE list_contains(?::VARCHAR[], mission_id) AND success IS NOT NULL
        ORDER BY mission_id, interaction_id"""
    t = retrying(lambda: con.execute(sql, [list(missions)]).fetchnumpy(), sql)
    sigma = np.column_stack([np.asarray(t[c], dtype=np.float64) for c in SIGMA_NAMES]) if len(t["success"]) else np.zeros((0, 6))
    return sigma, np.asarray(t["success"], dtype=bool), np.asarray(t["failure_mode"], dtype=object)


def sigma_sums(sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Σσ_xyz in m, Σσ_φθψ in rad) per interaction — Figure 4's axes."""
    return sigma[:, :3].sum(axis=1), sigma[:, 3:].sum(axis=1)


def shuffled_accuracy_curves(sigma: np.ndarray, success: np.ndarray, orders: int = 10, seed: int = 0,
                             river_limit: int = 20_000) -> tuple[np.ndarray, str]:
    """Figure 5, randomised orders: running prequential accuracy of a fresh GaussianNB
    re-run over the same σ/outcomes in `orders` shuffled orders (numpy seeds seed..seed+orders-1).

    river's GaussianNB is used up to `river_limit` interactions; above it the vectorised
    twin `imrisk.consumers.core.prequential.prequential_numpy` (same formulas, |Δp| ~ 1e-14).
    Returns (array (orders, n) with NaN before the first usable prediction, engine name).
    """
    from imrisk.consumers.core.prequential import prequential_numpy, prequential_river

    n = len(success)
    engine = "river" if n <= river_limit else "numpy-twin"
    fn = prequential_river if engine == "river" else prequential_numpy
    curves = np.full((orders, n), np.nan)
    for r in range(orders):
        perm = np.random.default_rng(seed + r).permutation(n)
        p, _ = fn(sigma[perm], success[perm])
        ok = ~np.isnan(p)
        correct = np.where(ok, (p >= 0.5) == success[perm], False)
        m = np.cumsum(ok)
        with np.errstate(invalid="ignore", divide="ignore"):
            curves[r] = np.where(m > 0, np.cumsum(correct) / np.where(m > 0, m, 1), np.nan)
    return curves, engine


def fmt(x: float | None, digits: int = 3) -> str:
    """A number for the markdown tables ('—' for None/NaN)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    return f"{x:.{digits}f}"
