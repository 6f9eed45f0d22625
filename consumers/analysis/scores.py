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


def _weighted(p: np.ndarray, y: np.ndarray, w: np.ndarray, bins: int = 10) -> dict[str, np.ndarray]:
    """Scores under row weights ``w`` (B, n) (integer counts of a resample)."""
    order = np.argsort(p, kind="stable")
    p, y, w = p[order], y[order], w[:, order]
    yf = y.astype(float)
    W = w.sum(axis=1)
    pc = np.clip(p, LOG_LOSS_EPS, 1 - LOG_LOSS_EPS)
    out = {"accuracy": (w @ ((p >= 0.5) == y).astype(float)) / W,
           "brier": (w @ ((p - yf) ** 2)) / W,
           "log_loss": -(w @ (yf * np.log(pc) + (1 - yf) * np.log(1 - pc))) / W}
    # AUC by tie groups of the sorted p
    starts = np.flatnonzero(np.r_[True, p[1:] != p[:-1]])
    wp = np.add.reduceat(w * yf, starts, axis=1)
    wn = np.add.reduceat(w * (1 - yf), starts, axis=1)
    below = np.cumsum(wn, axis=1) - wn
    Wp, Wn = wp.sum(axis=1), wn.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out["auc"] = (wp * (below + 0.5 * wn)).sum(axis=1) / (Wp * Wn)
    # ECE over equal-weight bins of the sorted predictions
    mid = np.cumsum(w, axis=1) - 0.5 * w
    b = np.minimum((mid * bins / W[:, None]).astype(int), bins - 1)
    flat = (b + bins * np.arange(len(w))[:, None]).ravel()  # one bincount for every resample's bins
    sp = np.bincount(flat, weights=(w * p).ravel(), minlength=bins * len(w)).reshape(len(w), bins)
    sy = np.bincount(flat, weights=(w * yf).ravel(), minlength=bins * len(w)).reshape(len(w), bins)
    out["ece"] = np.abs(sp - sy).sum(axis=1) / W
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
