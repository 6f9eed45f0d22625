"""What several benchmarks share: open-loop pacing, percentiles, and a series of published probabilities."""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

import numpy as np

T = TypeVar("T")


def paced(items: Iterable[T], rate: float) -> Iterator[T]:
    """Yield ``items``, the k-th no earlier than k / rate seconds after the start (open loop:
    late items are not skipped, they catch up)."""
    t0 = time.perf_counter()
    for k, x in enumerate(items):
        due = t0 + k / rate
        now = time.perf_counter()
        if due > now:
            time.sleep(due - now)
        yield x


def pct(xs, q: float, scale: float = 1e3, ndigits: int | None = 3) -> float | None:
    """The q-th percentile of ``xs`` (seconds) in ms (``scale`` 1e3) or µs (1e6); None if empty."""
    if not len(xs):
        return None
    v = float(np.percentile(np.asarray(xs) * scale, q))
    return round(v, ndigits) if ndigits is not None else v


def probabilities(preds, attr: str) -> np.ndarray:
    """``attr`` (``p_success``, ``p_success_gnb``, …) of each Prediction as an array; 0.5
    where it is None (an expert that has not answered yet)."""
    return np.array([v if (v := getattr(x, attr)) is not None else 0.5 for x in preds])
