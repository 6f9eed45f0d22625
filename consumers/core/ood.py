"""A conformal "too precise" test: the precision statistic against its own learned distribution.

The model's precision test (:mod:`imrisk.consumers.core.model`) computes, per detection,
``m = max_k F_k(sigma_k)`` over the per-axis empirical CDFs of the learned sigma — small
when *every* axis is low at once, the paper's Dataset 2 case (precise but biased) — and
turns it into ``m ** 6``, a p-value only if the six axes are independent. Real sigma axes
are correlated (Spearman 0.48-0.57 measured): then all-low-at-once is far more common and
``m ** 6`` flags 4 % of ordinary detections where 0.1 % was designed.

:class:`ConformalPrecision` drops the independence assumption. It keeps the statistic
``m`` that each *learned* detection had just before it was learned (prequential: against
the histogram of the detections before it), and gives a query the conformal p-value::

    p = (1 + #{references with m_ref <= m}) / (n_ref + 1)

If the detections are exchangeable (any joint distribution of the six axes, any
correlation), a new ordinary detection has ``P(p <= alpha) <= alpha``; the flag
``p <= alpha`` therefore has a false-flag rate of at most ``alpha`` (default 0.01),
and close to it (``tests/test_ood_conformal.py`` measures it on correlated log-normal
streams). Limits, honestly:

* **Resolution.** ``p >= 1 / (n_ref + 1)``, so the test can fire only once
  ``n_ref + 1 >= 1 / alpha`` (99 references for alpha = 0.01); before that it is
  ``None`` and the model's independence-based test stands in (the predictor does this).
* **Prequential references.** Each reference was scored by a histogram of fewer
  detections than the query's; the smoothed CDF ``(rank + 1) / (n + 2)`` makes early
  references slightly larger, which errs towards *not* flagging (conservative).
* **Binning and ties.** References are counted in fixed bins of ``m`` (exact
  ``math.frexp`` octaves, :data:`SUB` sub-bins each: 3 % relative width). The references
  in the query's bin count as ties, broken the standard way (the *randomised* conformal
  p-value ``(#below + u (#same + 1)) / (n_ref + 1)``), with ``u`` uniform in (0, 1) drawn
  from a hash of the query's sigma bits: deterministic, so a replay gives the same p.
  Ties are real: an axis that is often exactly 0 puts an atom in ``m`` (every such
  detection whose other axes are lower shares ``m = F_k(0)``); counting them all as
  below flagged 0.5 %, interpolating them 1.6 %, for a designed 1 % (correlation 0.8).
  State: integer counts.
* **Withheld references.** A detection the test flags and whose task then *fails* is
  not made a reference: otherwise a burst of a biased detector's detections (the paper's
  Dataset 2: precise, wrong, failing) would stop being flagged after ``alpha * n_ref`` of
  them, since a valid test must call anything that common ordinary. Flagged detections
  that succeed are references as usual. The price is a bounded bias: with ``f`` the
  share of flagged ordinary detections that fail, the false-flag rate is about
  ``alpha / (1 - f)`` instead of ``alpha`` (precise detections mostly succeed, so ``f``
  is small; measured in ``tests/test_ood_conformal.py``).
* It says "more precise on every axis than the learned detections, beyond what their
  own joint spread explains", not "wrong"; the evidence test (too large, too unlikely)
  is unchanged.
"""

from __future__ import annotations

import hashlib
import math
import struct
from collections.abc import Mapping
from typing import Any

from imrisk.consumers.core.model import ModelInputError
from imrisk.consumers.core.sigma_histogram import SigmaHistogram

__all__ = ["ConformalPrecision", "SUB", "LO_EXP"]

LO_EXP = -40  #: m below 2**-40 shares bin 0
SUB = 32
N_BINS = -LO_EXP * SUB + 2  # octaves LO_EXP..-1 (m < 1), plus bin 0 and the top bin m == 1
_FREXP = math.frexp


def _bin_pos(m: float) -> tuple[int, float]:
    """(bin, position of m inside it in [0, 1)); exact arithmetic (frexp, power-of-two products)."""
    if m >= 1.0:
        return N_BINS - 1, 0.5
    if m < 2.0**LO_EXP:
        return 0, 0.5
    f, e = _FREXP(m)  # m = f * 2**e, f in [0.5, 1), e in [LO_EXP + 1, 0]
    t = (2.0 * f - 1.0) * SUB
    k = int(t)
    return 1 + (e - 1 - LO_EXP) * SUB + k, t - k


def _bin(m: float) -> int:
    return _bin_pos(m)[0]


N_GROUPS = -LO_EXP + 2  # bin 0; one group per octave; the top bin
_GROUP_START = [0] + [1 + g * SUB for g in range(-LO_EXP)] + [N_BINS - 1]


def _group(b: int) -> int:
    """The group of bin ``b``: 0 for bin 0, then one per octave, the top bin alone."""
    return (b + SUB - 1) // SUB if b < N_BINS - 1 else N_GROUPS - 1


def _tie_uniform(xs) -> float:
    """A number in (0, 1) determined by the sigma's exact bits (blake2b): the tie-breaker."""
    h = hashlib.blake2b(struct.pack("<6d", *xs), digest_size=8).digest()
    return (int.from_bytes(h, "little") + 0.5) / 2.0**64


class ConformalPrecision:
    """Conformal p-value of the precision statistic (module docstring).

    ``alpha``: the flag's false-flag rate, in (0, 0.5]. ``min_n``: detections in the
    histogram before a statistic is computed (the model's ``ood_precision_min_n``).
    """

    FORMAT = "imrisk.consumers.core.ood.ConformalPrecision"

    def __init__(self, *, alpha: float = 0.01, min_n: int = 80) -> None:
        if not (0.0 < float(alpha) <= 0.5):
            raise ModelInputError("must be in (0, 0.5]", reason="out_of_range", field="ood_conformal_alpha", value=alpha)
        if int(min_n) != min_n or min_n < 1:
            raise ModelInputError("must be an integer >= 1", reason="out_of_range", field="min_n", value=min_n)
        self.alpha = float(alpha)
        self.min_n = int(min_n)
        self.n_ref = 0
        self.n_withheld = 0
        self.counts = [0] * N_BINS
        # per octave of bins (bin 0, then SUB bins each, then the top bin): their totals, so a
        # rank is a sum of <= N_GROUPS + SUB integers instead of up to N_BINS (exact either way)
        self.groups = [0] * N_GROUPS
        self._memo: tuple | None = None  # (xs, m, n_ref, p) of the last p_value

    @property
    def ready(self) -> bool:
        """True once the p-value can reach ``alpha``: ``n_ref + 1 >= 1 / alpha``."""
        return (self.n_ref + 1) * self.alpha >= 1.0

    def statistic(self, hist: SigmaHistogram, xs) -> float | None:
        if hist.n < self.min_n:
            return None
        return hist.max_cdf(xs)  # kept by the histogram until it learns: the model asked it the same

    def p_value(self, hist: SigmaHistogram, xs) -> float | None:
        """The conformal p-value of validated ``xs`` against ``hist``; None without references."""
        m = self.statistic(hist, xs)
        if m is None or self.n_ref == 0:
            return None
        memo = self._memo
        if memo is not None and memo[1] == m and memo[2] == self.n_ref and type(xs) is list and memo[0] == xs:
            return memo[3]  # the prediction's own p, asked again when learning
        p = self._p_value(m, xs)
        self._memo = (list(xs), m, self.n_ref, p) if type(xs) is list else None
        return p

    def _p_value(self, m: float, xs) -> float:
        b = _bin(m)
        # references in m's bin are ties: broken by a uniform drawn from the sigma itself
        # (a hash, so replay gives the same number): the randomised conformal p-value
        u = _tie_uniform(xs)
        g = _group(b)
        below = sum(self.groups[:g]) + sum(self.counts[_GROUP_START[g]:b])  # == sum(self.counts[:b])
        return (below + u * (self.counts[b] + 1)) / (self.n_ref + 1)

    def flag(self, p: float | None) -> bool:
        return p is not None and self.ready and p <= self.alpha

    def learn(self, hist: SigmaHistogram, xs, success: bool = True) -> None:
        """Add ``xs``'s statistic as a reference; call *before* ``xs`` enters ``hist``.

        A detection this test flags *and whose task then failed* is not added (counted in
        ``n_withheld``): a precise-looking detection that failed is evidence of a biased
        detector, and must not teach the test that such precision is normal (module
        docstring, "Withheld references")."""
        m = self.statistic(hist, xs)
        if m is None:
            return
        if not success and self.flag(self.p_value(hist, xs)):
            self.n_withheld += 1
            return
        b = _bin(m)
        self.counts[b] += 1
        self.groups[_group(b)] += 1
        self.n_ref += 1

    def to_state(self) -> dict:
        return {"format": self.FORMAT, "alpha": self.alpha.hex(), "min_n": self.min_n, "n_ref": self.n_ref,
                "n_withheld": self.n_withheld, "counts": {str(i): c for i, c in enumerate(self.counts) if c}}

    @classmethod
    def from_state(cls, d: Mapping[str, Any]) -> "ConformalPrecision":
        if not isinstance(d, Mapping) or d.get("format") != cls.FORMAT:
            raise ModelInputError("not a ConformalPrecision snapshot", reason="unknown_kind", field="format",
                                  value=d.get("format") if isinstance(d, Mapping) else type(d).__name__)
        c = cls(alpha=float.fromhex(d["alpha"]), min_n=d["min_n"])
        for i, v in d["counts"].items():
            if not 0 <= int(i) < N_BINS:
                raise ModelInputError(f"a bin is in [0, {N_BINS})", reason="bad_snapshot", field="counts", value=i)
            c.counts[int(i)] = int(v)
            c.groups[_group(int(i))] += int(v)
        c.n_ref = int(d["n_ref"])
        c.n_withheld = int(d["n_withheld"])
        if sum(c.counts) != c.n_ref:
            raise ModelInputError("counts do not add up to n_ref", reason="bad_snapshot", field="counts", value=sum(c.counts))
        return c
