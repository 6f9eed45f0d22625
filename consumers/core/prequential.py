"""The paper's GaussianNB run prequentially over whole arrays (predict, then learn, row by row).

`prequential_river` is river itself; `prequential_numpy` is its vectorised twin (same
formulas, |Δp| ~ 1e-14) for large offline studies. Pure: arrays in, arrays out.
"""

from __future__ import annotations

import numpy as np

from imrisk.schemas.events import SIGMA_NAMES

__all__ = ["prequential_river", "prequential_numpy"]


def prequential_river(sigma: np.ndarray, success: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """river GaussianNB, predict-then-learn in row order → (p_success with NaN, status)."""
    from river import naive_bayes

    model = naive_bayes.GaussianNB()
    n = len(sigma)
    p = np.full(n, np.nan)
    status = np.empty(n, dtype=object)
    for i in range(n):
        x = dict(zip(SIGMA_NAMES, map(float, sigma[i])))
        proba = model.predict_proba_one(x)
        if not proba:
            status[i] = "untrained"
        elif len(proba) < 2:
            status[i] = "one_class"
        else:
            status[i] = "ok"
            p[i] = proba[True]
        model.learn_one(x, bool(success[i]))
    return p, status


_PDF_EPS = 10e-10  # river's additive floor inside log(pdf + eps)


def prequential_numpy(sigma: np.ndarray, success: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same model as river's GaussianNB (population variance ddof=0, pdf 0 while a
    class's variance is 0, log(pdf + 1e-9), prior = class count / total), vectorised over the
    prequential sequence with prefix sums. Use for large benchmarks only."""
    x = np.asarray(sigma, dtype=np.float64)
    y = np.asarray(success, dtype=bool)
    n = len(x)
    jll = []
    counts = []
    for cls in (False, True):
        m = (y == cls).astype(np.float64)
        c = np.concatenate([[0.0], np.cumsum(m)[:-1]])                     # samples of cls before i
        s1 = np.vstack([np.zeros(6), np.cumsum(x * m[:, None], axis=0)[:-1]])
        s2 = np.vstack([np.zeros(6), np.cumsum(x * x * m[:, None], axis=0)[:-1]])
        with np.errstate(divide="ignore", invalid="ignore"):
            mu = s1 / c[:, None]
            var = (s2 - c[:, None] * mu * mu) / c[:, None]
            ok = (c[:, None] > 0) & (var > 0)
            sd = np.sqrt(np.where(ok, var, 1.0))
            pdf = np.where(ok, np.exp(-0.5 * ((x - mu) / sd) ** 2) / (np.sqrt(2 * np.pi) * sd), 0.0)
            prior = np.log(c / np.arange(n))
        jll.append(prior + np.log(pdf + _PDF_EPS).sum(axis=1))
        counts.append(c)
    both = (counts[0] > 0) & (counts[1] > 0)
    p = np.full(n, np.nan)
    a, b = jll[0][both], jll[1][both]
    mx = np.maximum(a, b)
    p[both] = np.exp(b - mx) / (np.exp(a - mx) + np.exp(b - mx))
    status = np.where(both, "ok", np.where(counts[0] + counts[1] > 0, "one_class", "untrained")).astype(object)
    return p, status


# ----------------------------------------------------------------------------- poses
