"""The bootstrap's weighted scores equal the scores of the resampled rows themselves
(accuracy, Brier, log loss, and AUC with ties counting 1/2), computed the plain way."""

from __future__ import annotations

import numpy as np

from imrisk.consumers.analysis.scores import _weighted, resample_counts, score


def _auc_naive(p, y):
    pos, neg = p[y], p[~y]
    gt = (pos[:, None] > neg[None, :]).sum()
    eq = (pos[:, None] == neg[None, :]).sum()
    return (gt + 0.5 * eq) / (len(pos) * len(neg))


def test_weighted_scores_are_the_resampled_rows_scores_with_ties():
    rng = np.random.default_rng(3)
    n = 400
    p = np.round(rng.random(n), 1)  # many ties
    y = rng.random(n) < p
    w = resample_counts(n, 30, seed=5)
    got = _weighted(p, y, w)
    for b in range(len(w)):
        idx = np.repeat(np.arange(n), w[b].astype(int))
        pb, yb = p[idx], y[idx]
        plain = score(pb, yb)
        assert np.isclose(got["accuracy"][b], plain["accuracy"], rtol=0, atol=1e-12)
        assert np.isclose(got["brier"][b], plain["brier"], rtol=0, atol=1e-12)
        assert np.isclose(got["log_loss"][b], plain["log_loss"], rtol=0, atol=1e-12)
        assert np.isclose(got["auc"][b], _auc_naive(pb, yb), rtol=0, atol=1e-12)
        assert 0.0 <= got["ece"][b] <= 1.0
