"""The pick-and-place task of the paper (section 3.2, eq. 5-6) as pure math.

Poses
-----
A pose is a numpy float array ``[x, y, z, qx, qy, qz, qw]`` in the world frame:
position in metres, orientation a unit quaternion in scipy's scalar-last (xyzw)
order.  ``pose_from_xyzrpy`` turns the paper's 6-vectors ``[x, y, z, roll, pitch,
yaw]`` into poses with ``Rotation.from_euler("xyz", [roll, pitch, yaw])``: lower-case
``"xyz"`` is scipy's *extrinsic* convention (rotate about the fixed world x, then y,
then z), i.e. ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.

The part and its frame
----------------------
The stand-in for the paper's cast brass pump part (Fig. 3) is described by
:class:`FlangePart` (the geometry lives here, next to the task that is defined on it,
so that ``z_rest`` is computed rather than guessed; ``world.py`` builds the physics
body from the same numbers).  Its *design* coordinates ``(u, v, h)`` are: ``u``
along the flange, ``v`` across it, ``h`` height above the ground when upright.

The part's **body frame** has its origin at the centre of mass (so pybullet's base
pose, which is the inertial frame, *is* the part frame) and axes
``x = +u`` (towards the flange), ``y = -v``, ``z = -h`` (pointing *down*, into the
ground, when the part stands upright).  With that choice the paper's start
orientation ``(roll, pitch, yaw) = (0, -pi, 0)`` is the physically sensible upright
rest: ``Ry(-pi)`` maps the part's z onto world -z, its x onto world -x and keeps y.
The flange therefore points to world -x (towards the robot) at the start.

``XI0`` is the paper's ξ₀ = [0.6, 0.05, 0.02, 0, -π, 0] with z replaced by
``FLANGE_PART.z_rest_m`` (the height of the centre of mass above the ground when the
part rests upright, 0.0206 m for the default geometry; the paper's 0.02 is the same
within 0.6 mm).

Desired pose (⁰T_d)
-------------------
The paper's text says: move 20 cm along the object's own x-axis and turn it 90°
about its own z-axis.  Its eq. 6 writes ⁰T_d = [0.2, 0, 0, -π, 0, 0], i.e. -π in the
*roll* slot, which would flip the part over and contradicts the text.  We implement
the TEXT: ``T_0D = [0.2, 0, 0] + Rz(+pi/2)`` in the object frame, and
``desired = start ∘ T_0D``.  Because the part's x points to world -x and its z points
down, the desired position is 20 cm towards the robot (x = 0.4 m) and the turn is
-90° about world z.

Acceptance (eq. 5-6)
--------------------
``d = sqrt(|p_d - p_end|² + (rot_penalty_m_per_rad · θ)²)`` where θ ∈ [0, π] is the
geodesic angle of ``R_d⁻¹ R_end`` (radians) and ``rot_penalty_m_per_rad = 0.10``
(the paper's 10 cm per radian).  The task succeeds iff ``d <= threshold_m`` (0.05 m).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from imrisk.schemas.vocabulary import DEFAULT_OBJECT_KEY, DEFAULT_TASK_KEY

__all__ = [
    "FLANGE_PART",
    "FlangePart",
    "T_0D",
    "TaskSpec",
    "DEFAULT_TASK",
    "XI0",
    "accept",
    "compose",
    "desired_pose",
    "fa_distance",
    "inverse",
    "pose_from_xyzrpy",
    "pose_to_matrix",
    "relative",
    "rotation_angle_rad",
    "tilt_from_upright_rad",
    "xyzrpy_from_pose",
]


# --------------------------------------------------------------------------- poses
def pose_from_xyzrpy(v6) -> np.ndarray:
    """``[x, y, z, roll, pitch, yaw]`` (m, rad, extrinsic xyz) -> pose ``[p, q_xyzw]``."""
    v = np.asarray(v6, dtype=float)
    if v.shape != (6,):
        raise ValueError(f"expected 6 values (x y z roll pitch yaw), got shape {v.shape}")
    q = Rotation.from_euler("xyz", v[3:]).as_quat()
    return np.concatenate([v[:3], q])


def xyzrpy_from_pose(pose) -> np.ndarray:
    """Inverse of :func:`pose_from_xyzrpy` (Euler angles are not unique near gimbal lock)."""
    pose = np.asarray(pose, dtype=float)
    return np.concatenate([pose[:3], Rotation.from_quat(pose[3:]).as_euler("xyz")])


def _rot(pose) -> Rotation:
    return Rotation.from_quat(np.asarray(pose, dtype=float)[3:7])


def _pose(p, r: Rotation) -> np.ndarray:
    q = r.as_quat()
    if q[3] < 0:  # canonical sign: qw >= 0 (same rotation)
        q = -q
    return np.concatenate([np.asarray(p, dtype=float), q])


def compose(a, b) -> np.ndarray:
    """``a ∘ b``: pose ``b`` expressed in frame ``a`` -> world.  p = p_a + R_a p_b, R = R_a R_b."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ra = _rot(a)
    return _pose(a[:3] + ra.apply(b[:3]), ra * _rot(b))


def inverse(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    ri = _rot(a).inv()
    return _pose(-ri.apply(a[:3]), ri)


def relative(a, b) -> np.ndarray:
    """``a⁻¹ ∘ b``: pose of frame ``b`` expressed in frame ``a``."""
    return compose(inverse(a), b)


def pose_to_matrix(pose) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    m = np.eye(4)
    m[:3, :3] = _rot(pose).as_matrix()
    m[:3, 3] = pose[:3]
    return m


def rotation_angle_rad(a, b) -> float:
    """Geodesic angle θ ∈ [0, π] between the orientations of poses ``a`` and ``b``."""
    return float((_rot(a).inv() * _rot(b)).magnitude())


def tilt_from_upright_rad(pose) -> float:
    """Angle between the part's z axis and world -z (0 = standing upright)."""
    z_axis = _rot(pose).apply([0.0, 0.0, 1.0])
    return float(math.acos(float(np.clip(-z_axis[2], -1.0, 1.0))))


# --------------------------------------------------------------------------- part
@dataclass(frozen=True)
class FlangePart:
    """Geometry of the brass pump part stand-in, in design coordinates (u, v, h), metres.

    * housing: a vertical cylinder of radius ``housing_radius_m`` and height
      ``housing_height_m`` standing on the ground, axis at ``u = v = 0``;
    * flange: a box ``u ∈ [flange_u0_m, flange_u1_m]``, ``|v| <= flange_width_m / 2``,
      ``h ∈ [0, flange_height_m]`` sticking out of the housing (it overlaps the
      cylinder by ~5 mm so the compound is one solid);
    * total length ``housing_radius_m + flange_u1_m`` = 0.135 m;
    * mass ``mass_kg`` split between the two solids in proportion to their volumes
      (uniform density, the small overlap ignored); that fixes the centre of mass.
    * the gripper grasps the flange across its width (v) at ``u = grasp_u_m`` with the
      fingertips ``grasp_tip_h_m`` above the ground.

    The grasp (configuration key ``panda-pybullet-v3``, from v2; issue 16) was chosen with
    ``imrisk bench sensitivity`` (``ops/bench/results/sensitivity.png``), which varies
    each of these over a plausible range; the paper fixes the task but not the geometry
    that decides how much estimation offset a grasp tolerates:

    * ``flange_width_m`` 4.5 cm: a thick cast flange; with the Panda opened to its 8 cm
      maximum (pymoveit2's Panda gripper, the paper's stack) it leaves 1.75 cm of
      lateral clearance per side, so a lateral offset beyond ~1.5 cm lands a finger on
      the flange (the guard stops the descent: ``missed_grasp``);
    * ``grasp_u_m`` 8.95 cm: the stock 21 mm pad's outer edge flush with the rim (10 cm)
      — "grasped by its extended flange", as far from the housing as the pad allows; an
      offset beyond ~2 cm along the flange leaves no flange between the pads;
    * ``grasp_tip_h_m`` 1.7 cm (v3; v2 had 1.5 cm): 1.8 cm of the 3.5 cm flange between
      the pads; an estimate more than ~1.6 cm too high closes the fingers above the
      flange.  v3's step-independent physics (slower fingers and descent,
      :mod:`imrisk.producers.sim`) holds a few more edge grasps than v2 (274 vs 265 of
      the 400 fidelity detections at 1.5 cm); the study's steepest plausible lever, the
      fingertip height (-12 points per cm between 1.5 and 2.5 cm), takes that back.

    What the study shows (one parameter at a time from this default, 120 interactions per
    value, seed 7): the success rate moves with the flange width (0.75 at 2.5 cm, 0.62 at
    4.5 cm, 0.57 at 5.5 cm), the pre-grasp opening (0.38 at 6 cm) and the fingertip height
    (0.66 at 0.5-1 cm, 0.50 at 2.5 cm), less with the grasp position (0.67 at 6.5 cm, 0.58
    at 9.5 cm); friction 0.3-1.0, pad width 12-30 mm, approach height 4-12 cm, descent
    0.15-0.6 s, the 5-100 N guard and 10-70 N grip move it by at most 2 points.

    Together these put the campaign near the paper's 641/1000 with every parameter
    inside its plausible range (v1 — flange 2.5 cm wide, pads at u 8.5 cm, tips 1 cm —
    tolerated ~2.5 cm on every axis and gave 782–806).  Nothing else changed: no
    outcome post-processing, f_a as in eq. 5-6.  Measured numbers: ``producers/sim.py``.
    """

    housing_radius_m: float = 0.035
    housing_height_m: float = 0.045
    flange_u0_m: float = 0.030
    flange_u1_m: float = 0.100
    flange_width_m: float = 0.045
    flange_height_m: float = 0.035
    mass_kg: float = 0.5
    lateral_friction: float = 0.8
    spinning_friction: float = 0.1
    grasp_u_m: float = 0.0895
    grasp_tip_h_m: float = 0.017

    @property
    def housing_volume_m3(self) -> float:
        return math.pi * self.housing_radius_m**2 * self.housing_height_m

    @property
    def flange_volume_m3(self) -> float:
        return (self.flange_u1_m - self.flange_u0_m) * self.flange_width_m * self.flange_height_m

    @property
    def housing_mass_kg(self) -> float:
        v1, v2 = self.housing_volume_m3, self.flange_volume_m3
        return self.mass_kg * v1 / (v1 + v2)

    @property
    def flange_mass_kg(self) -> float:
        return self.mass_kg - self.housing_mass_kg

    @property
    def com_design_m(self) -> tuple[float, float, float]:
        """Centre of mass (u, v, h)."""
        m1, m2 = self.housing_mass_kg, self.flange_mass_kg
        u = m2 * 0.5 * (self.flange_u0_m + self.flange_u1_m) / self.mass_kg
        h = (m1 * 0.5 * self.housing_height_m + m2 * 0.5 * self.flange_height_m) / self.mass_kg
        return (u, 0.0, h)

    @property
    def z_rest_m(self) -> float:
        """Height of the part frame origin (centre of mass) above the ground, upright."""
        return self.com_design_m[2]

    @property
    def length_m(self) -> float:
        return self.housing_radius_m + self.flange_u1_m

    def design_to_body(self, u: float, v: float, h: float) -> np.ndarray:
        """Design coordinates -> part body frame (origin at CoM, x=+u, y=-v, z=-h)."""
        cu, _, ch = self.com_design_m
        return np.array([u - cu, -v, -(h - ch)])

    def grasp_in_body(self, tip_to_target_m: float) -> np.ndarray:
        """Pose of the gripper's grasp-target frame in the part body frame.

        The hand's z (approach) axis is the part's z (down when upright), the finger
        axis (hand y) is the part's y, so the rotation is the identity.  The grasp
        target sits ``tip_to_target_m`` above the fingertips.
        """
        p = self.design_to_body(self.grasp_u_m, 0.0, self.grasp_tip_h_m + tip_to_target_m)
        return np.concatenate([p, [0.0, 0.0, 0.0, 1.0]])


FLANGE_PART = FlangePart()

XI0 = pose_from_xyzrpy([0.6, 0.05, FLANGE_PART.z_rest_m, 0.0, -math.pi, 0.0])
"""The paper's start pose ξ₀ with z set to the part's resting CoM height."""

T_0D = np.concatenate([[0.2, 0.0, 0.0], Rotation.from_euler("z", math.pi / 2).as_quat()])
"""⁰T_d per the paper's text: 20 cm along own x, +90° about own z (see module doc)."""


# --------------------------------------------------------------------------- task
@dataclass(frozen=True)
class TaskSpec:
    """One interaction type: object, task, start pose, relative goal and acceptance."""

    object_key: str = DEFAULT_OBJECT_KEY
    task_key: str = DEFAULT_TASK_KEY
    start_pose: np.ndarray = field(default_factory=lambda: XI0.copy())
    T_0d: np.ndarray = field(default_factory=lambda: T_0D.copy())
    threshold_m: float = 0.05
    rot_penalty_m_per_rad: float = 0.10
    part: FlangePart = FLANGE_PART

    def with_part(self, part: FlangePart) -> "TaskSpec":
        """The same task on another part geometry; the start pose keeps x, y and
        orientation and rests the new part on the ground (z = its ``z_rest_m``)."""
        start = np.array(self.start_pose, dtype=float)
        start[2] = part.z_rest_m
        return dataclasses.replace(self, part=part, start_pose=start)

    def desired_from(self, start_pose) -> np.ndarray:
        return desired_pose(start_pose, self.T_0d)

    def distance(self, desired, end) -> float:
        return fa_distance(desired, end, self.rot_penalty_m_per_rad)

    def accept(self, desired, end) -> bool:
        return accept(desired, end, self.threshold_m, self.rot_penalty_m_per_rad)


DEFAULT_TASK = TaskSpec()


def desired_pose(start_pose, T_0d=T_0D) -> np.ndarray:
    """ξ_d = ξ_start ∘ ⁰T_d (⁰T_d expressed in the object's own frame)."""
    return compose(start_pose, T_0d)


def fa_distance(desired, end, rot_penalty_m_per_rad: float = 0.10) -> float:
    """``sqrt(|p_d - p_end|² + (penalty · θ)²)`` in metres (θ geodesic, rad)."""
    desired = np.asarray(desired, dtype=float)
    end = np.asarray(end, dtype=float)
    dp = float(np.linalg.norm(desired[:3] - end[:3]))
    rot_m = rot_penalty_m_per_rad * rotation_angle_rad(desired, end)
    return math.hypot(dp, rot_m)


def accept(desired, end, threshold_m: float = 0.05, rot_penalty_m_per_rad: float = 0.10) -> bool:
    """f_a (eq. 5-6): True (S) iff :func:`fa_distance` ``<= threshold_m``."""
    return fa_distance(desired, end, rot_penalty_m_per_rad) <= threshold_m
