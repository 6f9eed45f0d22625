"""The predictor's fold: predict before learn, mission order, exactly once, replay = live."""

from __future__ import annotations

import random
from dataclasses import replace

import numpy as np
import pytest

from imrisk.consumers.core.predictor import PredictorCore
from imrisk.schemas import Detection, Outcome, Prediction
from imrisk.schemas.testing import XI0

S = np.array([0.015, 0.015, 0.015, 0.04, 0.04, 0.04])


def mission(n: int, seed: int = 7, mission_id: str = "m-1", object_key: str = "pump-part"):
    """Eq. 8 σ and an outcome whose failure odds grow with Σσ/s (test data only)."""
    rng = np.random.default_rng(seed)
    events = []
    for i in range(1, n + 1):
        sigma = np.abs(rng.normal(0, S))
        z = float((sigma / S).sum())
        success = bool(rng.random() < 1 / (1 + np.exp(z - 4.5)))
        det = Detection(mission_id=mission_id, interaction_id=i, source="perception-1", seq=i,
                        object_key=object_key, task_key="pick-place", config_key="panda-sim",
                        estimated_pose=XI0, sigma=tuple(float(x) for x in sigma))
        oc = Outcome(mission_id=mission_id, interaction_id=i, source="sim-1", seq=i, success=success,
                     failure_mode="none" if success else "missed_grasp", fa_distance_m=0.01 if success else 0.2,
                     end_pose=XI0, desired_pose=XI0, true_start_pose=XI0)
        events.append((det, oc))
    return events


def run(core: PredictorCore, stream, **kw):
    out = []
    for ev in stream:
        out += core.on_event(ev, **kw)
    return out


def preds(events):
    return {e.interaction_id: e for e in events if isinstance(e, Prediction)}


def test_sequential_mission_predicts_each_interaction_before_learning_it():
    core = PredictorCore()
    stream = [e for pair in mission(50) for e in pair]
    p = preds(run(core, stream))
    assert sorted(p) == list(range(1, 51))
    assert p[1].status == "untrained" and p[1].p_success is None and p[1].model_version == 0
    for i, pr in p.items():
        assert pr.model_version == i - 1  # exactly the outcomes before i (eq. 3-4 prequential)
    assert core.counts["learned"] == 50


def test_prequential_holds_detections_until_earlier_outcomes_are_learned():
    """Many in flight, outcomes in scrambled order: same predictions as one at a time."""
    pairs = mission(120, seed=3)
    ref = preds(run(PredictorCore(), [e for pair in pairs for e in pair]))
    rng = random.Random(5)
    dets = [d for d, _ in pairs]
    ocs = [o for _, o in pairs]
    stream = []
    k = 0
    while dets or ocs:  # up to 8 detections ahead of outcomes, outcomes out of order
        if dets and (len(stream) - k < 8 or not ocs):
            stream.append(dets.pop(0))
        else:
            j = rng.randrange(min(4, len(ocs)))
            stream.append(ocs.pop(j))
            k += 1
    got = preds(run(PredictorCore(), stream))
    assert got.keys() == ref.keys()
    for i in ref:
        assert got[i].p_success == ref[i].p_success  # bit-identical, not approximately
        assert got[i].model_version == i - 1


def test_outcome_before_its_detection_is_matched_and_learned_once():
    (d1, o1), (d2, o2) = mission(2)
    core = PredictorCore()
    assert run(core, [o1, o1, d1]) and core.counts["learned"] == 1
    assert core.counts["duplicate_outcomes"] == 1
    run(core, [o2, d2, replace(o2, source="sim-2", seq=99)])
    assert core.counts["learned"] == 2 and core.counts["duplicate_outcomes"] == 2


def test_replay_equals_live_bit_for_bit():
    pairs = mission(200, seed=11)
    live = PredictorCore()
    published = preds(run(live, [e for pair in pairs for e in pair]))
    # rebuild from the log: history holds detections, outcomes and the published predictions
    log = list(published.values()) + [e for pair in pairs for e in pair]  # predictions are fetched first
    rebuilt = PredictorCore()
    assert preds(run(rebuilt, log, replaying=True)) == {}  # nothing new to publish
    fresh = PredictorCore()
    replayed = preds(run(fresh, [e for pair in pairs for e in pair], replaying=True))
    assert {i: p.p_success for i, p in replayed.items()} == {i: p.p_success for i, p in published.items()}
    key = pairs[0][0].model_key
    probe = (0.01, 0.01, 0.01, 0.03, 0.03, 0.03)
    assert rebuilt.models[key].model.predict_proba_one(probe) == live.models[key].model.predict_proba_one(probe)


def test_restart_mid_mission_continues_without_double_learning():
    pairs = mission(100, seed=2)
    stream = [e for pair in pairs for e in pair]
    ref = PredictorCore()
    ref_p = preds(run(ref, stream))
    first = PredictorCore()
    before = run(first, stream[:87])  # crash after 87 events
    history = stream[:87] + [e for e in before if isinstance(e, Prediction)]
    second = PredictorCore()
    run(second, history, replaying=True)
    after = run(second, stream[80:])  # live resumes with some overlap (duplicates)
    all_p = {**preds(before), **preds(after)}
    assert {i: p.p_success for i, p in all_p.items()} == {i: p.p_success for i, p in ref_p.items()}
    assert second.counts["learned"] == 100
    key = pairs[0][0].model_key
    assert second.models[key].model.to_state() == ref.models[key].model.to_state()


def test_one_model_per_object_task_configuration():
    a = mission(30, seed=1, object_key="pump-part")
    b = mission(30, seed=2, object_key="valve-handle", mission_id="m-2")
    core = PredictorCore()
    run(core, [e for pair in a for e in pair] + [e for pair in b for e in pair])
    assert set(core.models) == {"pump-part/pick-place/panda-sim", "valve-handle/pick-place/panda-sim"}
    assert all(st.model.version == 30 for st in core.models.values())


def test_live_protocol_predicts_at_once_and_missing_outcome_blocks_nothing():
    pairs = mission(40, seed=4)
    core = PredictorCore("live")
    out = []
    for i, (d, o) in enumerate(pairs):
        out += core.on_event(d)
        if i != 5:  # interaction 6 is aborted on advice and never reports
            out += core.on_event(o)
    p = preds(out)
    assert sorted(p) == list(range(1, 41))
    assert p[40].model_version == 38 and p[40].protocol == "live"


def test_aborted_outcome_is_not_learned_but_unblocks_prequential_order():
    pairs = mission(10)
    core = PredictorCore()
    stream = []
    for i, (d, o) in enumerate(pairs):
        stream += [d, replace(o, failure_mode="aborted", success=False) if i == 3 else o]
    p = preds(run(core, stream))
    assert len(p) == 10 and core.counts["aborted"] == 1 and p[10].model_version == 8


def test_decision_support_and_metrics_events():
    pairs = mission(300, seed=9)
    core = PredictorCore(metrics_every=100)
    out = run(core, [e for pair in pairs for e in pair])
    p = preds(out)
    for pr in p.values():
        if pr.status == "ok":
            assert pr.expected_cost == pytest.approx(pr.p_failure * 100.0)
            assert pr.recommendation in ("proceed", "re-observe", "abort")
    mets = [e for e in out if e.KIND == "metrics"]
    assert [m.n_outcomes for m in mets] == [100, 200, 300]
    m = mets[-1]
    assert m.cm_ff + m.cm_fs + m.cm_sf + m.cm_ss == m.n_predicted
    import json
    extra = json.loads(m.calibration_json)
    assert len(extra["bins"]) == 10 and sum(b["n"] for b in extra["bins"]) == m.n_predicted - 100
