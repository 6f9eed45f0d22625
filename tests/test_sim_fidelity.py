"""Physics fidelity: halving the time step must not change outcomes beyond the noise floor."""

import numpy as np
import pytest

from imrisk.producers.perception import sample_detection
from imrisk.producers.sim import Simulator
from imrisk.producers.task import XI0


@pytest.mark.slow
def test_outcomes_agree_between_dt_and_half_dt():
    rng = np.random.default_rng(2024)
    dets = [sample_detection(rng, XI0) for _ in range(200)]
    outcomes = {}
    for dt in (1 / 240, 1 / 480):
        with Simulator(dt=dt) as sim:
            outcomes[dt] = np.array([sim.run(d.estimated_pose, XI0).success for d in dets])
    agreement = float(np.mean(outcomes[1 / 240] == outcomes[1 / 480]))
    assert agreement >= 0.97, agreement
