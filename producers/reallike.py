"""Real-like sigma streams with a known truth P(success | sigma), for tests and benches.

What real consensus sigma looks like (issue #14, /work/shared/FACTS.md): strictly
positive and log-normal-like, the six axes correlated (Spearman 0.48-0.57), some axes
exactly 0 (ROS covariances of axes that were not estimated), failure rates 16-58 %.
This generator draws exactly that, with a truth one can score against:

* ``log sigma = mu + sd * (sqrt(1 - rho) e + sqrt(rho) c)``: per-axis log-normal with one
  common factor ``c`` (equicorrelation ``rho`` of the logs, ``correlation``), ``mu`` =
  log of 1 cm (x y z) and 0.03 rad (roll pitch yaw), ``sd`` = 0.6 e-folds;
* ``zero_axes`` (default: ``sigma_z_m``) are reported as exactly 0 in a share
  ``zero_share`` of rows (default 0.3);
* the outcome is Bernoulli with ``P(success | sigma) = sigmoid(b + sum_k w_k z_k)``,
  ``z_k = (log sigma_k - mu_k) / sd_k`` the standardised log sigma, ``w`` =
  :data:`TRUE_WEIGHTS` (0 on the zeroed axes, so zeroing them does not change the
  truth: the truth is an exact function of the reported sigma), and ``b`` solved so that
  the population failure rate is ``failure_rate`` (bisection on a fixed 200k-row
  quadrature sample: to 1e-4).

Deterministic for a given seed; pure numpy, no files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imrisk.schemas.vocabulary import SIGMA_NAMES

__all__ = ["TRUE_WEIGHTS", "RealLikeStream", "reallike_stream", "true_bias"]

#: Truth weights on standardised log sigma (x y z roll pitch yaw); 0 on z (zeroed axis).
TRUE_WEIGHTS = np.array([-0.9, -0.6, 0.0, -0.5, -0.3, -0.7])
_MU = np.log(np.array([0.01, 0.01, 0.01, 0.03, 0.03, 0.03]))
_SD = 0.6


@dataclass(frozen=True)
class RealLikeStream:
    """Row i is interaction i + 1. ``p_true`` is the known P(success | sigma)."""

    sigma: np.ndarray    # (n, 6) >= 0, exact zeros on zeroed axes
    success: np.ndarray  # (n,) bool
    p_true: np.ndarray   # (n,) float
    bias: float
    correlation: float
    failure_rate: float


def _latent(rng: np.random.Generator, n: int, rho: float) -> np.ndarray:
    e = rng.standard_normal((n, 6))
    c = rng.standard_normal((n, 1))
    return np.sqrt(1.0 - rho) * e + np.sqrt(rho) * c


def true_bias(failure_rate: float, correlation: float, weights: np.ndarray = TRUE_WEIGHTS) -> float:
    """The ``b`` whose population failure rate is ``failure_rate`` (bisection, fixed sample)."""
    z = _latent(np.random.default_rng(12345), 200_000, correlation)
    s = z @ weights
    lo, hi = -20.0, 20.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        fail = 1.0 - np.mean(1.0 / (1.0 + np.exp(-(mid + s))))
        lo, hi = (mid, hi) if fail > failure_rate else (lo, mid)
    return 0.5 * (lo + hi)


def reallike_stream(n: int, seed: int = 0, *, correlation: float = 0.5, failure_rate: float = 0.3,
                    zero_axes: tuple[str, ...] = ("sigma_z_m",), zero_share: float = 0.3,
                    weights: np.ndarray = TRUE_WEIGHTS) -> RealLikeStream:
    """``n`` detections' sigma, outcomes and the true P(success | sigma) (module docstring)."""
    if not (0.0 <= correlation < 1.0):
        raise ValueError(f"correlation={correlation!r}: must be in [0, 1)")
    if not (0.0 < failure_rate < 1.0):
        raise ValueError(f"failure_rate={failure_rate!r}: must be in (0, 1)")
    if not (0.0 <= zero_share <= 1.0):
        raise ValueError(f"zero_share={zero_share!r}: must be in [0, 1]")
    idx = []
    for a in zero_axes:
        if a not in SIGMA_NAMES:
            raise ValueError(f"zero_axes: {a!r} is not one of {SIGMA_NAMES}")
        i = SIGMA_NAMES.index(a)
        if weights[i] != 0.0:
            raise ValueError(f"zero_axes: {a!r} has a non-zero truth weight; the truth would not be a function of sigma")
        idx.append(i)
    rng = np.random.default_rng(seed)
    z = _latent(rng, n, correlation)
    sigma = np.exp(_MU + _SD * z)
    for i in idx:
        sigma[rng.random(n) < zero_share, i] = 0.0
    b = true_bias(failure_rate, correlation, weights)
    p = 1.0 / (1.0 + np.exp(-(b + z @ weights)))
    success = rng.random(n) < p
    return RealLikeStream(sigma=sigma, success=success, p_true=p, bias=b, correlation=correlation,
                          failure_rate=failure_rate)


def write_csv(path, stream: RealLikeStream, *, with_truth: bool = True) -> None:
    """The stream as a CSV of the six wire-named σ columns, ``success`` and (optionally) ``p_true``."""
    import pyarrow as pa
    import pyarrow.csv as pcsv
    cols = {n: stream.sigma[:, k] for k, n in enumerate(SIGMA_NAMES)}
    cols["success"] = stream.success
    if with_truth:
        cols["p_true"] = stream.p_true
    pcsv.write_csv(pa.table(cols), path)


def main(argv=None) -> int:
    import argparse
    p = argparse.ArgumentParser(prog="python -m imrisk.producers.reallike",
                                description="write a real-like (σ, success) CSV with its known P(success | σ)")
    p.add_argument("--rows", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--correlation", type=float, default=0.5)
    p.add_argument("--failure-rate", type=float, default=0.3)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if a.rows < 1:
        p.error(f"--rows must be >= 1, got {a.rows}")
    try:
        s = reallike_stream(a.rows, a.seed, correlation=a.correlation, failure_rate=a.failure_rate)
    except ValueError as exc:
        p.error(str(exc))
    write_csv(a.out, s)
    print(f"{a.out}: {a.rows} rows, failure rate {1 - s.success.mean():.3f} (population {a.failure_rate}), "
          f"truth Brier {((s.p_true - s.success) ** 2).mean():.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
