"""Benchmarks (scripts with main(), not tests)."""

import os


def nice_at_least(n: int = 5) -> None:
    """Lower this process's priority to niceness ``n`` once (``os.nice`` adds: calling it per
    chunk of work would push a pool worker to 19 after a few chunks)."""
    now = os.nice(0)
    if now < n:
        os.nice(n - now)
