"""f_a (eq. 5-6), ξ₀ and ⁰T_d (section 3.2)."""

import math

import numpy as np
from scipy.spatial.transform import Rotation

from imrisk.producers.task import (
    DEFAULT_TASK,
    FLANGE_PART,
    T_0D,
    XI0,
    TaskSpec,
    accept,
    compose,
    desired_pose,
    fa_distance,
    inverse,
    pose_from_xyzrpy,
    relative,
    tilt_from_upright_rad,
)


def _shift(pose, d):
    out = np.array(pose, dtype=float)
    out[:3] += d
    return out


def test_eq6_fa_threshold():
    d = desired_pose(XI0)
    assert accept(d, _shift(d, [0.049, 0, 0]))
    assert not accept(d, _shift(d, [0.051, 0, 0]))
    assert accept(d, _shift(d, [0.0, 0.03, 0.039]))  # 4.92 cm
    assert not accept(d, _shift(d, [0.0, 0.03, 0.041]))  # 5.08 cm


def test_eq6_rotation_penalty_10cm_per_rad():
    d = desired_pose(XI0)

    def turned(theta, axis=(0.3, -0.5, 0.8)):
        r = Rotation.from_rotvec(np.asarray(axis) / np.linalg.norm(axis) * theta)
        return compose(d, np.concatenate([[0, 0, 0], r.as_quat()]))

    assert math.isclose(fa_distance(d, turned(0.3)), 0.03, rel_tol=1e-9)
    assert accept(d, turned(0.49)) and not accept(d, turned(0.51))
    combined = _shift(turned(0.39), [0.03, 0, 0])
    assert accept(d, combined)  # sqrt(3^2 + 3.9^2) = 4.92 cm
    assert not accept(d, _shift(turned(0.41), [0.03, 0, 0]))  # 5.08 cm


def test_fa_threshold_and_penalty_are_configurable():
    spec = TaskSpec(threshold_m=0.02, rot_penalty_m_per_rad=0.0)
    d = spec.desired_from(spec.start_pose)
    r = compose(d, np.concatenate([[0, 0, 0], Rotation.from_euler("z", 1.0).as_quat()]))
    assert spec.accept(d, r)  # no rotation penalty
    assert not spec.accept(d, _shift(d, [0.021, 0, 0]))


def test_xi0_rests_upright_on_the_ground():
    assert math.isclose(XI0[2], FLANGE_PART.z_rest_m)
    assert abs(XI0[2] - 0.02) < 0.002  # the paper's 0.02 m
    assert tilt_from_upright_rad(XI0) < 1e-9  # pitch -pi: part z points down
    np.testing.assert_allclose(XI0[:2], [0.6, 0.05])


def test_eq6_desired_is_20cm_along_own_x_and_90deg_about_own_z():
    d = desired_pose(XI0, T_0D)
    rel = relative(XI0, d)
    np.testing.assert_allclose(rel[:3], [0.2, 0, 0], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(rel[3:]).as_rotvec(), [0, 0, math.pi / 2], atol=1e-12)
    # own x of XI0 is world -x: the part moves 20 cm towards the robot and stays upright
    np.testing.assert_allclose(d[:3], [0.4, 0.05, XI0[2]], atol=1e-12)
    assert tilt_from_upright_rad(d) < 1e-9
    np.testing.assert_allclose(Rotation.from_quat(d[3:]).apply([1, 0, 0]), [0, 1, 0], atol=1e-12)


def test_pose_algebra():
    a = pose_from_xyzrpy([0.1, -0.2, 0.3, 0.4, -0.5, 0.6])
    b = pose_from_xyzrpy([-0.3, 0.2, 0.1, -0.2, 0.3, 1.5])
    np.testing.assert_allclose(compose(a, relative(a, b)), b, atol=1e-12)
    np.testing.assert_allclose(compose(a, inverse(a))[:3], 0, atol=1e-12)
    assert DEFAULT_TASK.threshold_m == 0.05 and DEFAULT_TASK.rot_penalty_m_per_rad == 0.10
