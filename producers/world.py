"""The pybullet scene: ground plane, a fixed-base Franka Panda and the flanged part.

Everything runs in ``pybullet.DIRECT`` mode (never GUI) on physics clients owned by
one :class:`World`; every call passes ``physicsClientId``.  A world holds two clients:

* ``cid``: the physics scene that is stepped;
* ``kin_cid``: a kinematic-only copy of the Panda (never stepped, no other bodies),
  used for iterated inverse kinematics with a forward-kinematics check.

Robot
    ``pybullet_data/franka_panda/panda.urdf`` loaded once with its base link frame at
    the world origin, ``useFixedBase=True`` (the base is never reset: pybullet resets
    the inertial frame, which sits 5 cm above the link origin).  Joints 0-6 are the
    arm, 9/10 the fingers (0 = closed, 0.04 m = open each), link 11 the grasp target
    (7 mm above the fingertips, between the finger pads).  The URDF's finger mimic
    joint is ignored by pybullet, so the fingers are coupled with a ``JOINT_GEAR``
    constraint of ratio -1 (both finger joints then move together).

Part (stand-in for the paper's cast brass pump part, Fig. 3)
    One rigid base, built with ``createMultiBody`` from two primitive collision
    shapes (design numbers in :class:`imrisk.producers.task.FlangePart`):
    a cylindrical housing r = 3.5 cm, h = 4.5 cm and a flange box
    7.0 x 4.5 x 3.5 cm (u ∈ [3, 10] cm), total length 13.5 cm, grasped across its
    4.5 cm width at the rim (pads centred at u = 8.95 cm, so the 21 mm pad's outer edge
    is flush with the rim; tips 1.5 cm above ground), mass 0.5 kg split by volume
    (0.306 kg housing, 0.194 kg flange), centre of mass 2.53 cm from the housing axis
    towards the flange and 2.06 cm above the ground (the choice: ``FlangePart``).
    ``baseInertialFramePosition`` is zero, so the base pose that pybullet reports
    and resets *is* the part frame of :mod:`imrisk.producers.task` (origin at the
    CoM, z down when upright).  Inertia: Bullet's compound-shape estimate (the
    box of the compound's AABB with the part's mass).
    Friction: the part's lateral μ = 0.8 and spinning 0.1; Bullet multiplies pair
    coefficients, so part-finger (finger μ 1.0, spinning 0.1 from the URDF) is
    μ 0.8 / spinning 0.01 and part-ground (ground μ 0.6) is μ 0.48.  Cone friction
    stays on (pybullet's default).
"""

from __future__ import annotations

import math
import os
import tempfile

import numpy as np
import pybullet as pb
import pybullet_data

from .robot_config import PANDA_STOCK_PAD_WIDTH_M
from .task import FlangePart

__all__ = ["World", "panda_urdf", "ARM_JOINTS", "FINGER_JOINTS", "GRASP_LINK", "HAND_LINK", "HOME_Q"]

ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
HAND_LINK = 8
GRASP_LINK = 11
ROBOT_LINKS = tuple(range(-1, 12))
ARM_FORCES_N_M = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
HOME_Q = (0.0, -0.2, 0.0, -2.2, 0.0, 2.0, 0.785)
FINGER_OPEN_M = 0.04
FINGER_TIP_TO_GRASP_TARGET_M = 0.007  # grasp target (link 11, 0.105 m) vs fingertip (0.112 m)
GROUND_LATERAL_FRICTION = 0.6
FAR_AWAY = (5.0, 5.0, 5.0)


STOCK_PAD_WIDTH_M = PANDA_STOCK_PAD_WIDTH_M  # finger.obj collision mesh: x in [-10.5, 10.5] mm
_URDFS: dict[float, str] = {}
_URDF_DIR: tempfile.TemporaryDirectory | None = None  # removed at interpreter exit


def panda_urdf(pad_width_m: float = STOCK_PAD_WIDTH_M) -> str:
    """Path of a Panda URDF whose finger collision meshes are ``pad_width_m`` wide (hand x).

    The stock URDF when the width is the stock 21 mm; otherwise a copy (one per width
    and process, in a temp directory) whose two finger ``<collision>`` meshes carry
    ``scale="s 1 1"`` with ``s = pad_width_m / 0.021`` and absolute mesh paths.  Only
    the collision geometry changes: masses, inertias, joints and visuals are the stock
    ones.
    """
    if abs(pad_width_m - STOCK_PAD_WIDTH_M) < 1e-9:
        return "franka_panda/panda.urdf"
    key = round(pad_width_m, 6)
    if key not in _URDFS:
        root = os.path.join(pybullet_data.getDataPath(), "franka_panda")
        with open(os.path.join(root, "panda.urdf")) as f:
            text = f.read()
        s = pad_width_m / STOCK_PAD_WIDTH_M
        finger = '<mesh filename="package://meshes/collision/finger.obj"/>'
        if text.count(finger) != 2:
            raise RuntimeError("unexpected panda.urdf: finger collision meshes not found")
        text = text.replace(finger, f'<mesh filename="package://meshes/collision/finger.obj" scale="{s:.6f} 1 1"/>')
        text = text.replace("package://meshes/", root + "/meshes/")
        global _URDF_DIR
        if _URDF_DIR is None:
            _URDF_DIR = tempfile.TemporaryDirectory(prefix="imrisk-panda-")
        path = os.path.join(_URDF_DIR.name, f"panda_pad{key * 1000:.1f}mm.urdf")
        with open(path, "w") as f:
            f.write(text)
        _URDFS[key] = path
    return _URDFS[key]


class World:
    """Owns the pybullet clients and bodies; low-level state accessors only."""

    def __init__(self, part: FlangePart, dt: float = 1 / 240, solver_iterations: int = 50,
                 pad_width_m: float = STOCK_PAD_WIDTH_M, servo_kp: float = 0.1, gear_erp: float = 0.1):
        self.part_spec = part
        self.dt = dt
        self.servo_kp = float(servo_kp)
        self.cid = pb.connect(pb.DIRECT)
        self.kin_cid = pb.connect(pb.DIRECT)
        c = self.cid
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.kin_cid)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=dt, numSolverIterations=solver_iterations,
            deterministicOverlappingPairs=1, physicsClientId=c,
        )
        self.plane = pb.loadURDF("plane.urdf", physicsClientId=c)
        pb.changeDynamics(self.plane, -1, lateralFriction=GROUND_LATERAL_FRICTION, physicsClientId=c)
        self.robot = pb.loadURDF(panda_urdf(pad_width_m), [0, 0, 0], useFixedBase=True, physicsClientId=c)
        self.kin_robot = pb.loadURDF(
            "franka_panda/panda.urdf", [0, 0, 0], useFixedBase=True, physicsClientId=self.kin_cid
        )
        gear = pb.createConstraint(
            self.robot, FINGER_JOINTS[0], self.robot, FINGER_JOINTS[1], pb.JOINT_GEAR,
            [1, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=c,
        )
        pb.changeConstraint(gear, gearRatio=-1, erp=gear_erp, maxForce=50, physicsClientId=c)
        self.part = self._make_part(part)
        # Sleeping keeps a per-body deactivation timer across resets (order dependence).
        for body in (self.robot, self.part):
            pb.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING,
                              physicsClientId=c)
        lo, hi = [], []
        for j in ARM_JOINTS:
            info = pb.getJointInfo(self.robot, j, physicsClientId=c)
            lo.append(info[8])
            hi.append(info[9])
        self.q_lower = np.array(lo)
        self.q_upper = np.array(hi)
        self._ik_lo = lo + [0.0, 0.0]
        self._ik_hi = hi + [0.04, 0.04]
        self._ik_range = [h - l for l, h in zip(self._ik_lo, self._ik_hi)]

    # ------------------------------------------------------------------ building
    DRAIN_CALLS = 8

    def _make_part(self, part: FlangePart, reuse_shapes: bool = False) -> int:
        c = self.cid
        if reuse_shapes:
            return self._create_part_body(part, *self._part_shapes)
        hx = 0.5 * (part.flange_u1_m - part.flange_u0_m)
        hy = 0.5 * part.flange_width_m
        hz = 0.5 * part.flange_height_m
        housing_c = part.design_to_body(0.0, 0.0, 0.5 * part.housing_height_m)
        flange_c = part.design_to_body(0.5 * (part.flange_u0_m + part.flange_u1_m), 0.0, hz)
        shape = pb.createCollisionShapeArray(
            shapeTypes=[pb.GEOM_CYLINDER, pb.GEOM_BOX],
            radii=[part.housing_radius_m, 0.0],
            lengths=[part.housing_height_m, 0.0],
            halfExtents=[[0, 0, 0], [hx, hy, hz]],
            collisionFramePositions=[housing_c.tolist(), flange_c.tolist()],
            physicsClientId=c,
        )
        visual = pb.createVisualShapeArray(
            shapeTypes=[pb.GEOM_CYLINDER, pb.GEOM_BOX],
            radii=[part.housing_radius_m, 0.0],
            lengths=[part.housing_height_m, 0.0],
            halfExtents=[[0, 0, 0], [hx, hy, hz]],
            visualFramePositions=[housing_c.tolist(), flange_c.tolist()],
            rgbaColors=[[0.8, 0.6, 0.2, 1], [0.8, 0.6, 0.2, 1]],
            physicsClientId=c,
        )
        self._part_shapes = (shape, visual)
        return self._create_part_body(part, shape, visual)

    def _create_part_body(self, part: FlangePart, shape: int, visual: int) -> int:
        c = self.cid
        body = pb.createMultiBody(
            baseMass=part.mass_kg, baseCollisionShapeIndex=shape, baseVisualShapeIndex=visual,
            basePosition=FAR_AWAY, baseInertialFramePosition=[0, 0, 0], physicsClientId=c,
        )
        pb.changeDynamics(
            body, -1, lateralFriction=part.lateral_friction, spinningFriction=part.spinning_friction,
            rollingFriction=0.0, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=c,
        )
        return body

    # ------------------------------------------------------------------ state
    def reset(self, q_arm, finger_m: float, part_pose) -> None:
        """Deterministic reset: drop every contact manifold, then place everything.

        Bullet keeps persistent contact manifolds (warm-start impulses, array order)
        across ``reset*`` calls.  Moving the part far away + one collision detection
        was NOT enough here (2/200 end poses moved by up to 9 mm with episode order:
        the part is a compound, its two child manifolds tie in the solver ordering).
        So the part body is removed and re-created from cached shapes, and collision
        detection runs ``DRAIN_CALLS`` times with the arm in the air to flush stale
        robot-ground pairs.  Measured: 200/200 bit-identical forward, reversed, fresh.
        """
        c = self.cid
        # Re-create the part: removing a body drops its broadphase pairs and contact
        # manifolds at once (a far-away move leaves them to Bullet's incremental pair
        # cleanup, whose progress depends on history).
        pb.removeBody(self.part, physicsClientId=c)
        self.set_arm(q_arm)
        for j in FINGER_JOINTS:
            pb.resetJointState(self.robot, j, finger_m, 0.0, physicsClientId=c)
        for _ in range(self.DRAIN_CALLS):
            pb.performCollisionDetection(physicsClientId=c)
        self.part = self._make_part(self.part_spec, reuse_shapes=True)
        part_pose = np.asarray(part_pose, dtype=float)
        pb.resetBasePositionAndOrientation(self.part, part_pose[:3], part_pose[3:], physicsClientId=c)
        pb.resetBaseVelocity(self.part, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        self.command_arm(q_arm)
        self.command_fingers(finger_m, 40.0)

    def set_arm(self, q_arm) -> None:
        for j, q in zip(ARM_JOINTS, q_arm):
            pb.resetJointState(self.robot, j, float(q), 0.0, physicsClientId=self.cid)

    def command_arm(self, q_arm) -> None:
        pb.setJointMotorControlArray(
            self.robot, ARM_JOINTS, pb.POSITION_CONTROL, targetPositions=[float(q) for q in q_arm],
            forces=ARM_FORCES_N_M, positionGains=[self.servo_kp] * 7, physicsClientId=self.cid,
        )

    def command_fingers(self, target_m: float, force_n: float) -> None:
        pb.setJointMotorControlArray(
            self.robot, FINGER_JOINTS, pb.POSITION_CONTROL, targetPositions=[target_m, target_m],
            forces=[force_n, force_n], positionGains=[self.servo_kp] * 2, physicsClientId=self.cid,
        )

    def step(self) -> None:
        pb.stepSimulation(physicsClientId=self.cid)

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of the 9 actuated joints (7 arm + 2 fingers)."""
        states = pb.getJointStates(self.robot, ARM_JOINTS + FINGER_JOINTS, physicsClientId=self.cid)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def part_pose(self) -> np.ndarray:
        p, q = pb.getBasePositionAndOrientation(self.part, physicsClientId=self.cid)
        return np.array(p + q)

    def part_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        v, w = pb.getBaseVelocity(self.part, physicsClientId=self.cid)
        return np.array(v), np.array(w)

    def grasp_frame(self) -> np.ndarray:
        s = pb.getLinkState(self.robot, GRASP_LINK, computeForwardKinematics=True, physicsClientId=self.cid)
        return np.array(s[4] + s[5])

    def finger_contact_n(self) -> tuple[float, float]:
        """Total normal force (N) between the part and the left / right finger."""
        out = []
        for link in FINGER_JOINTS:
            cps = pb.getContactPoints(self.part, self.robot, -1, link, physicsClientId=self.cid)
            out.append(float(sum(cp[9] for cp in cps)))
        return out[0], out[1]

    def robot_ground_n(self) -> float:
        cps = pb.getContactPoints(self.robot, self.plane, physicsClientId=self.cid)
        return float(sum(cp[9] for cp in cps))

    def robot_part_n(self) -> float:
        cps = pb.getContactPoints(self.robot, self.part, physicsClientId=self.cid)
        return float(sum(cp[9] for cp in cps))

    def part_ground_n(self) -> float:
        cps = pb.getContactPoints(self.part, self.plane, physicsClientId=self.cid)
        return float(sum(cp[9] for cp in cps))

    # ------------------------------------------------------------------ kinematics
    def solve_ik(self, target_pose, seed_q, rest_q=None, tol_m: float = 1e-4, tol_rad: float = 1e-3,
                 max_rounds: int = 30, null_space_rounds: int = 2) -> tuple[np.ndarray, float]:
        """Iterated IK for the grasp-target link on the kinematic copy.

        Each round starts pybullet's IK from the previous answer (set on the copy),
        then checks the result with forward kinematics; stops when the position
        error <= ``tol_m`` and the angle error <= ``tol_rad``.  Deterministic: the
        result depends only on the arguments.  With ``rest_q`` pybullet's null-space
        IK pulls the redundant DOF towards it (keeps one arm configuration) in the
        first ``null_space_rounds`` rounds; later rounds are plain IK (the null-space
        pull alone stalls at ~0.5 mm).  Returns the joint
        vector (clipped to the limits) and the final position error in metres.
        """
        k, kc = self.kin_robot, self.kin_cid
        target_pose = np.asarray(target_pose, dtype=float)
        pos, orn = target_pose[:3].tolist(), target_pose[3:].tolist()
        q = np.clip(np.asarray(seed_q, dtype=float), self.q_lower, self.q_upper)
        err = math.inf
        for rnd in range(max_rounds):
            for j, qj in zip(ARM_JOINTS, q):
                pb.resetJointState(k, j, float(qj), physicsClientId=kc)
            s = pb.getLinkState(k, GRASP_LINK, computeForwardKinematics=True, physicsClientId=kc)
            err = float(np.linalg.norm(np.array(s[4]) - target_pose[:3]))
            dq = np.array(pb.getDifferenceQuaternion(s[5], orn))
            ang = 2.0 * math.acos(min(1.0, abs(float(dq[3]))))
            if err <= tol_m and ang <= tol_rad:
                break
            if rest_q is None or rnd >= null_space_rounds:
                sol = pb.calculateInverseKinematics(
                    k, GRASP_LINK, pos, orn, maxNumIterations=50, residualThreshold=1e-6,
                    physicsClientId=kc,
                )
            else:
                sol = pb.calculateInverseKinematics(
                    k, GRASP_LINK, pos, orn, lowerLimits=self._ik_lo, upperLimits=self._ik_hi,
                    jointRanges=self._ik_range, restPoses=list(rest_q) + [0.04, 0.04],
                    maxNumIterations=50, residualThreshold=1e-6, physicsClientId=kc,
                )
            q = np.clip(np.array(sol[:7]), self.q_lower, self.q_upper)
        return q, err

    def close(self) -> None:
        for c in (self.cid, self.kin_cid):
            try:
                pb.disconnect(physicsClientId=c)
            except pb.error:
                pass
