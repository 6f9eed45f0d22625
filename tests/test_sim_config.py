"""The configuration registry (paper 5.4: outcomes hold per object, task and configuration)
and the grasp envelope the default grasp documents (producers/task.py, FlangePart)."""

import dataclasses

import numpy as np
import pybullet as pb
import pytest

from imrisk.producers.robot_config import PANDA_STOCK_PAD_WIDTH_M, SimConfig
from imrisk.producers.sim import Simulator
from imrisk.producers.task import DEFAULT_TASK, XI0, compose, pose_from_xyzrpy
from imrisk.producers.registry import CONFIG_KEY, CONFIGS, config_for
from imrisk.producers.world import FINGER_JOINTS
from imrisk.schemas import ros
from imrisk.schemas.errors import ConfigError


def test_default_key_is_v3_and_the_ros_side_agrees():
    assert CONFIG_KEY == "panda-pybullet-v3" and CONFIG_KEY in CONFIGS
    assert ros.DEFAULT_CONFIG_KEY == CONFIG_KEY


@pytest.mark.parametrize("key", ["panda-pybullet-v1",  # another grasp
                                 "panda-pybullet-v2"])  # step-dependent physics (servo gain per step)
def test_retired_or_unknown_key_is_a_typed_error(key):
    with pytest.raises(ConfigError) as e:
        config_for(key)  # its outcomes came from another simulator: not served
    assert e.value.field == "config_key" and e.value.value == key


@pytest.mark.parametrize("field,value", [("dt_s", 0.0), ("solver_iterations", 0), ("open_width_m", 0.09),
                                         ("pad_width_m", 0.001), ("grip_force_n", 500.0), ("stop_force_n", -1.0),
                                         ("control_hz", 1000.0)])
def test_out_of_range_setting_names_field_and_value(field, value):
    with pytest.raises(ConfigError) as e:
        dataclasses.replace(SimConfig(), **{field: value})
    assert e.value.field == field and e.value.value == value


def test_pad_width_scales_the_finger_collision_mesh_only():
    with Simulator(pad_width_m=0.030) as sim:
        w = sim.world
        for j in FINGER_JOINTS:
            (shape,) = pb.getCollisionShapeData(w.robot, j, physicsClientId=w.cid)
            assert shape[3] == pytest.approx((0.030 / PANDA_STOCK_PAD_WIDTH_M, 1.0, 1.0))
        assert pb.getDynamicsInfo(w.robot, FINGER_JOINTS[0], physicsClientId=w.cid)[0] == pytest.approx(0.1)


@pytest.fixture(scope="module")
def sim():
    with Simulator() as s:
        yield s


@pytest.mark.parametrize("axis,inside,outside", [
    (0, 0.015, 0.025),    # along the flange (+u): beyond ~2 cm no flange is left between the pads
    (1, 0.0125, 0.0225),  # across it: beyond ~1.75 cm a finger lands on the 4.5 cm flange
    (1, -0.0125, -0.0225),
    (2, -0.0125, -0.0225),  # estimate too high (part z points down): fingers close above the flange
])
def test_grasp_envelope_of_the_default_grasp(sim, axis, inside, outside):
    def run(v):
        off = np.zeros(6)
        off[axis] = v
        return sim.run(compose(XI0, pose_from_xyzrpy(off)), XI0)
    assert run(inside).success
    assert run(outside).failure_mode == "missed_grasp"


def test_estimate_too_low_is_caught_by_the_descent_guard(sim):
    r = sim.run(compose(XI0, pose_from_xyzrpy([0, 0, 0.03, 0, 0, 0])), XI0)  # 3 cm too low
    assert r.success
