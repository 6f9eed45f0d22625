"""Out-of-distribution score: what the evidence can see, and what it cannot.

Measured on eq.-8 data (5 seeds, 1000 learned, 4000 fresh in-distribution points):
false-flag rate at the default threshold 4.0 was 0.35-0.83 %; sigma 10x the largest
learned scored 67-71; a tight sigma (scale 0.1) scored below 0.9.
"""

from __future__ import annotations

import numpy as np
import pytest
from river import naive_bayes
from scipy.special import logsumexp

from imrisk.consumers.model import FEATURES, RiskModel
from test_model_support import eq8_sigmas, eq8_stream


@pytest.fixture(scope="module")
def trained():
    m = RiskModel()
    data = eq8_stream(1000, seed=21)
    for s, y in data:
        m.learn_one(s, y)
    return m, np.array([s for s, _ in data])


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
    # one component alone far out is enough
    one = seen.mean(axis=0).copy()
    one[4] = seen[:, 4].max() * 10
    assert m.is_ood(one)


def test_dataset2_tight_but_biased_detection_is_not_ood(trained):
    # Paper 5.4: Dataset 2 was precise but wrong (biased mean, tight spread). Its sigma
    # is small, inside the learned range: the evidence is ordinary and OOD cannot flag it.
    # This test pins that limit; it is not a feature.
    m, _ = trained
    tight = eq8_sigmas(200, seed=24, scale=0.1)
    assert not any(m.is_ood(q) for q in tight)


def test_ood_score_undefined_until_reference_is_ready():
    m = RiskModel(ood_warmup=50, ood_min_reference=30)
    data = eq8_stream(200, seed=25)
    q = data[0][0]
    for i, (s, y) in enumerate(data):
        assert (m.ood_score(q) is None) == (m.ood_reference["n"] < 30)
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
