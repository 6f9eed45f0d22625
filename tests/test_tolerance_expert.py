"""The grasp-tolerance expert ``tol``: what it learns, and what it buys on the simulator.

``P(success | sigma) = p0 prod_i erf(t_i / (sqrt 2 sigma_i))`` (``consumers/core/experts.py``
``ToleranceExpert``). On outcomes drawn from that model it must find the tolerances; on the
committed v3 oracle set (``ops/bench/results/oracle.json``: 6000 σ by eq. 8, two simulated
outcomes each) the published probability must meet issue #14's skill bars on the three
mission seeds the bench reports.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.special import erf

from imrisk.consumers.core.experts import LOG_FLOOR, ToleranceExpert, expert_from_state
from imrisk.consumers.core.model import ModelInputError
from imrisk.schemas.vocabulary import S_EQ8

ORACLE = Path(__file__).resolve().parents[1] / "ops" / "bench" / "results" / "oracle.json"
TOL = np.array([0.02, 0.015, 0.03, 1e3, 1e3, 0.15])  # metres, radians; roll and pitch do not matter
P0 = 0.95


def _draw(n, seed):
    rng = np.random.default_rng(seed)
    sigma = np.abs(rng.normal(size=(n, 6))) * np.array(S_EQ8)
    p = P0 * np.prod(erf(TOL / (math.sqrt(2.0) * sigma)), axis=1)
    return sigma, p, rng.random(n) < p


def test_it_sleeps_until_its_scale_is_set_then_learns_those_outcomes_in_order():
    sigma, _, y = _draw(ToleranceExpert.SCALE_OUTCOMES, 0)
    t = ToleranceExpert()
    for s, yy in zip(sigma[:-1], y[:-1]):
        t.learn_one(list(s), bool(yy))
        assert t.predict_proba_one(list(s)) is None and t.tolerances() is None
    t.learn_one(list(sigma[-1]), bool(y[-1]))
    assert t.scale == pytest.approx(sigma.mean(axis=0).tolist(), rel=1e-12) and t.post.n == len(y) and t.pending == []
    p = t.predict_proba_one(list(sigma[0]))
    assert 0.0 < p[True] < 1.0 and p[True] + p[False] == 1.0


def test_it_recovers_the_tolerances_of_outcomes_drawn_from_its_model():
    sigma, p, y = _draw(4000, 1)
    t = ToleranceExpert()
    for s, yy in zip(sigma, y):
        t.learn_xs([float(v) for v in s], bool(yy))
    tol = t.tolerances()
    for i in (0, 1, 2):  # the translation tolerances, within 15 %
        assert tol[i] == pytest.approx(TOL[i], rel=0.15), (i, tol)
    typical = sigma.mean(axis=0)
    for i in (3, 4):  # an axis that never fails learns a tolerance wide enough to be 1 at its typical sigma
        assert math.erf(tol[i] / (math.sqrt(2.0) * typical[i])) > 0.99, (i, tol, typical)
    q = np.array([t.p_one([float(v) for v in s]) for s in sigma[:500]])
    assert float(np.mean((q - p[:500]) ** 2)) < 0.002  # its probability is near the truth


def test_an_exact_axis_has_factor_one_and_a_zero_scale_is_floored():
    t = ToleranceExpert()
    rng = np.random.default_rng(2)
    for _ in range(40):
        s = [float(v) for v in np.abs(rng.normal(size=6)) * np.array(S_EQ8)]
        s[4] = 0.0  # never estimated: exact zeros, as in real ROS covariances
        t.learn_xs(s, bool(rng.random() < 0.7))
    assert t.scale[4] == LOG_FLOOR
    x = [0.01, 0.01, 0.01, 0.05, 0.0, 0.05]
    a, phi = t._eta(x)
    assert phi[5] == 0.0 and math.isfinite(a)


def test_a_bad_snapshot_is_refused_with_its_field():
    t = ToleranceExpert()
    st = t.to_state()
    st["scale"] = ["0x1.0p-6"] * 5
    with pytest.raises(ModelInputError) as e:
        expert_from_state(st)
    assert (e.value.reason, e.value.field) == ("bad_snapshot", "scale")


def test_on_the_simulator_the_published_probability_meets_the_cold_and_warm_bars():
    """Issue #14: skill captured over interactions 101-1000 against the bench oracle, cold
    >= 0.7 and warm >= 0.85, on seeds 0-2 of ``bench oracle``'s streams (the real
    PredictorCore, the committed simulations). Before ``tol`` seed 0 scored 0.679 / 0.807."""
    from imrisk.ops.bench.bench_oracle import BARS, skill_streams
    d = json.loads(ORACLE.read_text())
    assert d["config"] == "panda-pybullet-v3" and d["M"] == 6000
    fig = {k: d[k] for k in ("constant_brier", "oracle_brier", "oracle_brier_ci95", "success")}
    rows = skill_streams(np.array(d["sigma"]), np.array(d["outcomes"], dtype=bool), fig, 1000, seeds=(0, 1, 2))
    got = {(r["seed"], r["mode"]): r["skill_published"] for r in rows}
    assert all(got[(s, m)] >= BARS[m] for s in (0, 1, 2) for m in ("cold", "warm")), got
    assert all(r["skill_published"] > r["skill_gnb"] for r in rows), got  # and above the paper's GNB


def test_the_model_class_bench_finds_the_class_that_made_the_data():
    from imrisk.ops.bench.bench_model_classes import CLASSES, cv_brier
    sigma, p, _ = _draw(1000, 3)
    Y = np.random.default_rng(4).random((1000, 2)) < p[:, None]
    truth = float(np.mean(p * (1 - p)))
    got = {name: cv_brier(sigma, Y.astype(float), CLASSES[name]) for name in ("tolerance model (tol)", "logistic on log σ")}
    assert got["tolerance model (tol)"] < got["logistic on log σ"]
    assert got["tolerance model (tol)"] - truth < 0.01, (got, truth)
