"""Physics fidelity: halving the time step must not change outcomes beyond the noise floor.

The default configuration key and its ``-fine`` profile (dt/2, everything else equal) run
the same 400 sampled Dataset-1 detections (the mission's own sampler, eq. 8-10); their
success/failure must agree on at least 98.5 % (issue 16).
"""

import numpy as np
import pytest

from imrisk.producers.mission import MissionPlan, plan_detections
from imrisk.producers.sim import Simulator
from imrisk.producers.task import DEFAULT_TASK
from imrisk.producers.tasks import CONFIG_KEY, CONFIGS


def test_fine_profile_is_the_default_at_half_dt():
    base, fine = CONFIGS[CONFIG_KEY], CONFIGS[CONFIG_KEY + "-fine"]
    assert fine.dt_s == pytest.approx(base.dt_s / 2)
    assert {k: v for k, v in vars(fine).items() if k != "dt_s"} == {k: v for k, v in vars(base).items() if k != "dt_s"}


@pytest.mark.slow
def test_outcomes_agree_between_dt_and_half_dt():
    dets = [d.estimated_pose.as_array() for d in plan_detections(MissionPlan("fidelity", interactions=400, seed=2024))]
    outcomes = {}
    for key in (CONFIG_KEY, CONFIG_KEY + "-fine"):
        with Simulator(DEFAULT_TASK, CONFIGS[key]) as sim:
            outcomes[key] = np.array([sim.run(e, DEFAULT_TASK.start_pose).success for e in dets])
    a, b = outcomes[CONFIG_KEY], outcomes[CONFIG_KEY + "-fine"]
    assert 0.2 < a.mean() < 0.9, "the sample must mix outcomes for agreement to mean anything"
    agreement = float(np.mean(a == b))
    assert agreement >= 0.985, (agreement, np.flatnonzero(a != b).tolist())
