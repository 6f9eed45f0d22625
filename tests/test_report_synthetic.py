"""The synthetic data source: eq. 8 σ, prequential predictions, the numpy twin of river."""

from __future__ import annotations

import numpy as np

from imrisk.consumers.core.prequential import prequential_numpy, prequential_river
from imrisk.producers.synthetic import S_PAPER, mission_tables, sample_outcomes, sample_sigma
from imrisk.schemas import validate_table


def test_eq8_sigma_is_half_normal():
    s = sample_sigma(np.random.default_rng(0), 200_000)
    assert (s >= 0).all()
    np.testing.assert_allclose(s.mean(axis=0), S_PAPER * np.sqrt(2 / np.pi), rtol=0.01)


def test_success_falls_with_summed_sigma():
    rng = np.random.default_rng(1)
    s = sample_sigma(rng, 20_000)
    _, y, _ = sample_outcomes(rng, s)
    u = s[:, :3].sum(1) / 0.045 + s[:, 3:].sum(1) / 0.12
    lo, hi = u < np.quantile(u, 0.2), u > np.quantile(u, 0.8)
    assert y[lo].mean() > y[hi].mean() + 0.2
    assert 0.55 < y.mean() < 0.75  # the paper: 641 of 1000


def test_predict_before_learn_first_is_untrained_and_twin_matches_river():
    rng = np.random.default_rng(2)
    s = sample_sigma(rng, 400)
    _, y, _ = sample_outcomes(rng, s)
    p_r, st_r = prequential_river(s, y)
    p_n, st_n = prequential_numpy(s, y)
    assert st_r[0] == "untrained" and np.isnan(p_r[0])
    assert (st_r == st_n).all()
    np.testing.assert_allclose(p_n, p_r, rtol=0, atol=1e-9)


def test_tables_follow_the_contract():
    tables = mission_tables("m-x", 50, 0, trajectories=True, samples_per_interaction=10)
    for kind, t in tables.items():
        validate_table(t, kind)
    assert tables["prediction"].column("status")[0].as_py() == "untrained"
    assert tables["prediction"].column("p_success")[0].as_py() is None
