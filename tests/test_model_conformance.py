"""RiskModel conformance, in the spirit of river's estimator checks.

Inputs not mutated, learning order deterministic, snapshot and pickle round-trips
identical, untrained/one-class behaviour honest, degenerate variances safe, bad inputs
refused without changing the model.
"""

from __future__ import annotations

import copy
import json
import math
import pickle

import numpy as np
import pytest

from imrisk.consumers.core.model import FEATURES, ModelInputError, RiskModel
from model_support import learned_both_ways, eq8_stream

QUERIES = [s for s, _ in eq8_stream(300, seed=99)] + [(0.0,) * 6, (1.0,) * 6]


def _trained(n=400, seed=3) -> RiskModel:
    m = RiskModel()
    for s, y in eq8_stream(n, seed):
        m.learn_one(s, y)
    return m


def _answers(m: RiskModel):
    return [(m.predict_proba_one(q), m.log_evidence(q), m.ood_score(q)) for q in QUERIES]


def test_untrained_model_returns_none_not_an_invented_number():
    m = RiskModel()
    q = QUERIES[0]
    assert m.status == "untrained" and m.version == 0
    assert m.predict_proba_one(q) is None
    assert m.river_compatible_proba_one(q) == {} == m.river_predict_proba_one(q)
    assert m.log_evidence(q) is None and m.ood_score(q) is None and not m.is_ood(q)
    a = m.assess(q)
    assert (a.status, a.p_success, a.p_failure, a.ood_flag) == ("untrained", None, None, False)


def test_one_class_seen_returns_none_while_river_says_certain():
    m = RiskModel()
    for s, _ in eq8_stream(5, seed=1):
        m.learn_one(s, False)
    q = QUERIES[0]
    assert m.status == "one_class" and m.version == 5
    assert m.river_predict_proba_one(q) == {False: 1.0}  # river's convention
    assert m.river_compatible_proba_one(q) == {False: 1.0}
    assert m.predict_proba_one(q) is None
    assert m.assess(q).status == "one_class"
    m.learn_one(QUERIES[1], True)
    assert m.status == "ok" and set(m.predict_proba_one(q)) == {True, False}


@pytest.mark.parametrize("kind", ["dict", "list", "tuple", "ndarray"])
def test_inputs_are_not_mutated(kind):
    m = _trained(50)
    s = QUERIES[3]
    x = {"dict": dict(zip(FEATURES, s)), "list": list(s), "tuple": tuple(s), "ndarray": np.array(s)}[kind]
    before = copy.deepcopy(x)
    m.predict_proba_one(x)
    m.assess(x)
    m.learn_one(x, True)
    if kind == "ndarray":
        assert (x == before).all()
    else:
        assert x == before and type(x) is type(before)


def test_mapping_key_order_does_not_matter():
    m = _trained(200)
    s = QUERIES[7]
    shuffled = dict(reversed(list(zip(FEATURES, s))))
    assert m.predict_proba_one(shuffled) == m.predict_proba_one(s)
    m2 = _trained(200)
    m.learn_one(shuffled, False)
    m2.learn_one(s, False)
    assert m.to_state() == m2.to_state()


def test_learning_is_deterministic():
    a, b = _trained(), _trained()
    assert a.to_state() == b.to_state()
    assert _answers(a) == _answers(b)


def test_learning_order_changes_state_only_by_float_rounding():
    # Welford in a different order is the same statistic up to rounding: counts
    # identical, predictions close, not necessarily equal bits (no guarantee claimed).
    a, b = learned_both_ways(eq8_stream(400, seed=3))
    assert a.class_counts == b.class_counts
    for q in QUERIES[:50]:
        assert abs(a.predict_proba_one(q)[True] - b.predict_proba_one(q)[True]) < 1e-9


def test_snapshot_round_trip_is_bit_identical_through_json():
    m = _trained()
    text = json.dumps(m.to_state())
    r = RiskModel.from_state(json.loads(text))
    assert r.to_state() == m.to_state()
    assert _answers(r) == _answers(m)
    # and both keep learning identically
    for s, y in eq8_stream(100, seed=8):
        m.learn_one(s, y)
        r.learn_one(s, y)
    assert _answers(r) == _answers(m)
    assert r.river_predict_proba_one(QUERIES[0]) == m.river_predict_proba_one(QUERIES[0])


def test_snapshot_of_untrained_and_one_class_models():
    for n_fail in (0, 3):
        m = RiskModel()
        for s, _ in eq8_stream(n_fail, seed=2):
            m.learn_one(s, False)
        r = RiskModel.from_state(json.loads(json.dumps(m.to_state())))
        assert r.status == m.status and r.version == m.version
        assert r.river_compatible_proba_one(QUERIES[0]) == m.river_compatible_proba_one(QUERIES[0])


def test_snapshot_rejects_foreign_state():
    with pytest.raises(ModelInputError, match="format"):
        RiskModel.from_state({"format": "something else"})
    st = RiskModel().to_state()
    st["state_version"] = 99
    with pytest.raises(ModelInputError, match="state_version=99"):
        RiskModel.from_state(st)


def test_snapshot_refuses_version_1_and_a_histogram_that_disagrees_with_the_classes():
    st = _trained(100).to_state()
    with pytest.raises(ModelInputError, match="state_version=1"):
        RiskModel.from_state({**st, "state_version": 1})  # no histogram: rebuild from the log
    bad = json.loads(json.dumps(st))
    bad["sigma_histogram"] = _trained(99).to_state()["sigma_histogram"]
    with pytest.raises(ModelInputError) as e:
        RiskModel.from_state(bad)
    assert e.value.field == "sigma_histogram"


def test_pickle_round_trip_is_bit_identical():
    m = _trained()
    r = pickle.loads(pickle.dumps(m))
    assert _answers(r) == _answers(m)
    for s, y in eq8_stream(50, seed=9):
        m.learn_one(s, y)
        r.learn_one(s, y)
    assert r.to_state() == m.to_state()


def test_zero_variance_feature_in_one_class_does_not_crash():
    # Every failure has exactly the same sigma_z: that class's z-Gaussian has variance 0.
    m = RiskModel()
    for i, (s, y) in enumerate(eq8_stream(200, seed=4)):
        s = list(s)
        if not y:
            s[2] = 0.01
        m.learn_one(s, y)
    for q in QUERIES[:50] + [(0.01,) * 6]:
        p = m.predict_proba_one(q)
        assert all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in p.values())
        assert p == {k: v for k, v in m.river_predict_proba_one(q).items()}


@pytest.mark.parametrize(
    "bad, field, reason",
    [
        ((0.01, 0.01, -0.001, 0.01, 0.01, 0.01), "sigma_z_m", "negative_sigma"),
        ((0.01, 0.01, 0.01, float("nan"), 0.01, 0.01), "sigma_roll_rad", "non_finite"),
        ((0.01, 0.01, 0.01, 0.01, 0.01, float("inf")), "sigma_yaw_rad", "non_finite"),
        ((0.01,) * 5, "sigma", "wrong_length"),
        ({k: 0.01 for k in FEATURES[:5]}, "sigma_yaw_rad", "missing_field"),
        ({**{k: 0.01 for k in FEATURES}, "sigma_w": 0.1}, "sigma_w", "unexpected_field"),
        ((0.01, "x", 0.01, 0.01, 0.01, 0.01), "sigma_y_m", "wrong_type"),
        ("abcdef", "sigma", "wrong_type"),
    ],
)
def test_bad_sigma_is_refused_and_named(bad, field, reason):
    m = _trained(60)
    before = m.to_state()
    for call in (lambda: m.learn_one(bad, True), lambda: m.predict_proba_one(bad), lambda: m.assess(bad)):
        with pytest.raises(ModelInputError) as e:
            call()
        assert e.value.field == field and e.value.reason == reason
        assert field in str(e.value)
    assert m.to_state() == before


@pytest.mark.parametrize("label", [1, 0, "success", None, 1.0])
def test_non_bool_label_is_refused(label):
    m = _trained(10)
    v = m.version
    with pytest.raises(ModelInputError, match="success="):
        m.learn_one(QUERIES[0], label)
    assert m.version == v


def test_numpy_bool_label_is_accepted_as_bool():
    m = RiskModel()
    m.learn_one(QUERIES[0], np.bool_(True))
    assert m.class_counts == {True: 1}


def test_version_counts_outcomes():
    m = _trained(123)
    assert m.version == 123 == sum(m.class_counts.values())
    assert m.assess(QUERIES[0]).model_version == 123


def test_p_success_of_validated_features_is_predict_proba_ones_and_learning_is_unchanged():
    """`p_success_xs` (the ensemble's GNB expert) is `predict_proba_one(xs)[True]` in every
    state (None until both classes), and the numbers it keeps for the next learn change
    nothing the model learns."""
    from imrisk.consumers.core.model import as_features
    a, b = RiskModel(), RiskModel()
    for s, y in eq8_stream(300, 5):
        xs = as_features(s)
        p = a.predict_proba_one(s)
        assert a.p_success_xs(xs) == (None if p is None else p[True])
        a.learn_xs(xs, y)  # after p_success_xs kept its numbers
        b.learn_one(s, y)
    assert a.to_state() == b.to_state()
