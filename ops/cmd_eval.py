"""`imrisk eval --data FILE`: bring your own (σ, outcome) data; score every expert and the
published probability prequentially, as the predictor would have on that stream.

The file (CSV or Parquet, by extension) needs six σ columns — the wire names
(``sigma_x_m`` … ``sigma_yaw_rad``) or any six named with ``--sigma-columns`` in that
order — and a success column (bool, 0/1 or true/false; ``--success-column``). Optional:
an order column (rows are sorted by it, stable; default file order) and
object/task/config columns (one model per combination, as in the product; default one
model). Every row becomes a Detection and an Outcome of one mission; the same
:class:`~imrisk.consumers.core.predictor.PredictorCore` folds them prequentially
(interaction i is predicted from outcomes 1..i-1 exactly). Scores are over the rows where
the published probability and every expert answered; 95 % intervals are percentile
bootstrap intervals over the same resamples for every model.

``--store DIR`` writes the Detections, Predictions and Outcomes as store segments, so
``imrisk report --store DIR`` and ``imrisk sql --store DIR`` work on them.

A bad file, a missing column or a bad value (negative or non-finite σ, a success that is
not a boolean) is a typed error naming the column, the row and the value (exit 2).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from imrisk.schemas.errors import ConfigError, SchemaError
from imrisk.schemas.events import EXPERT_NAMES
from imrisk.schemas.vocabulary import SIGMA_NAMES

__all__ = ["add_arguments", "run", "evaluate", "read_data"]

MODELS = ("published",) + EXPERT_NAMES
_TRUE = {"1", "true", "t", "yes", "success"}
_FALSE = {"0", "false", "f", "no", "failure"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="CSV or Parquet file, one row per interaction")
    p.add_argument("--sigma-columns", default=None, metavar="C1,...,C6",
                   help=f"the six σ columns in the order {','.join(SIGMA_NAMES)} (default: those names)")
    p.add_argument("--success-column", default="success", help="outcome column: bool, 0/1 or true/false")
    p.add_argument("--order-column", default=None, help="sort rows by this column first (stable)")
    p.add_argument("--object-column", default=None)
    p.add_argument("--task-column", default=None)
    p.add_argument("--config-column", default=None)
    p.add_argument("--mission", default="eval", help="mission id of the events (default: eval)")
    p.add_argument("--aggregation", default="mixture", choices=("mixture", "fixed_share", "stack"))
    p.add_argument("--bootstrap", type=int, default=200, help="bootstrap resamples for the 95%% intervals (default 200; 0: none)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--store", default=None, help="also write the events into this store")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def run(args: argparse.Namespace) -> int:
    data = read_data(args.data, sigma_columns=args.sigma_columns, success_column=args.success_column,
                     order_column=args.order_column, object_column=args.object_column,
                     task_column=args.task_column, config_column=args.config_column)
    if args.bootstrap < 0:
        raise ConfigError("must be >= 0", reason="bad_option", field="--bootstrap", value=args.bootstrap)
    res = evaluate(data, mission_id=args.mission, aggregation=args.aggregation, bootstrap=args.bootstrap,
                   seed=args.seed, store=args.store)
    if args.json:
        print(json.dumps(res, allow_nan=False))
    else:
        print(render(res))
    return 0


# ----------------------------------------------------------------------------- input

def _bad(msg: str, field: str, value: Any, reason: str = "bad_value") -> SchemaError:
    return SchemaError(msg, reason=reason, field=field, value=value)


def read_data(path: str | Path, *, sigma_columns: str | Sequence[str] | None = None, success_column: str = "success",
              order_column: str | None = None, object_column: str | None = None, task_column: str | None = None,
              config_column: str | None = None) -> dict[str, Any]:
    """The file as arrays: ``sigma`` (n, 6), ``success`` (n,) bool, ``keys`` (n, 3) str."""
    import pyarrow as pa
    path = Path(path)
    if not path.is_file():
        raise ConfigError("no such file", reason="bad_option", field="--data", value=str(path))
    try:
        if path.suffix.lower() in (".parquet", ".pq"):
            import pyarrow.parquet as pq
            table = pq.read_table(path)
        elif path.suffix.lower() in (".csv", ".txt"):
            import pyarrow.csv as pcsv
            table = pcsv.read_csv(path)
        else:
            raise ConfigError("a .csv or .parquet file", reason="bad_option", field="--data", value=str(path))
    except (pa.ArrowInvalid, OSError) as exc:
        raise _bad(f"cannot read the file ({exc})", "--data", str(path), "bad_file") from None
    if isinstance(sigma_columns, str):
        sigma_columns = [c.strip() for c in sigma_columns.split(",")]
    cols = list(sigma_columns) if sigma_columns else list(SIGMA_NAMES)
    if len(cols) != 6:
        raise ConfigError("six σ columns, in the order " + ",".join(SIGMA_NAMES), reason="bad_option",
                          field="--sigma-columns", value=cols)
    names = table.column_names
    for c in cols + [success_column] + [c for c in (order_column, object_column, task_column, config_column) if c]:
        if c not in names:
            raise _bad(f"the file has no such column (it has {names[:20]})", c, None, "missing_field")
    if order_column:
        import pyarrow.compute as pc
        table = table.take(pc.sort_indices(table, sort_keys=[(order_column, "ascending")]))  # stable
    n = table.num_rows
    if n == 0:
        raise _bad("the file has no rows", "--data", str(path), "empty")
    sigma = np.empty((n, 6))
    for k, c in enumerate(cols):
        col = table.column(c)
        try:
            v = col.to_numpy(zero_copy_only=False).astype(float)
        except (TypeError, ValueError, pa.ArrowInvalid):
            raise _bad("σ must be numbers", c, str(col.type), "wrong_type") from None
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            raise _bad(f"σ must be finite (row {i + 1})", c, None if math.isnan(v[i]) else float(v[i]), "non_finite")
        if (v < 0).any():
            i = int(np.argmax(v < 0))
            raise _bad(f"a standard deviation cannot be negative (row {i + 1})", c, float(v[i]), "negative_sigma")
        sigma[:, k] = v
    success = np.empty(n, dtype=bool)
    for i, x in enumerate(table.column(success_column).to_pylist()):
        if isinstance(x, bool):
            success[i] = x
        elif isinstance(x, (int, float)) and x in (0, 1):
            success[i] = bool(x)
        elif isinstance(x, str) and x.strip().lower() in _TRUE | _FALSE:
            success[i] = x.strip().lower() in _TRUE
        else:
            raise _bad(f"a success must be a bool, 0/1 or true/false (row {i + 1})", success_column, x, "wrong_type")
    keys = np.empty((n, 3), dtype=object)
    for j, (c, default) in enumerate(((object_column, "eval-object"), (task_column, "eval-task"),
                                      (config_column, "eval-config"))):
        keys[:, j] = [str(v) for v in table.column(c).to_pylist()] if c else default
    return {"sigma": sigma, "success": success, "keys": keys, "n": n, "path": str(path)}


# ----------------------------------------------------------------------------- the fold

def events_of(data: dict[str, Any], mission_id: str = "eval") -> tuple[list, list]:
    """Detections and Outcomes (interaction i = row i, 1-based) for the data."""
    from imrisk.schemas import Detection, Outcome, Pose
    from imrisk.schemas.keys import check_id
    pose = Pose(0.0, 0.0, 0.0)
    check_id("--mission", mission_id)
    dets, outs = [], []
    seen: set = set()
    for i in range(data["n"]):
        o, t, c = data["keys"][i]
        if (o, t, c) not in seen:
            for field, v in (("object", o), ("task", t), ("config", c)):
                try:
                    check_id(field, v)
                except SchemaError as exc:
                    raise _bad(f"a key must be 1-64 chars of [A-Za-z0-9._-] (row {i + 1})", f"{field} column", v,
                               exc.reason) from None
            seen.add((o, t, c))
        iid = i + 1
        y = bool(data["success"][i])
        dets.append(Detection(mission_id=mission_id, interaction_id=iid, source="eval", seq=iid, t_ns=iid,
                              object_key=o, task_key=t, config_key=c, estimated_pose=pose,
                              sigma=tuple(float(v) for v in data["sigma"][i]), perception="eval"))
        outs.append(Outcome(mission_id=mission_id, interaction_id=iid, source="eval", seq=iid, t_ns=iid, success=y,
                            failure_mode="none" if y else "unknown", fa_distance_m=0.0, end_pose=pose,
                            desired_pose=pose, true_start_pose=pose, worker="eval"))
    return dets, outs


def fold(dets: list, outs: list, aggregation: str = "mixture") -> list:
    """Predictions of the prequential fold, in interaction order."""
    from imrisk.consumers.core.predictor import PredictorCore
    from imrisk.schemas import Prediction
    core = PredictorCore("prequential", metrics_every=10**12, aggregation=aggregation)
    preds = []
    for d, o in zip(dets, outs):
        preds += [e for e in core.on_detection(d) if isinstance(e, Prediction)]
        core.on_outcome(o)
    return preds


def fold_core(missions: list[tuple[str, dict[str, Any]]], aggregation: str = "mixture") -> dict[str, list]:
    """Several missions, one after another, through one PredictorCore (a model key's later
    missions start from what its earlier ones learned: a warm start). → predictions per mission."""
    from imrisk.consumers.core.predictor import PredictorCore
    from imrisk.schemas import Prediction
    core = PredictorCore("prequential", metrics_every=10**12, aggregation=aggregation)
    out: dict[str, list] = {}
    for mission_id, data in missions:
        dets, outs = events_of(data, mission_id)
        preds = out[mission_id] = []
        for d, o in zip(dets, outs):
            preds += [e for e in core.on_detection(d) if isinstance(e, Prediction)]
            core.on_outcome(o)
    return out


def evaluate(data: dict[str, Any], *, mission_id: str = "eval", aggregation: str = "mixture", bootstrap: int = 1000,
             seed: int = 0, store: str | Path | None = None) -> dict[str, Any]:
    from imrisk.consumers.analysis.scores import bootstrap as boot, resample_counts, score
    dets, outs = events_of(data, mission_id)
    preds = fold(dets, outs, aggregation)
    y = data["success"]
    P = {m: np.array([np.nan if (v := (p.p_success if m == "published" else getattr(p, f"p_success_{m}"))) is None
                      else v for p in preds]) for m in MODELS}
    ok = np.all([np.isfinite(P[m]) for m in MODELS], axis=0)
    res: dict[str, Any] = {"data": data["path"], "rows": data["n"], "scored": int(ok.sum()),
                           "success_rate": float(np.mean(y)), "aggregation": aggregation, "bootstrap": bootstrap,
                           "models": {}}
    counts = resample_counts(int(ok.sum()), bootstrap, seed) if bootstrap and ok.sum() >= 2 else None

    def scored(m: str) -> dict:
        p, yy = P[m][ok], y[ok]
        point = score(p, yy)
        ci = boot(p, yy, bootstrap, seed, counts) if counts is not None else {k: (None, None) for k in point}
        return {k: {"value": point[k], "ci95": list(ci[k])} for k in point}
    # the models' scores are independent numpy work that releases the GIL: two threads
    # (the machine's cores) take them, each model's numbers are the same as alone
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        res["models"] = dict(zip(MODELS, pool.map(scored, MODELS)))
    res["decisions"] = decision_shares(preds, y)
    if store is not None:
        write_store(store, mission_id, dets, preds, outs)
        res["store"] = str(store)
    return res


def decision_shares(preds: list, y: np.ndarray) -> dict[str, Any]:
    """How many ``proceed`` the published probability gave and what share failed, beside
    what the same policy would have said on the raw GNB (the paper's number)."""
    from imrisk.consumers.core.predictor import DEFAULT_POLICY
    y = np.asarray(y, dtype=bool)
    pub = np.array([p.recommendation == "proceed" for p in preds])
    gnb = np.array([p.p_success_gnb is not None and not p.ood_flag
                    and DEFAULT_POLICY.decide(1.0 - p.p_success_gnb).recommendation == "proceed" for p in preds])
    return {"proceed": int(pub.sum()), "failed_proceed_share": float(np.mean(~y[pub])) if pub.any() else None,
            "gnb_proceed": int(gnb.sum()), "gnb_failed_proceed_share": float(np.mean(~y[gnb])) if gnb.any() else None}


def write_store(store: str | Path, mission_id: str, dets: list, preds: list, outs: list) -> None:
    from imrisk.producers.synthetic import write_tables
    from imrisk.schemas.codec import to_table
    from imrisk.schemas.events import Prediction
    # the predictions get the envelope a predictor would give them: its own source, seq 1..n
    import dataclasses
    preds = [dataclasses.replace(p, source="eval-predictor", seq=i + 1, t_ns=p.interaction_id) for i, p in enumerate(preds)]
    assert all(isinstance(p, Prediction) for p in preds)
    write_tables(store, mission_id, {"detection": to_table(dets), "prediction": to_table(preds),
                                     "outcome": to_table(outs)})


def _proceed_below() -> str:
    from imrisk.consumers.core.predictor import DEFAULT_POLICY
    return f"{DEFAULT_POLICY.proceed_below:g}"


def render(res: dict[str, Any]) -> str:
    def f(x):
        return "–" if x is None else f"{x:.3f}"
    lines = [f"{res['data']}: {res['rows']} rows, {res['scored']} scored (every model answered), "
             f"success rate {res['success_rate']:.3f}, aggregation {res['aggregation']}, "
             f"95% bootstrap intervals over {res['bootstrap']} resamples",
             "",
             f"{'model':<10}" + "".join(f"{k:>22}" for k in ("accuracy", "auc", "brier", "log_loss", "ece"))]
    for m, sc in res["models"].items():
        cells = []
        for k in ("accuracy", "auc", "brier", "log_loss", "ece"):
            v = sc[k]
            lo, hi = v["ci95"]
            cells.append(f"{f(v['value'])} [{f(lo)},{f(hi)}]".rjust(22))
        lines.append(f"{m:<10}" + "".join(cells))
    d = res["decisions"]
    def pct(x):
        return "–" if x is None else format(x, ".1%")
    lines += ["", f"proceed (policy P(failure) < {_proceed_below()}): published probability {d['proceed']}, "
                  f"of which {pct(d['failed_proceed_share'])} failed; raw GNB {d['gnb_proceed']}, "
                  f"of which {pct(d['gnb_failed_proceed_share'])} failed"]
    if "store" in res:
        lines.append(f"events written to {res['store']} (imrisk report / imrisk sql --store {res['store']})")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    p = argparse.ArgumentParser()
    add_arguments(p)
    sys.exit(run(p.parse_args()))
