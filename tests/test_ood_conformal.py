"""The conformal precision test: a false-flag rate of alpha without independent axes, and
the paper's Dataset 2 (section 5.4) still flagged.

Streams are folded prequentially (each detection tested before it is learned), the way
the predictor runs. A rate "inside the binomial 99 % interval of alpha" is the interval
of Binomial(n_tested, alpha) — the bound the issue sets, for fixed seeds 0-4.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import binom

from imrisk.consumers.core.ood import ConformalPrecision
from imrisk.consumers.core.predictor import PredictorCore
from imrisk.consumers.core.sigma_histogram import SigmaHistogram
from imrisk.producers.perception import detection_from_candidates, generate_candidates
from imrisk.producers.reallike import reallike_stream
from imrisk.schemas.vocabulary import S_EQ8

ALPHA = 0.01


def _prequential_flags(sigma, success):
    h, c = SigmaHistogram(), ConformalPrecision(alpha=ALPHA)
    flags = tested = old = 0
    for x, y in zip(sigma, success):
        xs = [float(v) for v in x]
        p = c.p_value(h, xs)
        if c.ready:
            tested += 1
            flags += c.flag(p)
            old += h.max_cdf(xs) ** 6 < 1e-3
        c.learn(h, xs, bool(y))
        h.add(xs)
    return flags, tested, old


@pytest.mark.parametrize("seed", range(5))
def test_false_flag_rate_is_inside_the_binomial_99_interval_on_correlated_lognormal_streams(seed):
    s = reallike_stream(20000, seed, correlation=0.5, failure_rate=0.15 + 0.1 * seed)
    flags, tested, old = _prequential_flags(s.sigma, s.success)
    lo, hi = binom.ppf(0.005, tested, ALPHA), binom.ppf(0.995, tested, ALPHA)
    assert lo <= flags <= hi, (flags, tested, lo, hi)
    # the independence-based test on the same stream: far above its designed 0.1 %
    assert old / tested > 0.01


def test_false_flag_rate_with_one_scale_driving_all_six_eq8_axes():
    rng = np.random.default_rng(2)
    n = 20000
    sigma = np.sqrt(np.abs(rng.normal(size=(n, 1)))) * np.abs(rng.normal(size=(n, 6))) * np.array(S_EQ8)
    flags, tested, _ = _prequential_flags(sigma, np.ones(n, dtype=bool))
    assert binom.ppf(0.005, tested, ALPHA) <= flags <= binom.ppf(0.995, tested, ALPHA), (flags, tested)


def _dataset1_then_dataset2(n1=500, n2=200, seed=7, learn_d2=False):
    rng = np.random.default_rng(seed)
    h, c = SigmaHistogram(), ConformalPrecision(alpha=ALPHA)
    for x in np.abs(rng.normal(size=(n1, 6))) * np.array(S_EQ8):
        xs = list(map(float, x))
        c.learn(h, xs, True)
        h.add(xs)
    tp = np.array([0.6, 0.05, 0.02, 0.0, 1.0, 0.0, 0.0])
    flagged = 0
    for _ in range(n2):
        cs = generate_candidates(rng, tp)
        xs = list(map(float, detection_from_candidates(cs.candidates, cs.ground_truth, tp).sigma))
        flagged += c.flag(c.p_value(h, xs))
        if learn_d2:  # the task fails, as all the paper's Dataset 2 entries did
            c.learn(h, xs, False)
            h.add(xs)
    return flagged


def test_paper_5_4_dataset2_detections_are_flagged_after_500_dataset1_outcomes():
    assert _dataset1_then_dataset2() >= 0.99 * 200


def test_paper_5_4_dataset2_stays_flagged_while_its_failed_outcomes_are_learned():
    # withheld references: a flagged detection that failed does not make its kind normal
    assert _dataset1_then_dataset2(n2=100, learn_d2=True) >= 99


def test_the_p_value_is_replayed_bit_for_bit_and_the_state_round_trips():
    s = reallike_stream(600, 3)
    runs = []
    for _ in range(2):
        h, c = SigmaHistogram(), ConformalPrecision()
        ps = []
        for x, y in zip(s.sigma, s.success):
            xs = [float(v) for v in x]
            ps.append(c.p_value(h, xs))
            c.learn(h, xs, bool(y))
            h.add(xs)
        runs.append((ps, c, h))
    assert runs[0][0] == runs[1][0]
    c, h = runs[0][1], runs[0][2]
    r = ConformalPrecision.from_state(json.loads(json.dumps(c.to_state())))
    probes = [[float(v) for v in x] for x in reallike_stream(50, 4).sigma]
    assert [r.p_value(h, q) for q in probes] == [c.p_value(h, q) for q in probes]


def test_the_predictor_publishes_the_conformal_p_and_flags_with_it():
    s = reallike_stream(400, 5)
    data_core = PredictorCore()
    from imrisk.ops.cmd_eval import events_of
    dets, outs = events_of({"sigma": s.sigma, "success": s.success, "n": 400,
                            "keys": np.array([["o", "t", "c"]] * 400, dtype=object)})
    preds = []
    for d, o in zip(dets, outs):
        preds += [e for e in data_core.on_detection(d) if e.KIND == "prediction"]
        data_core.on_outcome(o)
    ready = [p for p in preds if p.ood_conformal_p is not None and p.model_version >= 200]
    assert ready and all(0.0 < p.ood_conformal_p <= 1.0 for p in ready)
    for p in ready:
        fired = p.ood_conformal_p <= ALPHA
        assert ("precision test (conformal)" in p.reason) == fired
