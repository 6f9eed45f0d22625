"""The paper's campaign on the default configuration: 1000 sampled interactions (section 4).

The detections are the ones ``imrisk mission run --seed 0`` draws (``plan_detections``),
the physics the one its workers run, the model the predictor's (prequential GNB).  The
paper: 641 successes, accuracy 670/999; issue 16's bars: ±30 successes, 0.67 ± 0.04.
"""

import multiprocessing as mp

import pytest

from imrisk.ops.bench.bench_campaign import campaign


@pytest.mark.slow
def test_section4_campaign_lands_on_the_papers_rate_and_accuracy():
    with mp.get_context("spawn").Pool(2) as pool:
        r = campaign(0, 1000, pool)
    assert 611 <= r["successes"] <= 671, r
    assert 0.63 <= r["gnb_accuracy"] <= 0.71, r
    assert r["failure_modes"].get("missed_grasp", 0) > 0.8 * (1000 - r["successes"])  # failures are missed grasps
