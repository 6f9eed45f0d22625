"""Registry of what the simulation knows: interaction types by (object_key, task_key), and
robot configurations by configuration key.

A Detection names its object, task and configuration; a simulation worker looks both up
here. The configuration key names the robot setup (arm, gripper, planner, physics
settings): outcomes only transfer within one (object, task, configuration) — paper 5.4 —
so a change of the physics or the grasp that changes outcomes gets a new key, and a
second physics profile is one more line in :data:`CONFIGS`.

Keys
    ``panda-pybullet-v1`` (retired, not served): the rim grasp of the first simulator;
    782–806 successes of 1000 against the paper's 641 (issue 16).
    ``panda-pybullet-v2`` (retired, not served): the grasp chosen from ``imrisk bench
    sensitivity``; 636/679/646 successes of 1000 (seeds 0-2), but its dt/2 profile was
    another robot (servo gain per step) and dt vs dt/2 agreed on 391/400 only.
    ``panda-pybullet-v3`` (default, ``schemas.vocabulary.DEFAULT_CONFIG_KEY``): v2 made
    step-independent (servo lag, gear ERP and the guard's force in seconds; fingers
    closing at the Franka Hand's 0.05 m/s; a 0.6 s descent), fingertips 1.7 cm above the
    ground (see :mod:`imrisk.producers.sim`, :mod:`imrisk.producers.task` and
    :mod:`imrisk.producers.robot_config`).
    ``panda-pybullet-v3-fine``: the same robot and task at dt/2 (1/480 s) — the
    fidelity reference of ``tests/test_sim_fidelity.py`` and ``imrisk bench sim``.
"""

from __future__ import annotations

import dataclasses

from imrisk.schemas.errors import ConfigError
from imrisk.schemas.vocabulary import DEFAULT_CONFIG_KEY

from .robot_config import SimConfig
from .task import DEFAULT_TASK, TaskSpec

__all__ = ["CONFIG_KEY", "CONFIGS", "TASKS", "config_for", "task_for"]

CONFIG_KEY = DEFAULT_CONFIG_KEY
CONFIGS: dict[str, SimConfig] = {CONFIG_KEY: SimConfig()}
CONFIGS[CONFIG_KEY + "-fine"] = dataclasses.replace(CONFIGS[CONFIG_KEY], dt_s=CONFIGS[CONFIG_KEY].dt_s / 2)
TASKS: dict[tuple[str, str], TaskSpec] = {(DEFAULT_TASK.object_key, DEFAULT_TASK.task_key): DEFAULT_TASK}


def task_for(object_key: str, task_key: str) -> TaskSpec:
    try:
        return TASKS[(object_key, task_key)]
    except KeyError:
        raise ConfigError(f"no simulated task; known: {sorted(TASKS)}", reason="unknown_task",
                          field="object_key/task_key", value=f"{object_key}/{task_key}") from None


def config_for(config_key: str) -> SimConfig:
    try:
        return CONFIGS[config_key]
    except KeyError:
        raise ConfigError(f"no simulated configuration; known: {sorted(CONFIGS)}", reason="unknown_config",
                          field="config_key", value=config_key) from None
