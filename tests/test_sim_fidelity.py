"""Physics fidelity: halving the time step must not change outcomes beyond the noise floor.

The default configuration key and its ``-fine`` profile (dt/2, everything else equal: every
duration, gain and rate of :class:`SimConfig` is in seconds, so the fine profile is the same
robot stepped twice as often) run the same 400 sampled Dataset-1 detections (the mission's
own sampler, eq. 8-10, seed 2024).  Issue 16 asks for >= 98.5 % agreement on 400; the
disagreements left and their causes are listed in ``producers/sim.py``.
"""

import numpy as np
import pytest

from imrisk.producers.mission import MissionPlan, plan_detections
from imrisk.producers.sim import Simulator
from imrisk.producers.task import DEFAULT_TASK
from imrisk.producers.registry import CONFIG_KEY, CONFIGS


def test_fine_profile_is_the_default_at_half_dt():
    base, fine = CONFIGS[CONFIG_KEY], CONFIGS[CONFIG_KEY + "-fine"]
    assert fine.dt_s == pytest.approx(base.dt_s / 2)
    assert {k: v for k, v in vars(fine).items() if k != "dt_s"} == {k: v for k, v in vars(base).items() if k != "dt_s"}


def test_servo_gain_is_a_time_constant_not_a_per_step_fraction():
    with Simulator() as coarse, Simulator(DEFAULT_TASK, CONFIGS[CONFIG_KEY + "-fine"]) as fine:
        assert fine.world.servo_kp == pytest.approx(coarse.world.servo_kp / 2)  # same lag in seconds


@pytest.fixture(scope="module")
def outcomes():
    dets = [d.estimated_pose.as_array() for d in plan_detections(MissionPlan("fidelity", interactions=400, seed=2024))]
    out = {}
    for key in (CONFIG_KEY, CONFIG_KEY + "-fine"):
        with Simulator(DEFAULT_TASK, CONFIGS[key]) as sim:
            out[key] = np.array([sim.run(e, DEFAULT_TASK.start_pose).success for e in dets])
    return out[CONFIG_KEY], out[CONFIG_KEY + "-fine"]


@pytest.mark.slow
def test_outcomes_agree_to_the_issue_16_margin(outcomes):
    a, b = outcomes
    assert 0.2 < a.mean() < 0.9, "the sample must mix outcomes for agreement to mean anything"
    agreement = float(np.mean(a == b))
    assert agreement >= 0.985, (agreement, (np.flatnonzero(a != b) + 1).tolist())
