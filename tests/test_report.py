"""The report's numbers against an independent recomputation from the Parquet files
(plain pyarrow + numpy: no DuckDB, no helper of imrisk.consumers.analysis.report)."""

from __future__ import annotations

import argparse
import io
import json
import math
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from imrisk.consumers.analysis.report import build_report
from imrisk.producers.synthetic import mission_events
from imrisk.schemas import Detection, Outcome, Pose, Prediction, to_table
from imrisk.schemas.errors import ConfigError, StoreError
from imrisk.storage.layout import mission_dir, segment_name

N = 1000


def write_events(store: Path, kind: str, mission: str, events: list, chunk: int = 400) -> None:
    """Segments exactly as the store writes them (one file per source/seq range)."""
    d = mission_dir(store, kind, mission)
    d.mkdir(parents=True, exist_ok=True)
    for k in range(0, len(events), chunk):
        part = events[k:k + chunk]
        pq.write_table(to_table(part), d / segment_name(part[0].source, part[0].seq, part[-1].seq))


def write_synthetic(store: Path, mission: str, n: int, seed: int) -> None:
    for kind, events in mission_events(mission, n, seed).items():
        write_events(store, kind, mission, events)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    s = tmp_path_factory.mktemp("store")
    write_synthetic(s, "m-a", N, 0)
    write_synthetic(s, "m-b", 600, 7)
    return s


# ----------------------------------------------------------------------------- the independent side

def read_kind(store: Path, kind: str, mission: str) -> pa.Table:
    files = sorted((store / "events" / kind / f"mission={mission}").glob("part-*.parquet"))
    return pa.concat_tables([pq.read_table(f) for f in files])


def mission_arrays(store: Path, mission: str) -> dict[str, np.ndarray]:
    """interaction order; p NaN where no usable prediction; only interactions with an outcome."""
    det = read_kind(store, "detection", mission)
    pred = read_kind(store, "prediction", mission)
    out = read_kind(store, "outcome", mission)
    ids = np.sort(det.column("interaction_id").to_numpy())
    p_by = dict(zip(pred.column("interaction_id").to_pylist(), pred.column("p_success").to_pylist()))
    o_ids = out.column("interaction_id").to_pylist()
    succ_by = dict(zip(o_ids, out.column("success").to_pylist()))
    mode_by = dict(zip(o_ids, out.column("failure_mode").to_pylist()))
    ids = np.array([i for i in ids if i in succ_by])
    p = np.array([np.nan if p_by.get(i) is None else p_by[i] for i in ids])
    return {"ids": ids, "p": p, "y": np.array([succ_by[i] for i in ids], dtype=bool),
            "mode": np.array([mode_by[i] for i in ids], dtype=object)}


def independent(arrs: list[dict[str, np.ndarray]], discard: int = 100, bins: int = 10) -> dict:
    y_all = np.concatenate([a["y"] for a in arrs])
    mode_all = np.concatenate([a["mode"] for a in arrs])
    ok = [~np.isnan(a["p"]) for a in arrs]
    p_u = np.concatenate([a["p"][o] for a, o in zip(arrs, ok)])
    y_u = np.concatenate([a["y"][o] for a, o in zip(arrs, ok)])
    pred_s = p_u >= 0.5
    cm = {"FF": int(np.sum(~y_u & ~pred_s)), "FS": int(np.sum(~y_u & pred_s)),
          "SF": int(np.sum(y_u & ~pred_s)), "SS": int(np.sum(y_u & pred_s))}
    # evaluation set: per mission drop the first `discard` usable predictions
    ev_p, ev_y, ev_key = [], [], []
    for m, (a, o) in enumerate(zip(arrs, ok)):
        ev_p.append(a["p"][o][discard:])
        ev_y.append(a["y"][o][discard:])
        ev_key.append(np.stack([np.full(len(a["ids"][o][discard:]), m), a["ids"][o][discard:]], axis=1))
    ev_p, ev_y, ev_key = np.concatenate(ev_p), np.concatenate(ev_y), np.concatenate(ev_key)
    order = np.lexsort((ev_key[:, 1], ev_key[:, 0], ev_p))
    ps, ys = ev_p[order], ev_y[order].astype(float)
    cal = []
    for b, (pb, yb) in enumerate(zip(np.array_split(ps, bins), np.array_split(ys, bins)), start=1):
        if not len(pb):
            continue
        cal.append({"bin": b, "p_lower": pb.min(), "p_upper": pb.max(), "n": len(pb), "s": int(yb.sum()),
                    "median_p": float(np.median(pb)), "rate": yb.mean(), "delta": float(np.median(pb)) - yb.mean(),
                    "mean_p": pb.mean()})
    clip = np.clip(ps, 1e-15, 1 - 1e-15)
    modes: dict[str, int] = {}
    for m in mode_all[~y_all]:
        modes[m] = modes.get(m, 0) + 1
    n_pred = len(p_u)
    return {
        "interactions": len(y_all), "successes": int(y_all.sum()), "predicted": n_pred, "confusion": cm,
        "accuracy": (cm["FF"] + cm["SS"]) / n_pred, "precision": cm["SS"] / (cm["FS"] + cm["SS"]),
        "recall": cm["SS"] / (cm["SF"] + cm["SS"]), "calibration": cal, "evaluated": len(ps),
        "brier": float(np.mean((ps - ys) ** 2)),
        "log_loss": float(np.mean(-(ys * np.log(clip) + (1 - ys) * np.log(1 - clip)))),
        "ece": float(sum(c["n"] / len(ps) * abs(c["mean_p"] - c["rate"]) for c in cal)),
        "failure_modes": modes,
    }


def assert_matches(got: dict, want: dict) -> None:
    for k in ("interactions", "successes", "predicted", "evaluated", "confusion", "failure_modes"):
        assert got[k] == want[k], k
    for k in ("accuracy", "precision", "recall", "brier", "log_loss", "ece"):
        assert got[k] == pytest.approx(want[k], rel=1e-12, abs=1e-12), k
    assert len(got["calibration"]) == len(want["calibration"])
    for g, w in zip(got["calibration"], want["calibration"]):
        for k, v in w.items():
            assert g[k] == pytest.approx(v, rel=1e-12, abs=1e-12), (w["bin"], k)


# ----------------------------------------------------------------------------- tests

def test_every_number_equals_an_independent_recomputation(store):
    got = build_report(store, ["m-a"]).to_json_obj()
    assert_matches(got, independent([mission_arrays(store, "m-a")]))


def test_several_missions_pooled_and_per_mission(store):
    got = build_report(store).to_json_obj()  # all missions
    a, b = mission_arrays(store, "m-a"), mission_arrays(store, "m-b")
    assert set(got["missions"]) == {"m-a", "m-b"}
    assert_matches(got["missions"]["m-a"], independent([a]))
    assert_matches(got["missions"]["m-b"], independent([b]))
    assert_matches(got, independent([a, b]))
    assert got["confusion"] == {k: got["missions"]["m-a"]["confusion"][k] + got["missions"]["m-b"]["confusion"][k]
                                for k in ("FF", "FS", "SF", "SS")}


def test_other_discard_and_bin_counts(store):
    got = build_report(store, ["m-b"], discard_first=0, bins=7).to_json_obj()
    assert_matches(got, independent([mission_arrays(store, "m-b")], discard=0, bins=7))


def test_table2_bins_are_equal_count(store):
    r = build_report(store, ["m-a"]).pooled
    sizes = [b.n for b in r.calibration]
    assert len(sizes) == 10
    assert max(sizes) - min(sizes) <= 1
    assert sum(sizes) == r.predicted - 100 == r.evaluated
    assert sizes == sorted(sizes, reverse=True)  # ntile: the larger bins first
    # bins are ordered and disjoint in P̂
    for lo, hi in zip(r.calibration, r.calibration[1:]):
        assert lo.p_upper <= hi.p_lower
    assert all(b.delta == pytest.approx(b.median_p - b.s / b.n) for b in r.calibration)


def test_table2_discards_the_first_100_predictions(store):
    a = mission_arrays(store, "m-a")
    usable = a["p"][~np.isnan(a["p"])]
    r = build_report(store, ["m-a"]).pooled
    assert sum(b.n for b in r.calibration) == len(usable) - 100
    # the evaluation set is exactly the usable predictions after the first 100
    assert sum(b.s for b in r.calibration) == int(a["y"][~np.isnan(a["p"])][100:].sum())
    everything = build_report(store, ["m-a"], discard_first=0).pooled
    assert sum(b.n for b in everything.calibration) == len(usable)


def _hand_mission(store: Path, mission: str, rows: list[tuple[float | None, bool]]) -> None:
    pose = Pose(0.6, 0.05, 0.02, 0.0, 1.0, 0.0, 0.0)
    det, pred, out = [], [], []
    for i, (p, y) in enumerate(rows, start=1):
        env = dict(mission_id=mission, interaction_id=i, seq=i)
        det.append(Detection(**env, source="perc-1", object_key="o", task_key="t", config_key="c",
                             estimated_pose=pose, sigma=(0.01,) * 6))
        pred.append(Prediction(**env, source="pred-1", detection_source="perc-1", detection_seq=i, model_key="o/t/c",
                               model_version=i - 1, status="ok" if p is not None else "untrained", p_success=p,
                               p_failure=None if p is None else 1 - p))
        out.append(Outcome(**env, source="sim-1", success=y, failure_mode="none" if y else "missed_grasp",
                           fa_distance_m=0.01 if y else 0.2, end_pose=pose, desired_pose=pose, true_start_pose=pose))
    for kind, ev in (("detection", det), ("prediction", pred), ("outcome", out)):
        write_events(store, kind, mission, ev)


def test_table1_confusion_counts(tmp_path, store):
    # by hand: (P̂, success) → FF, FS, SF, SS; None is an untrained prediction (not counted)
    rows = [(None, True), (0.1, False), (0.2, False), (0.7, False), (0.3, True), (0.5, True), (0.9, True), (0.8, True)]
    _hand_mission(tmp_path, "hand", rows)
    r = build_report(tmp_path, ["hand"], discard_first=0, bins=2).pooled
    assert r.confusion == {"FF": 2, "FS": 1, "SF": 1, "SS": 3}
    assert (r.interactions, r.successes, r.predicted) == (8, 5, 7)
    assert r.accuracy == pytest.approx(5 / 7) and r.precision == pytest.approx(3 / 4) and r.recall == pytest.approx(3 / 4)
    assert [b.n for b in r.calibration] == [4, 3]
    assert r.failure_modes == {"missed_grasp": 3}
    # and on the synthetic 1000-interaction mission
    s = build_report(store, ["m-a"]).pooled
    assert sum(s.confusion.values()) == s.predicted == N - int(np.sum(np.isnan(mission_arrays(store, "m-a")["p"])))
    assert s.confusion == independent([mission_arrays(store, "m-a")])["confusion"]


def test_missing_store_is_a_typed_error(tmp_path):
    missing = tmp_path / "nope"
    with pytest.raises(StoreError) as e:
        build_report(missing)
    assert e.value.field == "store" and e.value.value == str(missing)


def test_unknown_mission_is_a_typed_error(store):
    with pytest.raises(StoreError) as e:
        build_report(store, ["m-zzz"])
    assert e.value.reason == "unknown_mission" and e.value.field == "mission" and e.value.value == "m-zzz"


def test_empty_store_is_a_typed_error(tmp_path):
    with pytest.raises(StoreError) as e:
        build_report(tmp_path)
    assert e.value.reason == "empty_store" and e.value.value == str(tmp_path)


@pytest.mark.parametrize("kw,field", [({"bins": 0}, "bins"), ({"discard_first": -1}, "discard_first")])
def test_bad_numbers_are_config_errors(store, kw, field):
    with pytest.raises(ConfigError) as e:
        build_report(store, ["m-a"], **kw)
    assert e.value.field == field


def test_cli_json_prints_one_object(store):
    from imrisk.ops import cmd_report

    p = argparse.ArgumentParser()
    cmd_report.add_arguments(p)
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert cmd_report.run(p.parse_args(["--store", str(store), "--mission", "m-a", "--json"])) == 0
    obj = json.loads(buf.getvalue())
    for k in ("interactions", "successes", "accuracy", "precision", "recall", "confusion", "calibration", "brier",
              "log_loss", "ece", "failure_modes"):
        assert k in obj
    assert set(obj["confusion"]) == {"FF", "FS", "SF", "SS"}
    assert set(obj["calibration"][0]) >= {"p_lower", "p_upper", "n", "s", "median_p", "rate", "delta"}
    assert "missions" not in obj
    assert math.isfinite(obj["brier"])


def test_paper_figures_carry_wilson_95_intervals():
    from imrisk.consumers.analysis.report import PAPER_FIGURES, wilson_ci95
    lo, hi = wilson_ci95(*PAPER_FIGURES["success rate"])  # 641 of 1000
    assert (round(lo, 3), round(hi, 3)) == (0.611, 0.670)  # centre (k + 1.92)/(n + 3.84), half-width ≈ 0.0297
    lo, hi = wilson_ci95(*PAPER_FIGURES["accuracy"])  # 670 of 999
    assert lo < 0.67 < hi and hi - lo == pytest.approx(2 * 1.96 * (0.67 * 0.33 / 999) ** 0.5, rel=0.01)
    assert wilson_ci95(0, 10)[0] == 0.0 and wilson_ci95(10, 10)[1] == pytest.approx(1.0)
    assert wilson_ci95(0, 0) == (0.0, 1.0)


def test_replication_says_whether_ours_falls_inside(tmp_path):
    from imrisk.consumers.analysis.report import replication
    # 8 interactions, 5 successes: 0.625 is inside the paper's success interval, accuracy 5/7 is not
    rows = [(None, True), (0.1, False), (0.2, False), (0.7, False), (0.3, True), (0.5, True), (0.9, True), (0.8, True)]
    _hand_mission(tmp_path, "hand", rows)
    rep = {x["figure"]: x for x in replication(build_report(tmp_path, ["hand"], discard_first=0, bins=2).pooled)}
    assert rep["success rate"]["ours"] == 5 / 8 and rep["success rate"]["inside"] is True
    assert rep["accuracy"]["ours"] == pytest.approx(5 / 7) and rep["accuracy"]["inside"] is False
    assert rep["SS share"]["ours"] == pytest.approx(3 / 7) and rep["SS share"]["paper"] == pytest.approx(543 / 999)


def test_two_identical_missions_are_named_and_warned_about_when_pooled(tmp_path, store, capsys):
    """Same seed and config give the same mission; pooling them counts it twice."""
    from imrisk.ops.cmd_report import write_report

    s = tmp_path / "dup"
    write_synthetic(s, "m-1", 200, 3)
    write_synthetic(s, "m-2", 200, 3)     # the same seed: the same interactions
    write_synthetic(s, "m-3", 200, 4)
    rep = build_report(s, discard_first=0)
    assert rep.identical == [["m-1", "m-2"]]
    assert rep.to_json_obj()["identical_missions"] == [["m-1", "m-2"]]
    assert build_report(s, ["m-1", "m-3"], discard_first=0).identical == []
    assert build_report(store).identical == []  # different seeds are not flagged
    out = write_report(s, tmp_path / "out", discard_first=0, figures=False)
    err = capsys.readouterr().err
    assert "warning: missions m-1, m-2 have the same interactions" in err
    assert "counts each of them 2 times" in out["markdown"].read_text()
