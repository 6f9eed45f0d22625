"""Scores of P(success) predictions with bootstrap 95 % intervals (pure numpy).

``score(p, y)``: accuracy (success iff p >= 0.5), AUC (Mann-Whitney, ties count 1/2),
Brier, log loss (p clipped to [1e-15, 1 - 1e-15]) and ECE (10 equal-count bins, mean
prediction per bin) — the conventions of :mod:`imrisk.consumers.core.metrics`, whose
functions give the point values.

``bootstrap(p, y, B, seed)``: the percentile 95 % interval of each score over ``B``
resamples of the rows with replacement (the same resamples for every model, so
intervals of two models are comparable). Each resample is a vector of row counts; every
score is computed from counts over the rows sorted once per model, so B = 1000 over 10k
rows costs well under a second per model.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from imrisk.consumers.core.metrics import LOG_LOSS_EPS, expected_calibration_error

__all__ = ["SCORES", "score", "bootstrap", "auc"]

SCORES = ("accuracy", "auc", "brier", "log_loss", "ece")


def auc(p: np.ndarray, y: np.ndarray) -> float | None:
    """Area under the ROC curve of ``p`` for ``y`` (None without both classes)."""
    r = _weighted(np.asarray(p, float), np.asarray(y, bool), np.ones((1, len(p))))["auc"][0]
    return None if not np.isfinite(r) else float(r)


def score(p: np.ndarray, y: np.ndarray) -> dict[str, float | None]:
    p = np.asarray(p, dtype=float)
    y = np.asarray(y, dtype=bool)
    if len(p) == 0:
        return {k: None for k in SCORES}
    yf = y.astype(float)
    pc = np.clip(p, LOG_LOSS_EPS, 1 - LOG_LOSS_EPS)
    return {"accuracy": float(np.mean((p >= 0.5) == y)), "auc": auc(p, y),
            "brier": float(np.mean((p - yf) ** 2)),
            "log_loss": float(-np.mean(yf * np.log(pc) + (1 - yf) * np.log(1 - pc))),
            "ece": expected_calibration_error(p.tolist(), y.tolist()) if len(p) >= 10 else None}


_BLOCK = 16  # resamples per block: a block of (16, 10k) float64 weights stays in cache


def _weighted(p: np.ndarray, y: np.ndarray, w: np.ndarray, bins: int = 10) -> dict[str, np.ndarray]:
    """Scores under row weights ``w`` (B, n) (integer counts of a resample).

    The rows are sorted by ``p`` once; then per block of resamples: accuracy, Brier and log
    loss are one matrix product; AUC counts, for each positive row, the negative weight
    below its tie group plus half the negative weight inside it (from one cumulative sum);
    ECE puts each row in the equal-weight bin of its weight's midpoint
    (``floor(mid * bins / W)``, mid = cumulative weight before it + half its own) and takes
    the bins' sums from cumulative sums at their boundaries. Integer counts keep every
    weight sum exact."""
    order = np.argsort(p, kind="stable")
    p, y = p[order], y[order]
    yf = y.astype(float)
    n = len(p)
    pc = np.clip(p, LOG_LOSS_EPS, 1 - LOG_LOSS_EPS)
    V = np.column_stack([((p >= 0.5) == y).astype(float), (p - yf) ** 2,
                         -(yf * np.log(pc) + (1 - yf) * np.log(1 - pc)), yf, np.ones(n), p])
    # tie groups of the sorted p: each row's group spans [lo, hi) (positions in the cumulative sums)
    new_group = np.r_[True, p[1:] != p[:-1]]
    starts = np.flatnonzero(new_group)
    ends = np.r_[starts[1:], n]
    gid = np.cumsum(new_group) - 1
    pos = np.flatnonzero(y)
    lo, hi = starts[gid[pos]], ends[gid[pos]]
    B = len(w)
    out = {k: np.empty(B) for k in SCORES}
    ks = np.arange(1, bins)
    for b0 in range(0, B, _BLOCK):
        ws = w[b0:b0 + _BLOCK][:, order]
        m = ws @ V
        W, Wp = m[:, 4], m[:, 3]
        blk = slice(b0, b0 + len(ws))
        out["accuracy"][blk], out["brier"][blk], out["log_loss"][blk] = m[:, 0] / W, m[:, 1] / W, m[:, 2] / W
        cw = np.zeros((len(ws), n + 1))
        cp = np.zeros((len(ws), n + 1))
        cy = np.zeros((len(ws), n + 1))
        np.cumsum(ws, axis=1, out=cw[:, 1:])
        np.cumsum(ws * p, axis=1, out=cp[:, 1:])
        np.cumsum(ws * yf, axis=1, out=cy[:, 1:])
        # the negative weight below each position: integer counts times 0/1 labels, so
        # these sums are exact and cw - cy is exactly the cumulative sum of ws * (1 - y)
        cn = cw - cy
        with np.errstate(invalid="ignore", divide="ignore"):
            out["auc"][blk] = 0.5 * (ws[:, pos] * (cn[:, lo] + cn[:, hi])).sum(axis=1) / (Wp * (W - Wp))
        t = (cw[:, 1:] - 0.5 * ws) * bins / W[:, None]
        for r in range(len(ws)):
            cut = np.r_[0, np.searchsorted(t[r], ks, side="left"), n]  # bin k: t in [k, k + 1)
            out["ece"][b0 + r] = np.abs(np.diff(cp[r, cut]) - np.diff(cy[r, cut])).sum() / W[r]
    return out


def bootstrap(p: np.ndarray, y: np.ndarray, B: int = 1000, seed: int = 0,
              counts: np.ndarray | None = None) -> dict[str, tuple[float | None, float | None]]:
    """Percentile 95 % intervals of every score; ``counts`` (B, n) reuses resamples."""
    p = np.asarray(p, dtype=float)
    y = np.asarray(y, dtype=bool)
    n = len(p)
    if n < 2 or B < 1:
        return {k: (None, None) for k in SCORES}
    w = counts if counts is not None else resample_counts(n, B, seed)
    s = _weighted(p, y, w)
    out: dict[str, Any] = {}
    for k in SCORES:
        v = s[k][np.isfinite(s[k])]
        out[k] = (float(np.percentile(v, 2.5)), float(np.percentile(v, 97.5))) if len(v) else (None, None)
    return out


def resample_counts(n: int, B: int, seed: int = 0) -> np.ndarray:
    """(B, n) row counts of B bootstrap resamples of n rows (deterministic for a seed)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(B, n))
    w = np.zeros((B, n))
    for i in range(B):
        w[i] = np.bincount(idx[i], minlength=n)
    return w
