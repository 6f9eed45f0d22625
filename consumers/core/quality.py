"""Drift of prediction quality: is the model getting worse than it was?

``DriftMonitor`` watches the prequential error stream of one model with river's
``drift.ADWIN``. The signal is the Brier term ``(p_success - y)^2`` (default; uses the
whole probability) or the 0/1 error of the predicted class (``signal="error"``).

Guarantees and limits
---------------------
* Feed it in interaction order, the prediction made *before* the outcome was learned;
  ``None`` predictions are skipped (nothing to judge).
* The first ``warmup`` predictions are not monitored (default 100: the paper's initial
  learning phase, where the error falls as the model learns — a change ADWIN would
  otherwise report).
* ADWIN reports any change in the mean; by default only a *worsening* (mean error of the
  recent window above the mean before the change) raises an alert (``alert_on="any"``
  reports improvements too). ADWIN's false-alarm bound is set by ``delta``.
* Detection needs evidence: after an abrupt change expect tens to a few hundred
  outcomes before the alert (ADWIN checks every ``clock`` updates).
"""

from __future__ import annotations

from typing import Any

from river import drift

from imrisk.consumers.core.metrics import check_actual, check_p

__all__ = ["DriftMonitor"]


class DriftMonitor:
    def __init__(
        self,
        *,
        signal: str = "brier",
        delta: float = 0.002,
        warmup: int = 100,
        alert_on: str = "worse",
        clock: int = 32,
    ) -> None:
        if signal not in ("brier", "error"):
            raise ValueError(f"signal={signal!r}: must be 'brier' or 'error'")
        if alert_on not in ("worse", "any"):
            raise ValueError(f"alert_on={alert_on!r}: must be 'worse' or 'any'")
        if not (0.0 < delta < 1.0):
            raise ValueError(f"delta={delta!r}: must be in (0, 1)")
        if warmup < 0:
            raise ValueError(f"warmup={warmup!r}: must be >= 0")
        self.signal = signal
        self.alert_on = alert_on
        self.warmup = warmup
        self._adwin = drift.ADWIN(delta=delta, clock=clock)
        self.n_predictions = 0
        self.n_alerts = 0

    def update(self, p_success: float | None, actual: bool) -> dict[str, Any] | None:
        """Feed one (prediction, outcome); returns an alert dict when a drift is detected.

        Alert keys: ``alert_kind`` ("drift"), ``message``, ``value`` (mean error of the
        recent window), ``before`` (mean error before the change), ``direction``
        ("worse"/"better"), ``n_predictions`` (predictions seen, warm-up included),
        ``signal``, ``detector``.
        """
        y = check_actual(actual)
        if p_success is None:
            return None
        p = check_p(p_success)
        self.n_predictions += 1
        if self.n_predictions <= self.warmup:
            return None
        x = (p - (1.0 if y else 0.0)) ** 2 if self.signal == "brier" else float((p >= 0.5) != y)
        before = self._adwin.estimation
        self._adwin.update(x)
        if not self._adwin.drift_detected:
            return None
        after = self._adwin.estimation
        direction = "worse" if after > before else "better"
        if self.alert_on == "worse" and direction != "worse":
            return None
        self.n_alerts += 1
        return {
            "alert_kind": "drift",
            "message": (
                f"prediction {self.signal} changed from {before:.3f} to {after:.3f} "
                f"({direction}) after {self.n_predictions} predictions"
            ),
            "value": after,
            "before": before,
            "direction": direction,
            "n_predictions": self.n_predictions,
            "signal": self.signal,
            "detector": "ADWIN",
        }
