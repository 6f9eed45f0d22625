"""Registry of interaction types the simulation knows, by (object_key, task_key).

A Detection names its object and task; a simulation worker looks the spec up here. The
configuration key names the robot setup (arm, gripper, planner, physics settings):
outcomes only transfer within one (object, task, configuration) — paper 5.4.
"""

from __future__ import annotations

from imrisk.schemas.errors import ConfigError

from .task import DEFAULT_TASK, TaskSpec

__all__ = ["CONFIG_KEY", "TASKS", "task_for"]

CONFIG_KEY = "panda-pybullet-v1"
TASKS: dict[tuple[str, str], TaskSpec] = {(DEFAULT_TASK.object_key, DEFAULT_TASK.task_key): DEFAULT_TASK}


def task_for(object_key: str, task_key: str) -> TaskSpec:
    try:
        return TASKS[(object_key, task_key)]
    except KeyError:
        raise ConfigError(f"no simulated task; known: {sorted(TASKS)}", reason="unknown_task",
                          field="object_key/task_key", value=f"{object_key}/{task_key}") from None
