"""Decision support (paper 5.3): P(failure) and the cost of a failure into a recommendation.

Thresholds are on **P(failure)**, not on expected cost: the operator sets them per
consequence class (a leaking valve gets a lower ``abort_above`` than a dropped tool),
and ``consequence_cost`` turns P(failure) into the expected cost that is reported with
the recommendation (``expected_cost = p_failure * consequence_cost``, in the unit the
cost is given in). The rule, in this order:

1. no prediction (model untrained or one class seen: ``p_failure is None``) -> "re-observe";
2. ``ood_flag`` (sigma unlike what the model learned: unlikely under it, or more precise
   than it on every axis; see :mod:`imrisk.consumers.core.model`) -> "re-observe", whatever
   the probability says: the number is an extrapolation;
3. ``p_failure < proceed_below`` -> "proceed"; ``p_failure > abort_above`` -> "abort";
   otherwise (inclusive band) -> "re-observe": a better pose estimate may move it.

This is one input to a human's decision (the paper's caveat), not an interlock.
"""

from __future__ import annotations

from imrisk.schemas.errors import ConfigError
from imrisk.schemas.fastinit import written_out_init
from imrisk.schemas.vocabulary import RECOMMENDATIONS

import math
from dataclasses import dataclass
from typing import Any, Iterable

__all__ = ["PolicyError", "Decision", "CostPolicy", "rank_alternatives", "RECOMMENDATIONS"]



class PolicyError(ConfigError, ValueError):
    """A policy value or decision input out of range; ``field`` and ``value`` say which."""

    def __init__(self, message: str, *, field: str, value: Any):
        ConfigError.__init__(self, message, reason="bad_policy", field=field, value=value)


def _prob(field: str, v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise PolicyError("must be a number in [0, 1]", field=field, value=v) from None
    if not (0.0 <= f <= 1.0):
        raise PolicyError("must be in [0, 1]", field=field, value=v)
    return f


@written_out_init  # one a prediction
@dataclass(frozen=True, slots=True)
class Decision:
    """``recommendation`` in :data:`RECOMMENDATIONS`; ``expected_cost`` None without a prediction."""

    recommendation: str
    expected_cost: float | None
    p_failure: float | None
    reason: str


@dataclass(frozen=True, slots=True)
class CostPolicy:
    """``consequence_cost`` >= 0 (finite); ``0 <= proceed_below <= abort_above <= 1``."""

    consequence_cost: float
    proceed_below: float
    abort_above: float

    def __post_init__(self) -> None:
        c = self.consequence_cost
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) or c < 0:
            raise PolicyError("must be a finite number >= 0", field="consequence_cost", value=c)
        _prob("proceed_below", self.proceed_below)
        _prob("abort_above", self.abort_above)
        if self.proceed_below > self.abort_above:
            raise PolicyError(
                f"must be <= abort_above={self.abort_above!r}", field="proceed_below", value=self.proceed_below
            )

    def decide(self, p_failure: float | None, ood_flag: bool = False) -> Decision:
        """Apply the rule of the module docstring to one prediction."""
        if p_failure is None:
            return Decision("re-observe", None, None, "no prediction: the model is untrained or has seen one outcome class only")
        p = _prob("p_failure", p_failure)
        cost = p * self.consequence_cost
        if ood_flag:
            return Decision(
                "re-observe", cost, p,
                f"sigma is out of the learned distribution (OOD): P(failure)={p:.3f} is an extrapolation",
            )
        if p < self.proceed_below:
            return Decision("proceed", cost, p, f"P(failure)={p:.3f} < proceed_below={self.proceed_below:g}")
        if p > self.abort_above:
            return Decision("abort", cost, p, f"P(failure)={p:.3f} > abort_above={self.abort_above:g}")
        return Decision(
            "re-observe", cost, p,
            f"P(failure)={p:.3f} in [{self.proceed_below:g}, {self.abort_above:g}]: a better pose estimate may decide it",
        )


def rank_alternatives(alternatives: Iterable[tuple[Any, float | None]]) -> list[tuple[Any, float | None]]:
    """Alternatives sorted by P(success), highest first (paper 5.3).

    Ties keep their input order; alternatives without a prediction (``None``) come last,
    in input order. Probabilities outside [0, 1] raise :class:`PolicyError`.
    """
    items = list(alternatives)
    for alt_id, p in items:
        if p is not None:
            _prob(f"p_success[{alt_id!r}]", p)
    return sorted(items, key=lambda it: (it[1] is None, -(it[1] or 0.0)))
