"""The published probability on real-like streams (issue #14's promises, at test size).

Streams of :mod:`imrisk.producers.reallike` (correlated log-normal sigma, exact zeros on
one axis, a known logistic truth in log sigma) are folded through the real
PredictorCore, prequentially. Fixed seeds; each bound is the issue's target itself, not
a number fitted to these seeds (``imrisk bench experts`` runs 5 seeds x 4 failure rates
and prints the margins).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from imrisk.consumers.core.metrics import expected_calibration_error
from imrisk.ops.cmd_eval import decision_shares, events_of, fold
from imrisk.producers.reallike import reallike_stream
from imrisk.schemas.events import EXPERT_NAMES


def _run(n, seed, failure_rate):
    s = reallike_stream(n, seed, correlation=0.5, failure_rate=failure_rate)
    data = {"sigma": s.sigma, "success": s.success, "n": n,
            "keys": np.array([["o", "t", "c"]] * n, dtype=object)}
    preds = fold(*events_of(data))
    return s, preds


def _arr(preds, attr, fill=0.5):
    return np.array([fill if getattr(p, attr) is None else getattr(p, attr) for p in preds])


@pytest.fixture(scope="module", params=[(0, 0.15), (1, 0.6)], ids=["fail15", "fail60"])
def stream(request):
    seed, fr = request.param
    return _run(3000, seed, fr)


def test_published_brier_is_within_001_of_the_truth_over_interactions_501_to_3000(stream):
    s, preds = stream
    y = s.success.astype(float)
    p = _arr(preds, "p_success")
    sl = slice(500, 3000)
    gap = np.mean((p[sl] - y[sl]) ** 2) - np.mean((s.p_true[sl] - y[sl]) ** 2)
    assert gap <= 0.01, gap


def test_published_brier_is_at_or_below_the_running_base_rate_at_every_checkpoint_after_50(stream):
    s, preds = stream
    y = s.success.astype(float)
    p = _arr(preds, "p_success")
    base = _arr(preds, "p_success_base")
    for t in range(100, 3001, 50):
        assert np.mean((p[:t] - y[:t]) ** 2) <= np.mean((base[:t] - y[:t]) ** 2), t


def test_published_ece_over_3000_is_at_most_003(stream):
    s, preds = stream
    ok = [i for i, p in enumerate(preds) if p.p_success is not None]
    ece = expected_calibration_error([preds[i].p_success for i in ok], [bool(s.success[i]) for i in ok])
    assert ece <= 0.03, ece


def test_decisions_on_the_published_probability_fail_less_often_after_proceed_than_the_raw_gnbs():
    """On a 3000-interaction real-like stream (seed 1, 40 % failures; measured: published
    1439 proceed of which 11.6 % failed, raw GNB 1910 of which 19.7 % failed). The test
    asserts the fall is significant by a one-sided two-proportion z-test at 1 % (z > 2.33)
    and at least 3 points."""
    s = reallike_stream(3000, 1, correlation=0.5, failure_rate=0.4)
    data = {"sigma": s.sigma, "success": s.success, "n": 3000, "keys": np.array([["o", "t", "c"]] * 3000, dtype=object)}
    d = decision_shares(fold(*events_of(data)), s.success)
    n1, p1, n2, p2 = d["proceed"], d["failed_proceed_share"], d["gnb_proceed"], d["gnb_failed_proceed_share"]
    pooled = (p1 * n1 + p2 * n2) / (n1 + n2)
    z = (p2 - p1) / math.sqrt(pooled * (1 - pooled) * (1 / n1 + 1 / n2))
    assert p2 - p1 >= 0.03 and z > 2.33, d


def test_every_prediction_carries_each_expert_and_weights_that_sum_to_one(stream):
    _, preds = stream
    for p in preds[10:]:
        w = [getattr(p, f"weight_{e}") for e in EXPERT_NAMES]
        assert all(x is not None for x in w) and abs(sum(w) - 1.0) < 1e-9
        assert p.aggregation == "mixture"
        assert abs(p.p_success + p.p_failure - 1.0) < 1e-12
        assert min(p.p_success_gnb, p.p_success_lr_log, p.p_success_base) >= 0.0
