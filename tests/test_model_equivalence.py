"""The fast path against river's own ``predict_proba_one``: bit for bit (|Δp| = 0).

The guarantee we state is equality (``==``) of every probability, so the bound
asserted here is 0, not a tolerance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from river import naive_bayes

from imrisk.consumers.core.model import FEATURES, RiskModel
from model_support import S_EQ8, eq8_stream


def _assert_identical(m: RiskModel, q) -> float:
    ours = m.river_compatible_proba_one(q)
    theirs = m.river_predict_proba_one(q)
    assert list(ours) == list(theirs)
    assert ours == theirs, (ours, theirs)
    if m.status == "ok":
        p = m.predict_proba_one(q)
        assert p == {True: theirs[True], False: theirs[False]}
    return max((abs(ours[k] - theirs[k]) for k in theirs), default=0.0)


REGIMES = ["eq8", "rounded", "tiny", "one_class", "huge_queries", "first_label_false"]


@pytest.mark.parametrize("regime", REGIMES)
def test_eq3_fast_path_is_bit_identical_to_river(regime):
    rng = np.random.default_rng(1000 + REGIMES.index(regime))
    max_dp = 0.0
    n_checked = 0
    for stream in range(12):
        m = RiskModel()
        data = eq8_stream(int(rng.integers(1, 250)), seed=int(rng.integers(1 << 30)))
        for s, y in data:
            s = np.asarray(s)
            if regime == "rounded":  # repeated values: zero variances, exact ties
                s = np.round(s, 2)
            elif regime == "tiny":
                s = s * 1e-7
            elif regime == "one_class":
                y = True
            elif regime == "first_label_false" and m.version == 0:
                y = False
            m.learn_one(s, y)
            qscale = rng.choice([0.0, 1e-3, 1.0, 10.0] + ([1e6] if regime == "huge_queries" else []))
            q = np.abs(rng.normal(0, S_EQ8 * qscale))
            max_dp = max(max_dp, _assert_identical(m, q))
            n_checked += 1
    assert n_checked > 100
    assert max_dp == 0.0


def test_logsumexp_tie_branch_matches_river():
    # Both classes learn the same points: equal priors and Gaussians, so jll ties exactly.
    m = RiskModel()
    for s, _ in eq8_stream(20, seed=5):
        m.learn_one(s, True)
        m.learn_one(s, False)
    q = eq8_stream(1, seed=6)[0][0]
    jll = m._gnb.joint_log_likelihood(dict(zip(FEATURES, q)))
    assert jll[True] == jll[False]
    _assert_identical(m, q)
    p = m.predict_proba_one(q)
    # river's own answer is exp(-log 2) = 0.49999999999999994 for both; we repeat it.
    assert p[True] == p[False] and abs(p[True] - 0.5) <= 1e-16


def test_single_sample_per_class_all_variances_zero():
    m = RiskModel()
    m.learn_one((0.01,) * 6, True)
    m.learn_one((0.02,) * 6, False)
    for q in [(0.01,) * 6, (0.0,) * 6, (5.0,) * 6]:
        _assert_identical(m, q)


def test_fast_path_matches_a_bare_river_model_fed_the_same_dicts():
    # Independent of RiskModel's wrapped instance: a separate river GNB.
    bare = naive_bayes.GaussianNB()
    m = RiskModel()
    for s, y in eq8_stream(300, seed=11):
        x = dict(zip(FEATURES, s))
        bare.learn_one(x, y)
        m.learn_one(x, y)
    for q, _ in eq8_stream(300, seed=12):
        theirs = bare.predict_proba_one(dict(zip(FEATURES, q)))
        assert m.predict_proba_one(q) == {True: theirs[True], False: theirs[False]}


sig = st.floats(min_value=0.0, max_value=1.0, allow_nan=False, allow_infinity=False) | st.sampled_from(
    [0.0, 5e-324, 1e-300, 1e-9, 0.015, 0.04]
)


@settings(max_examples=150, deadline=None)
@given(
    stream=st.lists(st.tuples(st.tuples(*[sig] * 6), st.booleans()), min_size=1, max_size=25),
    q=st.tuples(*[sig] * 6),
)
def test_eq3_fast_path_property(stream, q):
    m = RiskModel()
    for s, y in stream:
        m.learn_one(s, y)
        _assert_identical(m, q)
    assert not any(math.isnan(v) for v in m.river_compatible_proba_one(q).values())


def test_class_missing_a_feature_gaussian_matches_rivers_floor():
    # Not reachable through learn_one (all six always learned), but a snapshot can lack
    # a feature for one class: river then uses log(1e-9) for it, and so must we.
    m = RiskModel()
    for s, y in eq8_stream(200, seed=13):
        m.learn_one(s, y)
    state = m.to_state()
    del state["classes"][0]["features"]["sigma_pitch_rad"]
    r = RiskModel.from_state(state)
    assert "sigma_pitch_rad" not in r._gnb.gaussians[state["classes"][0]["label"]]
    for q, _ in eq8_stream(200, seed=14):
        _assert_identical(r, q)
    assert r.predict_proba_one(q) != m.predict_proba_one(q)
