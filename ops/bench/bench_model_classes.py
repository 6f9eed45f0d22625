"""Which model class of P(success | σ) comes nearest the σ-only oracle: batch fits, 5-fold CV.

The offline check behind the ``tol`` expert (``consumers/core/experts.py``
``ToleranceExpert``): on a ``bench oracle`` file (σ by eq. 8, R simulated outcomes each),
each class is fitted by maximum likelihood on 4/5 of the σ (all their outcomes) and scored
by Brier on the other fifth's outcomes, beside the constant and the oracle's unbiased
Brier. No online learning here: this is each class's ceiling, not what an expert reaches
from few outcomes (that is ``bench oracle``).

    python -m imrisk.ops.bench.bench_model_classes [--oracle ops/bench/results/oracle.json]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from scipy.special import erf, expit

DEFAULT = Path(__file__).resolve().parent / "results" / "oracle.json"


def _logistic(features):
    def fit(S, Y):
        X = features(S)
        mu, sd = X.mean(0), X.std(0) + 1e-12
        Z = np.c_[(X - mu) / sd, np.ones(len(X))]
        y = Y.mean(1)  # the mean of a σ's R outcomes: the same likelihood up to a factor R
        w = np.zeros(Z.shape[1])
        for _ in range(50):  # Newton, a tiny ridge for the constant features
            p = expit(Z @ w)
            w -= np.linalg.solve((Z * (p * (1 - p))[:, None]).T @ Z + 1e-3 * np.eye(len(w)), Z.T @ (p - y) + 1e-3 * w)
        return lambda T: expit(np.c_[(features(T) - mu) / sd, np.ones(len(T))] @ w)
    return fit


def _tolerance(S, Y):
    """p0 prod_i erf(t_i / (sqrt 2 sigma_i)), theta = (logit p0, log t_i)."""
    def model(th, s):
        return np.clip(expit(th[0]) * np.prod(erf(np.exp(th[1:]) / (math.sqrt(2.0) * s)), axis=1), 1e-9, 1 - 1e-9)

    def nll(th):
        p = model(th, S)[:, None]
        return -float((Y * np.log(p) + (1 - Y) * np.log(1 - p)).sum())
    th = np.r_[2.0, np.log(S.mean(0))]
    th = minimize(nll, th, method="Nelder-Mead", options=dict(maxiter=20000, maxfev=20000, xatol=1e-6, fatol=1e-6)).x
    th = minimize(nll, th, method="BFGS").x
    return lambda T: model(th, T)


CLASSES = {
    "logistic on σ": _logistic(lambda s: s),
    "logistic on log σ": _logistic(lambda s: np.log(np.maximum(s, 1e-6))),
    "logistic on σ and log σ": _logistic(lambda s: np.c_[s, np.log(np.maximum(s, 1e-6))]),
    "logistic on σ, σ² and log σ": _logistic(lambda s: np.c_[s, s ** 2, np.log(np.maximum(s, 1e-6))]),
    "tolerance model (tol)": _tolerance,
}


def cv_brier(S: np.ndarray, Y: np.ndarray, fit, folds: int = 5) -> float:
    fold = np.arange(len(S)) % folds
    sq = []
    for f in range(folds):
        tr, te = fold != f, fold == f
        p = fit(S[tr], Y[tr])(S[te])
        sq.append(((p[:, None] - Y[te]) ** 2).ravel())
    return float(np.concatenate(sq).mean())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m imrisk.ops.bench.bench_model_classes", description=__doc__.splitlines()[0])
    ap.add_argument("--oracle", default=str(DEFAULT), metavar="FILE", help="a bench oracle --out file (default: the committed v3 one)")
    ap.add_argument("--quick", action="store_true", help="accepted for `imrisk bench --quick` (it takes ~10 s anyway)")
    a = ap.parse_args(argv)
    d = json.loads(Path(a.oracle).read_text())
    S, Y = np.array(d["sigma"], float), np.array(d["outcomes"], float)
    bc, bo = d["constant_brier"], d["oracle_brier"]
    print(f"{a.oracle}: {len(S)} σ × {Y.shape[1]} outcomes ({d.get('config', '?')}); constant Brier {bc:.4f}, "
          f"oracle Brier {bo:.4f} [{d['oracle_brier_ci95'][0]:.4f}, {d['oracle_brier_ci95'][1]:.4f}]")
    print("5-fold cross-validated Brier of each class's batch fit, and its share of the skill σ allows:")
    for name, fit in CLASSES.items():
        b = cv_brier(S, Y, fit)
        print(f"  {name:<30} {b:.4f}   skill {(bc - b) / (bc - bo):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
