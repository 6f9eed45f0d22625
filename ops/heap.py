"""A long-running service's heap, settled once its start-up is done.

CPython's cyclic collector walks every tracked object of the generation it collects, and a
full collection walks them all: the modules, functions and classes a service imported
(numpy, scipy, pyarrow, river, zenoh: ~86 000 objects in a predictor) and what its
rebuild loaded. None of that becomes garbage while the service runs, yet every full
collection walked it again: 50-110 ms a pass on this 2-core machine, spent inside whatever
interaction was being folded (``imrisk bench latency`` prints the pause before settling and
after a run: 72 and 2.9 ms).

`settle` collects once and moves what survives into the permanent generation
(`gc.freeze`): the collector never walks it again. Reference counting still frees any of
it that is dropped; only a reference cycle among frozen objects that later becomes garbage
would be kept (start-up state has none that the service drops). The services call it once
they are ready (`imrisk predictor` after its rebuild, `imrisk recorder`, `mission run`),
never a library: a test process calling it would keep every earlier test's cycles.
"""

from __future__ import annotations

import gc

__all__ = ["settle"]


def settle() -> int:
    """Collect, then freeze what survives; returns the number of objects frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
