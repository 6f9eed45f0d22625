"""Per-axis empirical distribution of learned sigma values, in fixed log-spaced bins.

``SigmaHistogram`` keeps, for each of the six sigma components, integer counts in a
fixed set of bins and answers a smoothed empirical CDF ``F_k(x)``. The risk model uses
it for the low-side "too precise" OOD test (:mod:`imrisk.consumers.core.model`).

Guarantees and limits
---------------------
* **Deterministic and exact.** The bin of a value comes from ``math.frexp`` (exact in
  IEEE arithmetic, no ``log``): ``x = m * 2**e`` with ``m`` in [0.5, 1), octave ``e``,
  and :data:`SUB` equal-width sub-bins per octave at position ``(2m - 1) * SUB`` (also
  exact: a subtraction within one binade and a power-of-two product). The state is
  integer counts, so folding the same values in the same order (or in any order) gives
  identical state on any machine, and a snapshot is exact.
* **Bounded memory, O(1) learning.** ``(HI_EXP - LO_EXP) * SUB + 2`` = 186 counts per
  axis, whatever the number of values; ``add`` is six increments.
* **Range.** Interior bins cover ``[2**LO_EXP, 2**HI_EXP)`` = [0.95e-6, 8) in the
  feature's unit (m or rad), relative bin width 6–12 %. Values below (including an
  exact 0, e.g. perfect perception) share an underflow bin, values at or above 8 an
  overflow bin; inside those two the CDF uses the mid-rank (half the bin's count).
* **Smoothed CDF.** ``F_k(x) = (rank_k(x) + 1) / (n + 2)`` where ``rank_k(x)`` is the
  count of learned values below ``x``, interpolated linearly inside ``x``'s bin. The
  ``+1 / +2`` keeps ``F`` inside (0, 1) and, for small ``F``, errs upwards (towards
  "not unusual"): a conservative estimate of a lower-tail probability.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["SigmaHistogram", "LO_EXP", "HI_EXP", "SUB", "N_BINS", "N_AXES"]

LO_EXP = -20  #: values below 2**-20 (≈ 0.95e-6) go to the underflow bin 0
HI_EXP = 3  #: values >= 2**3 = 8 go to the overflow bin N_BINS - 1
SUB = 8  #: equal-width sub-bins per octave
N_OCT = HI_EXP - LO_EXP
N_BINS = N_OCT * SUB + 2
N_AXES = 6

_LO = 2.0**LO_EXP
_HI = 2.0**HI_EXP
_FREXP = math.frexp


class SigmaHistogram:
    """Counts of learned sigma values per axis; see the module docstring.

    Values are validated by the caller (:func:`imrisk.consumers.core.model.as_features`):
    six finite numbers >= 0 in feature order.
    """

    __slots__ = ("n", "_counts", "_octaves", "_memo")

    def __init__(self) -> None:
        self.n = 0
        # Two levels, so a rank is a sum of <= N_OCT + SUB counts: the per-bin counts
        # and, per octave (with under/overflow as octaves of one bin), their totals.
        self._counts: list[list[int]] = [[0] * N_BINS for _ in range(N_AXES)]
        self._octaves: list[list[int]] = [[0] * (N_OCT + 2) for _ in range(N_AXES)]
        self._memo: tuple | None = None  # (xs, max_cdf(xs)) while nothing was added since

    def add(self, xs: Sequence[float]) -> None:
        """Count one learned sigma (six values, feature order)."""
        frexp = _FREXP
        for counts, octaves, x in zip(self._counts, self._octaves, xs):
            if x < _LO:
                counts[0] += 1
                octaves[0] += 1
            elif x >= _HI:
                counts[N_BINS - 1] += 1
                octaves[N_OCT + 1] += 1
            else:  # x = m * 2**e, 0.5 <= m < 1; sub-bin (2m - 1) * SUB, exact
                m, e = frexp(x)
                counts[1 + (e - LO_EXP - 1) * SUB + int((m + m - 1.0) * SUB)] += 1
                octaves[e - LO_EXP] += 1
        self.n += 1
        self._memo = None

    def cdf(self, axis: int, x: float) -> float:
        """Smoothed ``F_axis(x)`` = (values below x, interpolated, + 1) / (n + 2)."""
        return self._rank(self._counts[axis], self._octaves[axis], x) / (self.n + 2.0)

    def _rank(self, counts: list[int], octaves: list[int], x: float) -> float:
        # values below x, interpolated inside x's bin, + 1 (the smoothing numerator)
        if x < _LO:
            return 0.5 * counts[0] + 1.0
        if x >= _HI:
            return self.n - 0.5 * counts[N_BINS - 1] + 1.0
        m, e = _FREXP(x)
        t = (m + m - 1.0) * SUB  # in [0, SUB), exact
        j = int(t)
        start = 1 + (e - LO_EXP - 1) * SUB
        b = start + j
        return sum(octaves[: e - LO_EXP]) + sum(counts[start:b]) + (t - j) * counts[b] + 1.0

    def max_cdf(self, xs: Sequence[float]) -> float:
        """``max_k F_k(xs[k])`` over the six axes (the same numbers as :meth:`cdf`).

        The last answer for a list ``xs`` is kept until the next :meth:`add`: the model's
        precision test and the conformal test ask it for the same sigma on every prediction."""
        memo = self._memo
        if memo is not None and type(xs) is list and memo[0] == xs:
            return memo[1]
        best = 0.0
        n = self.n
        frexp = _FREXP
        for counts, octaves, x in zip(self._counts, self._octaves, xs):
            # _rank, inlined: this is on every prediction's path
            if x < _LO:
                r = 0.5 * counts[0] + 1.0
            elif x >= _HI:
                r = n - 0.5 * counts[N_BINS - 1] + 1.0
            else:
                m, e = frexp(x)
                t = (m + m - 1.0) * SUB
                j = int(t)
                start = 1 + (e - LO_EXP - 1) * SUB
                b = start + j
                r = sum(octaves[: e - LO_EXP]) + sum(counts[start:b]) + (t - j) * counts[b] + 1.0
            if r > best:
                best = r
        best = best / (n + 2.0)
        self._memo = (list(xs), best) if type(xs) is list else None
        return best

    # -------------------------------------------------------------- snapshots
    def to_state(self) -> dict[str, Any]:
        """Exact, JSON-serialisable: the layout constants and the non-zero counts per axis."""
        return {
            "lo_exp": LO_EXP, "hi_exp": HI_EXP, "sub": SUB, "n": self.n,
            "counts": [{str(b): c for b, c in enumerate(cs) if c} for cs in self._counts],
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> "SigmaHistogram":
        """Rebuild from :meth:`to_state`; raises ``ValueError`` naming the bad field."""
        layout = (state.get("lo_exp"), state.get("hi_exp"), state.get("sub"))
        if layout != (LO_EXP, HI_EXP, SUB):
            raise ValueError(f"sigma histogram layout {layout} != {(LO_EXP, HI_EXP, SUB)}")
        axes = state.get("counts")
        if not isinstance(axes, list) or len(axes) != N_AXES:
            raise ValueError(f"sigma histogram: counts must be {N_AXES} mappings, got {axes!r:.80}")
        h = cls()
        for k, cs in enumerate(axes):
            for key, c in cs.items():
                b = int(key)
                if not (0 <= b < N_BINS) or int(c) != c or c < 1:
                    raise ValueError(f"sigma histogram: axis {k} bin {key!r} count {c!r}")
                h._counts[k][b] = int(c)
                h._octaves[k][(b + SUB - 1) // SUB if b < N_BINS - 1 else N_OCT + 1] += int(c)
        h.n = int(state.get("n", -1))
        if any(sum(cs) != h.n for cs in h._counts):
            raise ValueError(f"sigma histogram: n={state.get('n')!r} does not match the counts")
        return h

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SigmaHistogram) and self.n == other.n and self._counts == other._counts

    def __getstate__(self) -> dict[str, Any]:
        return {"n": self.n, "_counts": self._counts, "_octaves": self._octaves}

    def __setstate__(self, d: dict[str, Any]) -> None:
        self.n, self._counts, self._octaves = d["n"], d["_counts"], d["_octaves"]
        self._memo = None
