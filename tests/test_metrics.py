"""Prequential metrics checked against the paper's numbers and a numpy recomputation."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from imrisk.consumers.core.metrics import (
    MetricsInputError,
    PrequentialMetrics,
    calibration_table,
    equal_count_bounds,
    expected_calibration_error,
)
from imrisk.consumers.core.model import RiskModel
from model_support import eq8_stream

TABLE1 = {"FF": 127, "FS": 231, "SF": 98, "SS": 543}


def _table1_stream(seed=0):
    """1000 outcomes: the first unpredicted, then Table 1's cells in random order."""
    rng = np.random.default_rng(seed)
    cells = [k for k, n in TABLE1.items() for _ in range(n)]
    rng.shuffle(cells)
    out = [(None, True)]
    for c in cells:
        actual = c[0] == "S"
        p = rng.uniform(0.5, 1.0) if c[1] == "S" else rng.uniform(0.0, 0.5)
        out.append((float(p), actual))
    return out


def test_table1_confusion_counts():
    m = PrequentialMetrics()
    for p, actual in _table1_stream():
        m.update(p, actual)
    assert m.confusion == TABLE1
    assert (m.n_outcomes, m.n_predicted) == (1000, 999)
    assert m.accuracy == 670 / 999  # paper 4.1: 670 of 999
    assert m.precision_success == 543 / 774  # paper 5.2: 543 of 774 predicted successes
    assert m.recall_success == 543 / 641
    snap = m.snapshot()
    assert (snap["cm_ff"], snap["cm_fs"], snap["cm_sf"], snap["cm_ss"]) == (127, 231, 98, 543)


def test_half_is_predicted_success():
    m = PrequentialMetrics()
    m.update(0.5, False)
    assert m.confusion["FS"] == 1


def _numpy_scores(p, y, n_bins=10):
    p = np.asarray(p, float)
    t = np.asarray(y, float)
    pred = p >= 0.5
    brier = np.mean((p - t) ** 2)
    pc = np.clip(p, 1e-15, 1 - 1e-15)
    ll = -np.mean(t * np.log(pc) + (1 - t) * np.log(1 - pc))
    # ECE by hand: rank-based bin index, bin b holds ranks with floor(k*rank/N)... use
    # the rounding rule of the docstring, recomputed independently from ranks.
    order = np.argsort(p, kind="stable")
    N = len(p)
    ranks = np.empty(N, int)
    ranks[order] = np.arange(N)
    edges = np.floor(np.arange(n_bins + 1) * N / n_bins + 0.5).astype(int)
    b = np.searchsorted(edges, ranks, side="right") - 1
    ece = sum(
        (b == k).sum() / N * abs(p[b == k].mean() - t[b == k].mean()) for k in range(n_bins)
    )
    acc = np.mean(pred == t.astype(bool))
    return acc, brier, ll, ece


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_scores_match_a_numpy_recomputation(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(50, 2000))
    p = rng.beta(2, 2, n)
    p[:5] = [0.0, 1.0, 0.5, 1e-20, 1 - 1e-17]
    y = rng.random(n) < p
    m = PrequentialMetrics()
    for pi, yi in zip(p, y):
        m.update(float(pi), bool(yi))
    acc, brier, ll, ece = _numpy_scores(p, y)
    assert m.accuracy == pytest.approx(acc, abs=1e-15)
    assert m.brier == pytest.approx(brier, rel=1e-12)
    assert m.log_loss == pytest.approx(ll, rel=1e-12)
    assert m.ece == pytest.approx(ece, rel=1e-12)


def test_scores_are_none_before_any_prediction():
    m = PrequentialMetrics()
    m.update(None, True)
    s = m.snapshot()
    assert s["n_outcomes"] == 1 and s["n_predicted"] == 0
    assert all(s[k] is None for k in ("accuracy", "brier", "log_loss", "ece", "precision_success", "recall_success"))


@pytest.mark.parametrize("p", [-0.1, 1.5, float("nan"), "0.3x"])
def test_bad_probability_is_refused(p):
    m = PrequentialMetrics()
    with pytest.raises(MetricsInputError, match="p_success="):
        m.update(p, True)
    assert m.n_outcomes == 0


def test_bad_outcome_is_refused():
    with pytest.raises(MetricsInputError, match="actual=1"):
        PrequentialMetrics().update(0.3, 1)


def test_table2_bins_are_equal_count():
    # The paper: 999 predictions, first 100 discarded, 899 in ten bins; bin 6 has 89.
    rng = np.random.default_rng(7)
    p = [None] + list(rng.uniform(0, 1, 999))
    y = [True] + list(rng.random(999) < 0.6)
    rows = calibration_table(p, y)
    assert [r["n"] for r in rows] == [90, 90, 90, 90, 90, 89, 90, 90, 90, 90]
    for n in [10, 11, 99, 100, 101, 899, 1234]:
        sizes = np.diff(equal_count_bounds(n, 10))
        assert sizes.sum() == n and sizes.max() - sizes.min() <= 1


def test_table2_columns_match_a_numpy_recomputation():
    rng = np.random.default_rng(8)
    p = list(np.round(rng.beta(3, 1.5, 999), 2))  # rounded: ties across bin edges
    y = list(rng.random(999) < np.asarray(p))
    rows = calibration_table(p, y, n_bins=10, discard_first=100)
    kept_p = np.asarray(p[100:])
    kept_y = np.asarray(y[100:])
    order = np.argsort(kept_p, kind="stable")
    sp, sy = kept_p[order], kept_y[order]
    start = 0
    for i, r in enumerate(rows):
        bp, by = sp[start : start + r["n"]], sy[start : start + r["n"]]
        start += r["n"]
        assert r["bin"] == i + 1
        assert r["s"] == int(by.sum())
        assert r["median_p"] == float(np.median(bp))
        assert r["rate"] == by.sum() / len(by)
        assert r["delta"] == pytest.approx(np.median(bp) - by.mean(), abs=1e-15)
        assert (r["p_min"], r["p_max"], r["upper"]) == (bp.min(), bp.max(), bp.max())
        assert r["lower"] == (bp.min() if i == 0 else rows[i - 1]["p_max"])
        assert r["lower_inclusive"] == (i == 0)
    assert start == 899


def test_table2_discards_the_first_predictions_in_time_not_the_lowest():
    # The first 100 predictions say 0.99 and all fail; after discarding them no bin sees them.
    p = [0.99] * 100 + [0.2] * 500 + [0.8] * 500
    y = [False] * 100 + [False] * 500 + [True] * 500
    rows = calibration_table(p, y, discard_first=100)
    assert sum(r["n"] for r in rows) == 1000
    assert max(r["p_max"] for r in rows) == 0.8
    assert all(r["rate"] in (0.0, 1.0) for r in rows)


def test_table2_refuses_too_few_predictions():
    with pytest.raises(MetricsInputError, match="n=5"):
        calibration_table([0.5] * 105, [True] * 105)


def test_prequential_gnb_on_eq8_has_the_papers_shape():
    # Not the paper's simulator: only that a prequential GNB on eq.-8 data beats the
    # majority baseline and that the metrics and Table 2 compose end to end.
    model, m = RiskModel(), PrequentialMetrics()
    data = eq8_stream(1000, seed=31)
    for s, y in data:
        p = model.predict_proba_one(s)
        m.update(None if p is None else p[True], y)
        model.learn_one(s, y)
    majority = max(sum(y for _, y in data), sum(not y for _, y in data)) / len(data)
    # Predictions start once both classes were seen (river would answer 1.0 before).
    k = next(i for i in range(1, len(data)) if len({y for _, y in data[:i]}) == 2)
    assert m.n_predicted == 1000 - k
    assert m.accuracy > majority
    rows = m.calibration_table()
    assert sum(r["n"] for r in rows) == 1000 - k - 100
    assert rows[0]["median_p"] < rows[-1]["median_p"]
    assert math.isfinite(m.log_loss) and 0 < m.brier < 0.25


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_packed_predictions_give_what_the_functions_give_on_plain_lists(seed):
    # PrequentialMetrics keeps p in an array('d') and y in a bytearray (memory): its ECE and
    # Table 2 must equal, bit for bit, the module functions over lists of floats and bools.
    rng = np.random.default_rng(seed)
    m, ps, ys = PrequentialMetrics(), [], []
    for _ in range(1234):
        p = None if rng.random() < 0.05 else float(rng.choice([0.25, 0.5, 0.75]) if rng.random() < 0.2
                                                   else rng.random())  # ties too
        y = bool(rng.random() < 0.6)
        m.update(p, y)
        if p is not None:
            ps.append(p)
            ys.append(y)
    assert m.ece == expected_calibration_error(ps, ys, 10)
    for discard in (0, 100, len(ps) - 10):
        assert m.calibration_table(discard_first=discard) == calibration_table(ps, ys, discard_first=discard)
    assert m.calibration_table(n_bins=7) == calibration_table(ps, ys, n_bins=7)
    with pytest.raises(MetricsInputError, match="discard_first"):
        m.calibration_table(discard_first=-1)
    with pytest.raises(MetricsInputError, match="n_bins=10"):
        m.calibration_table(discard_first=len(ps) - 9)
    r = pickle.loads(pickle.dumps(m))  # still pickles, and the copy answers the same
    assert (r.ece, r.calibration_table(), r.snapshot()) == (m.ece, m.calibration_table(), m.snapshot())
    m.update(0.5, True)  # computing the scores left no view holding the buffers
    assert m.n_predicted == len(ps) + 1


@pytest.mark.parametrize("seed", [3, 4])
def test_scores_asked_between_updates_equal_a_sort_from_scratch(seed):
    # PrequentialMetrics keeps the stable order by p and merges each new stretch in: asked
    # at random points (stretches of 1 to 300, heavy ties, 0.0 and -0.0), ECE and Table 2
    # must equal, bit for bit, the module functions sorting everything again.
    rng = np.random.default_rng(seed)
    m, ps, ys = PrequentialMetrics(), [], []
    asked = 0
    while len(ps) < 3000:
        for _ in range(int(rng.integers(1, 300))):
            r = rng.random()
            p = float(rng.choice([0.0, -0.0, 0.25, 0.5, 1.0])) if r < 0.3 else float(round(rng.random(), 2))
            y = bool(rng.random() < 0.6)
            m.update(p, y)
            ps.append(p)
            ys.append(y)
        if len(ps) >= 10:
            assert m.ece == expected_calibration_error(ps, ys, 10)
            asked += 1
        if len(ps) >= 110:
            assert m.calibration_table() == calibration_table(ps, ys)
            assert m.calibration_table(n_bins=3, discard_first=7) == calibration_table(ps, ys, n_bins=3, discard_first=7)
    assert asked > 10


@pytest.mark.parametrize("seed,window", [(5, 10), (6, 37), (7, 500)])
def test_a_window_scores_the_last_predictions_as_a_sort_of_just_those(seed, window):
    # window=W: ECE and Table 2 over the last W predictions, bit for bit the module functions
    # over just those, asked at random points (compactions in between, heavy ties); the
    # running scores stay over every prediction, and at most 1.25 W predictions are kept.
    rng = np.random.default_rng(seed)
    m, full, ps, ys = PrequentialMetrics(window=window), PrequentialMetrics(), [], []
    asked = 0
    while len(ps) < 2500:
        for _ in range(int(rng.integers(1, 200))):
            p = float(rng.choice([0.0, -0.0, 0.5, 1.0])) if rng.random() < 0.3 else float(round(rng.random(), 2))
            y = bool(rng.random() < 0.6)
            m.update(p, y)
            full.update(p, y)
            ps.append(p)
            ys.append(y)
        last_p, last_y = ps[-window:], ys[-window:]
        assert m.ece == expected_calibration_error(last_p, last_y, 10)
        for discard, n_bins in ((100, 10), (0, 3), (len(ps) - 5, 2)):
            first = max(discard, len(ps) - window)
            if len(ps) - first >= n_bins:
                assert m.calibration_table(n_bins=n_bins, discard_first=discard) == calibration_table(
                    ps[first:], ys[first:], n_bins=n_bins, discard_first=0)
                asked += 1
            else:
                with pytest.raises(MetricsInputError, match=f"n_bins={n_bins}"):
                    m.calibration_table(n_bins=n_bins, discard_first=discard)
        assert len(m._order) + len(m._p) <= window + max(1, window // 4)
        s, f = m.snapshot(), full.snapshot()
        assert {k: v for k, v in s.items() if k != "ece"} == {k: v for k, v in f.items() if k != "ece"}
    assert asked > 10 and m.n_predicted == len(ps)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "100"])
def test_a_window_that_is_not_a_positive_integer_is_refused_by_name(bad):
    with pytest.raises(MetricsInputError) as e:
        PrequentialMetrics(window=bad)
    assert e.value.field == "window" and e.value.value == bad
