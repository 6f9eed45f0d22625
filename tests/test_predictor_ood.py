"""Paper 5.4 through the predictor: a model learned on Dataset 1 (eq. 8-10 sampled
detections) meets Dataset 2 (eq. 11 candidate sets, precise but biased).

The detections are the mission planner's own (``plan_detections``, perception
"sampled" then "candidates", same object/task/configuration, so the same model); the
outcomes are synthetic (eq.-8 logistic success for sampled, failure for candidates, as
all six of the paper's Dataset 2 entries failed) — no simulator needed for the fold.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from imrisk.consumers.core.predictor import PredictorCore
from imrisk.producers.mission import MissionPlan, plan_detections
from imrisk.schemas import Alert, Outcome, Prediction
from imrisk.schemas.testing import XI0
from model_support import p_success_of

N_SAMPLED = 600
N_CANDIDATES = 40


def outcome(det, success: bool, seq: int) -> Outcome:
    return Outcome(mission_id=det.mission_id, interaction_id=det.interaction_id, source="sim-1", seq=seq,
                   success=success, failure_mode="none" if success else "missed_grasp",
                   fa_distance_m=0.01 if success else 0.2, end_pose=XI0, desired_pose=XI0, true_start_pose=XI0)


def stream(seed: int = 3) -> list:
    rng = np.random.default_rng(seed)
    events = []
    sampled = plan_detections(MissionPlan("m-dataset1", interactions=N_SAMPLED, seed=seed, perception="sampled"))
    for det in sampled:
        events += [det, outcome(det, bool(rng.random() < p_success_of(det.sigma)), det.interaction_id)]
    cands = plan_detections(MissionPlan("m-dataset2", interactions=N_CANDIDATES, seed=seed, perception="candidates"))
    for det in cands:
        assert det.perception == "candidates" and det.n_candidates == 50
        events += [det, outcome(det, False, N_SAMPLED + det.interaction_id)]
    return events


@pytest.fixture(scope="module")
def published():
    core = PredictorCore()
    out = []
    for ev in stream():
        out += core.on_event(ev)
    return core, out


def _preds(out, mission):
    return {e.interaction_id: e for e in out if isinstance(e, Prediction) and e.mission_id == mission}


def test_dataset2_predictions_are_flagged_by_the_precision_test_and_re_observed(published):
    core, out = published
    p2 = _preds(out, "m-dataset2")
    assert len(p2) == N_CANDIDATES
    key = next(iter(p2.values())).model_key
    assert {p.model_key for p in _preds(out, "m-dataset1").values()} == {key}  # one model, learned on Dataset 1
    for p in p2.values():
        assert p.status == "ok" and p.ood_flag, p
        assert "precision test" in p.reason and "evidence test" not in p.reason
        assert p.recommendation == "re-observe"
        assert p.ood_score > norm.isf(1e-3)  # the precision p-value on the normal scale
    # the paper's 4.3: the GNB alone calls most of them safe (all six of its Dataset 2
    # entries failed, four were predicted successful); only the flag stops "proceed"
    assert np.mean([1.0 - p.p_success_gnb < core.default_policy.proceed_below for p in p2.values()]) > 0.5
    alerts = {a.interaction_id: a for a in out if isinstance(a, Alert) and a.mission_id == "m-dataset2"}
    assert set(alerts) == set(p2)
    assert all(a.alert_kind == "ood" and "precision test" in a.message and a.value == p2[i].ood_score
               for i, a in alerts.items())


def test_dataset1_predictions_after_warm_up_are_mostly_not_flagged(published):
    _, out = published
    p1 = _preds(out, "m-dataset1")
    after = [p for i, p in p1.items() if i > 80]  # both tests defined from 80 outcomes on
    assert all(p.ood_score is not None for p in after)
    rate = np.mean([p.ood_flag for p in after])
    assert rate <= 0.02, rate
    assert not any(p.ood_flag for i, p in p1.items() if i <= 80)  # warm-up: no test defined yet


def test_rebuild_from_the_log_reproduces_the_ood_scores_bit_for_bit(published):
    core, out = published
    fresh = PredictorCore()
    replayed = []
    for ev in stream():
        replayed += fresh.on_event(ev, replaying=True)
    got = {(p.mission_id, p.interaction_id): (p.ood_score, p.ood_flag, p.reason) for p in replayed
           if isinstance(p, Prediction)}
    want = {(p.mission_id, p.interaction_id): (p.ood_score, p.ood_flag, p.reason) for p in out
            if isinstance(p, Prediction)}
    assert got == want
    assert not any(isinstance(e, Alert) for e in replayed)  # past alerts are not re-published
    key = next(iter(core.models))
    assert fresh.models[key].model.to_state() == core.models[key].model.to_state()
