"""Synthetic test data after the paper's eq. 8 (test data only, not a simulator).

sigma_k = |N(0, s_k^2)| with s = [.015, .015, .015, .04, .04, .04] (m, m, m, rad, rad, rad);
success with a probability that decreases logistically in the normalised total
uncertainty u = sum_k sigma_k / s_k (E[u] = 6 * sqrt(2/pi) ≈ 4.79, P(success) ≈ 0.65
there, near the paper's 641/1000).

Other test modules import :func:`eq8_stream` from here; tests/test_model_support_data.py checks it.
"""

from __future__ import annotations

import math

import numpy as np

from imrisk.schemas import vocabulary

S_EQ8 = np.array(vocabulary.S_EQ8)


def p_success_of(sigma) -> float:
    u = float(np.sum(np.asarray(sigma) / S_EQ8))
    return 1.0 / (1.0 + math.exp(-(3.5 - 0.6 * u)))


def eq8_sigmas(n: int, seed: int, scale: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.abs(rng.normal(0.0, S_EQ8 * scale, size=(n, 6)))


def eq8_stream(n: int, seed: int) -> list[tuple[tuple[float, ...], bool]]:
    """n (sigma, success) pairs, reproducible from ``seed``."""
    rng = np.random.default_rng(seed + 1_000_003)
    out = []
    for s in eq8_sigmas(n, seed):
        out.append((tuple(float(v) for v in s), bool(rng.random() < p_success_of(s))))
    return out


def learned_both_ways(data):
    """Two fresh RiskModels, one taught ``data`` in order and one in reverse."""
    from imrisk.consumers.core.model import RiskModel
    a, b = RiskModel(), RiskModel()
    for s, y in data:
        a.learn_one(s, y)
    for s, y in reversed(data):
        b.learn_one(s, y)
    return a, b
