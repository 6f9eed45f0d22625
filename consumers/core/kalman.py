"""The Kalman step of a d-dimensional Gaussian posterior, written out once per d.

Every Bayesian logistic model here (:class:`~imrisk.consumers.core.experts.BayesLogit`:
the logistic experts, the tolerance model, the twin's prior, the stacker) predicts and
learns with the same two pieces of linear algebra on a posterior ``N(m, S)``:

``moments(m, s, phi) -> (a, v, u)``
    ``a = m . phi``, ``u = S phi``, ``v = phi . u`` (each sum left to right from ``0.0``:
    the numbers of ``sum(map(mul, ...))``, row by row);
``quad(s, phi) -> (v, u)``
    the same without ``a`` (a model whose ``a`` is not linear in ``phi``);
``update(m, s, u, g, c) -> (m', s')``
    ``m' = m + g u`` and ``S' = S - (c u) u^T``, element by element as
    ``m_i + u_i g`` and ``S_ij - (c u_i) u_j``.

``s`` is ``S`` flattened row by row (a list of ``d * d`` floats). The functions are
generated from their loops (:func:`kernels`, cached per d) as straight-line code over
local variables: the same float operations in the same order as the loops
(``tests/test_kalman.py`` compares them bit for bit with :func:`moments_loop` and
:func:`update_loop`), about 3x faster at d = 7 in CPython, where a list comprehension
per row costs more than the arithmetic. numpy is no help at this size: a 7x7 product is
a few hundred nanoseconds of arithmetic under a microsecond of call, and its sums run in
another order.
"""

from __future__ import annotations

from functools import lru_cache
from operator import mul as _mul
from typing import Callable, NamedTuple, Sequence

__all__ = ["MAX_D", "Kernels", "kernels", "moments_loop", "update_loop", "flat", "rows"]

#: The largest dimension written out (the models here use 2 to 13). Code of d * d terms is
#: generated and kept per d, so d comes from a short list, never unchecked from outside
#: (generating a standardizer of d = 32 takes 3 ms, of d = 64 over a second).
MAX_D = 32


class Kernels(NamedTuple):
    d: int
    moments: Callable[[Sequence[float], Sequence[float], Sequence[float]], tuple[float, float, list[float]]]
    quad: Callable[[Sequence[float], Sequence[float]], tuple[float, list[float]]]
    update: Callable[[Sequence[float], Sequence[float], Sequence[float], float, float], tuple[list[float], list[float]]]


def moments_loop(m: Sequence[float], s: Sequence[float], phi: Sequence[float]) -> tuple[float, float, list[float]]:
    """The reference of ``moments``: ``(m . phi, phi . S phi, S phi)`` by loops (``v`` not clipped)."""
    d = len(m)
    a = sum(map(_mul, m, phi))
    u = [sum(map(_mul, s[i * d:(i + 1) * d], phi)) for i in range(d)]
    return a, sum(map(_mul, phi, u)), u


def update_loop(m: Sequence[float], s: Sequence[float], u: Sequence[float], g: float,
                c: float) -> tuple[list[float], list[float]]:
    """The reference of ``update``: ``(m + g u, S - (c u) u^T)`` by loops."""
    d = len(m)
    cu = [c * ui for ui in u]
    return ([mi + ui * g for mi, ui in zip(m, u)],
            [s[i * d + j] - cu[i] * u[j] for i in range(d) for j in range(d)])


def _source(d: int) -> str:
    s = [f"s{i}_{j}" for i in range(d) for j in range(d)]
    p = [f"p{j}" for j in range(d)]
    u = [f"u{i}" for i in range(d)]
    un = ", ".join(s) + ","

    def dot(xs, ys):
        return "0.0 + " + " + ".join(f"{x} * {y}" for x, y in zip(xs, ys))

    rows_u = [f"    u{i} = {dot(s[i * d:(i + 1) * d], p)}" for i in range(d)]
    lines = [
        "def moments(m, s, phi):",
        f"    {un} = s",
        f"    {', '.join(p)}, = phi",
        f"    a = {dot([f'm[{j}]' for j in range(d)], p)}",
        *rows_u,
        f"    return a, {dot(p, u)}, [{', '.join(u)}]",
        "",
        "def quad(s, phi):",
        f"    {un} = s",
        f"    {', '.join(p)}, = phi",
        *rows_u,
        f"    return {dot(p, u)}, [{', '.join(u)}]",
        "",
        "def update(m, s, u, g, c):",
        f"    {un} = s",
        f"    {', '.join(u)}, = u",
        f"    {', '.join(f'c{i}' for i in range(d))}, = " + ", ".join(f"c * u{i}" for i in range(d)) + ",",
        "    return ([" + ", ".join(f"m[{i}] + u{i} * g" for i in range(d)) + "],",
        "            [" + ", ".join(f"s{i}_{j} - c{i} * u{j}" for i in range(d) for j in range(d)) + "])",
    ]
    return "\n".join(lines) + "\n"


@lru_cache(maxsize=None)
def kernels(d: int) -> Kernels:
    """The written-out ``moments``, ``quad`` and ``update`` of dimension ``d`` (1 to :data:`MAX_D`)."""
    if not isinstance(d, int) or not 1 <= d <= MAX_D:
        raise ValueError(f"d={d!r}: a posterior's dimension is an integer in [1, {MAX_D}]")
    ns: dict = {}
    exec(compile(_source(d), f"<imrisk.consumers.core.kalman d={d}>", "exec"), ns)
    return Kernels(d, ns["moments"], ns["quad"], ns["update"])


def flat(rows_: Sequence[Sequence[float]]) -> list[float]:
    """A matrix as rows → flattened row by row."""
    return [x for r in rows_ for x in r]


def rows(s: Sequence[float], d: int) -> list[list[float]]:
    """Flattened row by row → the matrix as rows."""
    return [list(s[i * d:(i + 1) * d]) for i in range(d)]
