"""The eq.-8 test data of model_support.py is what its docstring says (it was never collected
while these checks lived in the helper module)."""

from __future__ import annotations

import math

import numpy as np

from model_support import S_EQ8, eq8_sigmas, eq8_stream


def test_eq8_sigma_is_half_normal():
    s = eq8_sigmas(20000, seed=1)
    assert (s >= 0).all()
    # E|N(0, s^2)| = s * sqrt(2/pi); standard error ~ 0.6 s / sqrt(20000) ≈ 0.004 s.
    np.testing.assert_allclose(s.mean(axis=0) / S_EQ8, math.sqrt(2 / math.pi), atol=0.02)


def test_eq8_stream_success_rate_is_near_the_paper():
    ys = [y for _, y in eq8_stream(4000, seed=2)]
    assert 0.55 < sum(ys) / len(ys) < 0.75  # paper: 641/1000
