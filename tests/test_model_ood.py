"""Out-of-distribution: the evidence test (sigma unlikely) and the precision test
(sigma below the learned values on every axis at once: the paper's Dataset 2, 5.4).

Measured (model trained on eq.-8 outcomes, 5 seeds each, 4000 fresh in-distribution
points and 200 Dataset 2 detections from ``generate_candidates`` per seed):

* in-distribution, flagged by either test: 0.45-1.40 % after 500 outcomes, 0.47-0.85 %
  after 1000 (evidence test 0.22-1.32 %; precision test 0.075-0.225 %, nominal 0.1 %);
* Dataset 2: 1000/1000 flagged by the precision test (largest p 6.1e-4 < 1e-3),
  0/1000 by the evidence test (largest evidence score 0.20 — ordinary, which is why
  the precision test exists); their ood_score (= norm.isf(p)) was 3.24-3.57+;
* precision test alone, from its histogram only (20 seeds x 5000 points): false-flag
  rate 0.09 / 0.11 / 0.10 % after 50 / 80 / 500 outcomes; Dataset 2 flagged 97.7 /
  98.7 / 100 %;
* sigma 10x the largest learned: evidence score 67-71.
* fully correlated axes (one |N(0,1)| scaling all six): 31-33 % false flags, the
  ``alpha ** (1/6)`` the independence assumption predicts (a limit, pinned below).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from river import naive_bayes
from scipy.special import logsumexp
from scipy.stats import norm

from imrisk.consumers.core.model import FEATURES, RiskModel
from imrisk.producers.perception import detection_from_candidates, generate_candidates
from imrisk.producers.task import DEFAULT_TASK, pose_from_xyzrpy
from model_support import learned_both_ways, S_EQ8, eq8_sigmas, eq8_stream


def dataset2_sigmas(n: int, seed: int) -> list[np.ndarray]:
    """sigma of n eq.-11 candidate sets (50 candidates, default spread and bias), on the
    default start pose and on random true poses (position and yaw)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        true_pose = DEFAULT_TASK.start_pose if i % 5 == 0 else pose_from_xyzrpy(
            [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.0, 0.2), 0.0, 0.0,
             rng.uniform(-math.pi, math.pi)])
        cs = generate_candidates(rng, true_pose)
        out.append(detection_from_candidates(cs.candidates, cs.ground_truth, true_pose).sigma)
    return out


@pytest.fixture(scope="module")
def trained():
    m = RiskModel()
    data = eq8_stream(1000, seed=21)
    for s, y in data:
        m.learn_one(s, y)
    return m, np.array([s for s, _ in data])


@pytest.fixture(scope="module", params=[0, 1, 2])
def trained_500(request):
    m = RiskModel()
    for s, y in eq8_stream(500, seed=100 + request.param):
        m.learn_one(s, y)
    return m, request.param


# ------------------------------------------------------------------ evidence test
def test_log_evidence_is_logsumexp_of_river_joint_log_likelihood(trained):
    m, _ = trained
    for q in eq8_sigmas(200, seed=22):
        jll = m._gnb.joint_log_likelihood(dict(zip(FEATURES, q)))
        assert m.log_evidence(q) == float(logsumexp(list(jll.values())))


def test_in_distribution_points_are_rarely_flagged(trained):
    m, _ = trained
    fresh = eq8_sigmas(4000, seed=23)
    rate = np.mean([m.is_ood(q) for q in fresh])
    assert rate <= 0.02


def test_sigma_ten_times_anything_seen_is_flagged(trained):
    m, seen = trained
    far = seen.max(axis=0) * 10
    assert m.ood_score(far) > m.ood_threshold
    assert m.is_ood(far) and m.assess(far).ood_flag
    assert m.assess(far).ood_tests == ("evidence",)
    # one component alone far out is enough
    one = seen.mean(axis=0).copy()
    one[4] = seen[:, 4].max() * 10
    assert m.is_ood(one)


def test_ood_score_undefined_until_reference_is_ready():
    m = RiskModel(ood_warmup=50, ood_min_reference=30)
    data = eq8_stream(200, seed=25)
    q = data[0][0]
    for i, (s, y) in enumerate(data):
        assert (m.evidence_score(q) is None) == (m.ood_reference["n"] < 30)
        m.learn_one(s, y)
    assert m.ood_reference["n"] == 200 - 50
    assert m.ood_score(q) is not None


def test_reference_is_prequential_not_self_scored():
    # The reference value for a sample is its evidence *before* it was learned.
    m = RiskModel(ood_warmup=0, ood_min_reference=2)
    data = eq8_stream(40, seed=26)
    expected = []
    bare = naive_bayes.GaussianNB()
    for s, y in data:
        x = dict(zip(FEATURES, s))
        if len(bare.class_counts) == 2:
            expected.append(float(logsumexp(list(bare.joint_log_likelihood(x).values()))))
        bare.learn_one(x, y)
        m.learn_one(s, y)
    assert m.ood_reference["n"] == len(expected)
    assert m.ood_reference["mean"] == pytest.approx(np.mean(expected), rel=1e-12)
    assert m.ood_reference["std"] == pytest.approx(np.std(expected, ddof=1), rel=1e-9)


# ----------------------------------------------------------------- precision test
def test_paper_5_4_dataset2_detections_are_flagged_by_the_precision_test(trained_500):
    m, seed = trained_500
    assessed = [m.assess(q) for q in dataset2_sigmas(100, seed=300 + seed)]
    flagged = np.mean([a.ood_flag and "precision" in a.ood_tests for a in assessed])
    assert flagged >= 0.95
    a = assessed[0]
    assert "precision test" in a.ood_reason and a.ood_precision_p < m.ood_precision_alpha


def test_paper_5_4_the_evidence_alone_cannot_see_dataset2(trained_500):
    # Why the precision test exists: a tight sigma is high density under the learned
    # half-normal-shaped Gaussians, so the evidence score is ordinary.
    m, seed = trained_500
    scores = [m.evidence_score(q) for q in dataset2_sigmas(50, seed=400 + seed)]
    assert max(scores) < m.ood_threshold


def test_fresh_eq8_detections_are_rarely_flagged_by_either_test(trained_500):
    m, seed = trained_500
    assessed = [m.assess(q) for q in eq8_sigmas(4000, seed=200 + seed)]
    assert np.mean([a.ood_flag for a in assessed]) <= 0.02
    # the precision test's share stays near its nominal alpha = 0.1 % (binomial sd 0.05 %)
    assert np.mean(["precision" in a.ood_tests for a in assessed]) <= 0.005


def test_precision_p_is_max_axis_cdf_to_the_sixth(trained):
    m, seen = trained
    n = len(seen)
    for q in eq8_sigmas(100, seed=27):
        m_hist = m.sigma_histogram.max_cdf(list(q))
        assert m.precision_p(q) == pytest.approx(m_hist**6, rel=1e-14)
        # the histogram's CDF is the smoothed empirical one, up to interpolation in a bin
        exact = max(((seen[:, k] < q[k]).sum() + 1) / (n + 2) for k in range(6))
        assert m_hist == pytest.approx(exact, abs=0.01)


def test_precision_p_is_near_uniform_in_distribution(trained):
    m, _ = trained
    p = np.array([m.precision_p(q) for q in eq8_sigmas(4000, seed=28)])
    assert abs(np.mean(p < 0.1) - 0.1) < 0.025
    assert abs(np.mean(p < 0.5) - 0.5) < 0.04


def test_a_too_precise_sigma_scores_on_the_normal_scale(trained):
    m, _ = trained
    tight = eq8_sigmas(1, seed=24, scale=0.1)[0]
    a = m.assess(tight)
    assert a.ood_flag and a.ood_tests == ("precision",)
    assert a.ood_score == float(norm.isf(a.ood_precision_p)) > a.ood_evidence_score
    # and an ordinary sigma's score is the larger of the two as well
    q = eq8_sigmas(1, seed=29)[0]
    b = m.assess(q)
    assert b.ood_score == max(b.ood_evidence_score, float(norm.isf(b.ood_precision_p)))


def test_exact_zero_sigma_is_too_precise_once_learned_sigmas_are_not(trained):
    m, _ = trained
    a = m.assess((0.0,) * 6)
    assert "precision" in a.ood_tests  # perfect perception is unlike eq.-8 data


def test_only_every_axis_low_at_once_is_flagged(trained):
    m, seen = trained
    q = np.array(dataset2_sigmas(1, seed=30)[0])
    assert m.is_ood(q)
    q[3] = np.median(seen[:, 3])  # one ordinary axis is enough to clear the precision test
    assert "precision" not in m.assess(q).ood_tests


def test_precision_p_undefined_during_warm_up():
    m = RiskModel(ood_precision_min_n=80)
    data = eq8_stream(100, seed=31)
    q = dataset2_sigmas(1, seed=32)[0]
    for i, (s, y) in enumerate(data):
        assert (m.precision_p(q) is None) == (i < 80)
        assert m.assess(q).ood_flag == (m.precision_p(q) is not None and m.precision_p(q) < 1e-3)
        m.learn_one(s, y)


def test_learned_precise_detections_stop_being_ood():
    # The test says "more precise than anything learned": once such outcomes are
    # learned, the histogram holds them and the flag stops.
    m = RiskModel()
    for s, y in eq8_stream(300, seed=33):
        m.learn_one(s, y)
    d2 = dataset2_sigmas(200, seed=34)
    assert m.is_ood(d2[0])
    for q in d2[1:]:
        m.learn_one(q, False)
    assert not m.is_ood(d2[0])


def test_precision_test_assumes_independent_axes():
    # A limit, not a feature: if one factor scales all six sigma, "all six low" is not
    # rare and m ** 6 understates p; the false-flag rate becomes ~ alpha ** (1/6).
    rng = np.random.default_rng(35)
    m = RiskModel()
    for _ in range(500):
        s = np.abs(rng.normal()) * S_EQ8
        m.learn_one(s, bool(rng.random() < 0.6))
    fresh = [np.abs(rng.normal()) * S_EQ8 for _ in range(2000)]
    rate = np.mean(["precision" in m.assess(q).ood_tests for q in fresh])
    assert 0.2 < rate < 0.45  # alpha ** (1/6) = 0.316


# ----------------------------------------------------------------- determinism
def test_rebuild_from_the_same_outcomes_gives_identical_scores_bit_for_bit():
    data = eq8_stream(600, seed=36)
    queries = list(eq8_sigmas(200, seed=37)) + dataset2_sigmas(20, seed=38) + [(0.0,) * 6]
    runs = []
    for _ in range(2):
        m = RiskModel()
        for s, y in data:
            m.learn_one(s, y)
        runs.append((m.to_state(), [m.assess(q) for q in queries]))
    assert runs[0] == runs[1]  # frozen dataclasses: every float compared with ==
    restored = RiskModel.from_state(json.loads(json.dumps(runs[0][0])))
    assert [restored.assess(q) for q in queries] == runs[0][1]


def test_histogram_state_is_independent_of_learning_order():
    # Integer counts: the precision test is bit-identical whatever the order (the
    # evidence reference and river's Welford sums are only equal up to rounding).
    a, b = learned_both_ways(eq8_stream(400, seed=39))
    assert a.sigma_histogram == b.sigma_histogram
    for q in eq8_sigmas(100, seed=40):
        assert a.precision_p(q) == b.precision_p(q)
