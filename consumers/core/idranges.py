"""A set of integers kept as sorted, disjoint, non-adjacent ranges ``lo..hi``.

For the interaction ids of a mission that are done (`PredictorCore`): they are mostly
consecutive, so a mission of any length stays a few ranges instead of one set entry
(~60 B) per id. ``add`` and ``in`` are a bisect over the range starts (O(log r), r the
number of ranges); ``add`` merges a new id into its neighbours when it touches them.
"""

from __future__ import annotations

from bisect import bisect_right
from typing import Iterator

__all__ = ["IdRanges"]


class IdRanges:
    """``add(i)``, ``i in r``, ``len(r)`` (ids, not ranges), ``iter(r)`` (ids, ascending),
    ``ranges()`` (the ``(lo, hi)`` pairs)."""

    __slots__ = ("_lo", "_hi", "_n")

    def __init__(self) -> None:
        self._lo: list[int] = []  # range starts, ascending
        self._hi: list[int] = []  # range ends (inclusive); _hi[k] + 1 < _lo[k + 1]
        self._n = 0

    def __contains__(self, i: int) -> bool:
        k = bisect_right(self._lo, i) - 1
        return k >= 0 and i <= self._hi[k]

    def add(self, i: int) -> None:
        lo, hi = self._lo, self._hi
        k = bisect_right(lo, i) - 1  # the range starting at or before i, or -1
        if k >= 0 and i <= hi[k]:
            return  # already in
        joins_left = k >= 0 and hi[k] == i - 1
        joins_right = k + 1 < len(lo) and lo[k + 1] == i + 1
        if joins_left and joins_right:  # i fills the gap between two ranges
            hi[k] = hi[k + 1]
            del lo[k + 1], hi[k + 1]
        elif joins_left:
            hi[k] = i
        elif joins_right:
            lo[k + 1] = i
        else:
            lo.insert(k + 1, i)
            hi.insert(k + 1, i)
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[int]:
        for lo, hi in zip(self._lo, self._hi):
            yield from range(lo, hi + 1)

    def ranges(self) -> list[tuple[int, int]]:
        return list(zip(self._lo, self._hi))

    def __repr__(self) -> str:
        return f"IdRanges({self.ranges()})"
