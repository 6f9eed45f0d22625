"""Online Platt scaling on top of the GNB's P(success) (the paper's Table 2 shows it
pessimistic at the low end and slightly optimistic elsewhere).

``p_cal = sigmoid(a * logit(p) + b)``, ``(a, b)`` learned by SGD on the log loss, one
outcome at a time. It starts at the identity (a = 1, b = 0): before any outcome the
calibrated value is the raw one (clipped).

Prequential by construction: call :meth:`OnlinePlatt.calibrate_one` with the prediction
made before the task, then :meth:`OnlinePlatt.learn_one` with the same raw prediction and
the outcome. :meth:`OnlinePlatt.step` does both in that order and returns the value that
was calibrated *before* learning.

Limits: two parameters can fix a monotone logistic distortion (over/under-confidence, a
bias); not a non-monotone one. ``p`` is clipped to [clip, 1 - clip] (default 1e-4, so
|logit| <= 9.2) to keep the gradient bounded; the calibrated value never reaches 0 or 1.
"""

from __future__ import annotations

import math
from typing import Any

from imrisk.consumers.core.metrics import check_actual, check_p

__all__ = ["OnlinePlatt"]


def _sigmoid(z: float) -> float:
    if z >= 0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z)
    return e / (1.0 + e)


class OnlinePlatt:
    def __init__(self, *, lr: float = 0.01, clip: float = 1e-4) -> None:
        if not (lr > 0 and math.isfinite(lr)):
            raise ValueError(f"lr={lr!r}: must be a finite number > 0")
        if not (0 < clip < 0.5):
            raise ValueError(f"clip={clip!r}: must be in (0, 0.5)")
        self.lr = lr
        self.clip = clip
        self.a = 1.0
        self.b = 0.0
        self.n_learned = 0

    def _logit(self, p: float) -> float:
        p = min(max(p, self.clip), 1.0 - self.clip)
        return math.log(p / (1.0 - p))

    def calibrate_one(self, p_success: float | None) -> float | None:
        """Calibrated P(success); None passes through (no prediction, nothing to calibrate)."""
        if p_success is None:
            return None
        return _sigmoid(self.a * self._logit(check_p(p_success)) + self.b)

    def learn_one(self, p_success: float | None, actual: bool) -> None:
        """One SGD step on the log loss of ``sigmoid(a logit(p) + b)``; None is skipped."""
        y = check_actual(actual)
        if p_success is None:
            return
        z = self._logit(check_p(p_success))
        g = _sigmoid(self.a * z + self.b) - (1.0 if y else 0.0)
        self.a -= self.lr * g * z
        self.b -= self.lr * g
        self.n_learned += 1

    def step(self, p_success: float | None, actual: bool) -> float | None:
        """Calibrate with what was learned so far, then learn from this outcome."""
        out = self.calibrate_one(p_success)
        self.learn_one(p_success, actual)
        return out

    def to_state(self) -> dict[str, Any]:
        return {"a": self.a.hex(), "b": self.b.hex(), "lr": self.lr.hex(), "clip": self.clip.hex(), "n_learned": self.n_learned}

    @classmethod
    def from_state(cls, d: dict[str, Any]) -> "OnlinePlatt":
        c = cls(lr=float.fromhex(d["lr"]), clip=float.fromhex(d["clip"]))
        c.a, c.b, c.n_learned = float.fromhex(d["a"]), float.fromhex(d["b"]), int(d["n_learned"])
        return c
