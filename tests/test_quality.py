"""Drift of the prequential error: alert after a change, not before (fixed seeds)."""

from __future__ import annotations

import numpy as np
import pytest

from imrisk.consumers.core.model import RiskModel
from imrisk.consumers.core.quality import DriftMonitor
from model_support import eq8_sigmas, p_success_of

FLIP_AT = 1000


def _run(monitor: DriftMonitor, seed: int, flip: bool, n: int = 2000) -> list[tuple[int, dict]]:
    """A prequential GNB on eq.-8 data; with ``flip`` the success mechanism inverts at FLIP_AT."""
    rng = np.random.default_rng(seed)
    model = RiskModel()
    alerts = []
    for i, s in enumerate(eq8_sigmas(n, seed)):
        ps = p_success_of(s)
        if flip and i >= FLIP_AT:
            ps = 1.0 - ps
        y = bool(rng.random() < ps)
        p = model.predict_proba_one(s)
        a = monitor.update(None if p is None else p[True], y)
        if a is not None:
            alerts.append((i, a))
        model.learn_one(s, y)
    return alerts


@pytest.mark.parametrize("signal", ["brier", "error"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_alert_after_the_success_rate_flips_and_not_before(signal, seed):
    alerts = _run(DriftMonitor(signal=signal), seed, flip=True)
    assert alerts, "no drift alert at all"
    first_i, first = alerts[0]
    assert FLIP_AT <= first_i < FLIP_AT + 300
    assert first["alert_kind"] == "drift" and first["direction"] == "worse"
    assert first["value"] > first["before"]
    assert signal in first["message"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_alert_on_a_stationary_stream(seed):
    assert _run(DriftMonitor(), seed, flip=False) == []


def test_none_predictions_and_warmup_are_not_monitored():
    d = DriftMonitor(warmup=5)
    for _ in range(3):
        assert d.update(None, True) is None
    assert d.n_predictions == 0
    for _ in range(5):
        d.update(0.9, False)
    assert d.n_predictions == 5 and d._adwin.width == 0


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="signal='x'"):
        DriftMonitor(signal="x")
    with pytest.raises(ValueError, match="p_success=2"):
        DriftMonitor().update(2, True)
