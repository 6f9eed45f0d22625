"""Online Platt scaling: prequential, and better calibrated on a miscalibrated stream."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from imrisk.consumers.core.calibration import OnlinePlatt
from imrisk.consumers.core.metrics import expected_calibration_error


def _miscalibrated(seed: int, n: int = 3000):
    # Truth p; the "model" reports sigmoid(2.5 logit p - 0.7): overconfident and biased.
    # The exact inverse is a = 1/2.5 = 0.4, b = 0.7/2.5 = 0.28.
    rng = np.random.default_rng(seed)
    p = rng.uniform(0.03, 0.97, n)
    y = rng.random(n) < p
    raw = 1 / (1 + np.exp(-(2.5 * np.log(p / (1 - p)) - 0.7)))
    return [float(v) for v in raw], [bool(v) for v in y]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ece_with_calibration_is_lower_on_a_miscalibrated_stream(seed):
    raw, y = _miscalibrated(seed)
    c = OnlinePlatt()
    cal = [c.step(p, a) for p, a in zip(raw, y)]
    assert expected_calibration_error(cal, y) < expected_calibration_error(raw, y)
    assert abs(c.a - 0.4) < 0.15 and abs(c.b - 0.28) < 0.2


def test_step_is_prequential():
    raw, y = _miscalibrated(3, 200)
    c = OnlinePlatt()
    for p, a in zip(raw, y):
        before = copy.deepcopy(c)
        out = c.step(p, a)
        assert out == before.calibrate_one(p)
        assert c.n_learned == before.n_learned + 1


def test_starts_as_identity_and_passes_none():
    c = OnlinePlatt()
    assert c.calibrate_one(0.3) == pytest.approx(0.3, abs=1e-12)
    assert c.calibrate_one(None) is None
    c.learn_one(None, True)
    assert c.n_learned == 0


def test_state_round_trip_is_exact():
    raw, y = _miscalibrated(4, 300)
    c = OnlinePlatt()
    for p, a in zip(raw, y):
        c.learn_one(p, a)
    r = OnlinePlatt.from_state(json.loads(json.dumps(c.to_state())))
    assert [r.calibrate_one(p) for p in raw] == [c.calibrate_one(p) for p in raw]


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="p_success=1.5"):
        OnlinePlatt().calibrate_one(1.5)
    with pytest.raises(ValueError, match="lr=0"):
        OnlinePlatt(lr=0)
