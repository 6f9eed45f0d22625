"""The written-out Kalman kernels are their loops, bit for bit (consumers/core/kalman.py)."""

from __future__ import annotations

import pickle
import random

import pytest

from imrisk.consumers.core.experts import BayesLogit, kalman_gains
from imrisk.consumers.core.kalman import flat, kernels, moments_loop, rows, update_loop


def _mat(rng: random.Random, d: int) -> list[float]:
    # mixed magnitudes, signed zeros and exact zeros: where a different order of operations shows
    pool = [0.0, -0.0, 1e-300, -1e-12, 3.0, 1e8]
    return [rng.choice(pool) if rng.random() < 0.1 else rng.gauss(0, 10 ** rng.randint(-6, 6)) for _ in range(d * d)]


@pytest.mark.parametrize("d", [1, 2, 7, 13])
def test_kernels_equal_their_loops_bit_for_bit(d):
    rng = random.Random(d)
    k = kernels(d)
    for _ in range(300):
        m = [rng.gauss(0, 3) for _ in range(d)]
        s = _mat(rng, d)
        phi = [rng.gauss(0, 2) for _ in range(d)]
        a, v, u = k.moments(m, s, phi)
        ra, rv, ru = moments_loop(m, s, phi)
        assert [x.hex() for x in (a, v, *u)] == [x.hex() for x in (ra, rv, *ru)]
        v2, u2 = k.quad(s, phi)
        assert v2.hex() == rv.hex() and u2 == ru
        g, c = rng.gauss(0, 1), rng.random()
        m2, s2 = k.update(m, s, u, g, c)
        rm, rs = update_loop(m, s, u, g, c)
        assert [x.hex() for x in m2 + s2] == [x.hex() for x in rm + rs]


def test_bayes_logit_learns_as_the_row_by_row_loops_did():
    """The posterior after a stream is the one the nested-list loops of the original
    BayesLogit give (its S as rows, each row's sum from 0.0 left to right)."""
    rng = random.Random(7)
    d = 7
    b = BayesLogit(d, prior_var=[1.0] * 6 + [4.0])
    m = [0.0] * d
    S = [[(4.0 if i == 6 else 1.0) if i == j else 0.0 for j in range(d)] for i in range(d)]
    for _ in range(500):
        phi = [rng.gauss(0, 1) for _ in range(6)] + [1.0]
        y = rng.random() < 0.4
        b.predict(phi)
        b.learn(phi, y)
        a = sum(x * p for x, p in zip(m, phi))
        u = [sum(r * p for r, p in zip(row, phi)) for row in S]
        v = sum(p * x for p, x in zip(phi, u))
        g, c = kalman_gains(a, v if v > 0.0 else 0.0, y)
        m = [mi + ui * g for mi, ui in zip(m, u)]
        S = [[r - ci * uj for r, uj in zip(row, u)] for row, ci in zip(S, [c * ui for ui in u])]
    assert b.m == m and b.S == S and b.s == flat(S) and rows(b.s, d) == S


def test_bayes_logit_pickles_and_snapshots_exactly():
    b = BayesLogit(7)
    for i in range(50):
        b.learn([0.1 * i, -0.2, 0.3, 0.0, 1.0, -1.0, 1.0], i % 3 == 0)
    for r in (pickle.loads(pickle.dumps(b)), BayesLogit.from_state(b.to_state())):
        assert r.m == b.m and r.s == b.s and r.n == b.n
        phi = [0.5, 0.1, -0.3, 0.2, 0.0, 0.7, 1.0]
        assert r.predict(phi) == b.predict(phi)


@pytest.mark.parametrize("d", [0, -1, 2.0, 33])
def test_a_dimension_is_a_positive_integer(d):
    with pytest.raises(ValueError, match="d="):
        kernels(d)


@pytest.mark.parametrize("d", [0, -3, 33, 10**6])
def test_a_snapshot_with_a_dimension_out_of_range_is_refused_and_named(d):
    """A posterior's or a standardizer's d comes from a snapshot too: out of [1, MAX_D] it is
    a ModelInputError naming ``d`` (no code generated for it)."""
    from imrisk.consumers.core.experts import Standardizer
    from imrisk.consumers.core.model import ModelInputError
    good = BayesLogit(3).to_state()
    for build in (lambda: BayesLogit.from_state({**good, "d": d}),
                  lambda: Standardizer.from_state({**Standardizer(2).to_state(), "d": d})):
        with pytest.raises(ModelInputError) as e:
            build()
        assert e.value.field == "d" and e.value.reason == "out_of_range"
