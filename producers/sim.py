"""Headless pybullet pick-and-place of the flanged part (the paper's section 3.2).

The robot plans from the ESTIMATED start pose only; physics acts on the TRUE part.

One interaction (:meth:`Simulator.run`)
    0. reset (deterministic, see :meth:`World.reset`): part at the true pose, arm
       *teleported* to the pre-grasp pose 8 cm above the estimated grasp (the
       free-space approach is not simulated), fingers open to ``open_width_m`` (8 cm);
    1. guarded descent to the grasp pose (``descend_s`` 0.60 s); the descent stops
       when the robot pushes on the ground or the part with more than ``stop_force_n``
       (20 N) averaged over one control period (the impulse of the period / its
       length) - a collision reflex, since physics alone lets fingers dig into the
       ground with hundreds of newtons;
    2. close the fingers at ``finger_speed_m_s`` (0.05 m/s per finger, the Franka
       Hand's speed: the position target ramps every control tick; ``grip_force_n``
       40 N per finger, gear-coupled), until they stop moving (<= 0.9 s);
    3. lift 10 cm (0.35 s); **lift check**: both fingers touch the part and the
       part rose >= 5 cm, else ``missed_grasp`` (the gripper opens, the arm stays,
       the part settles, end);
    4. transport to 10 cm above the place pose ``ξ̂₀ ∘ ⁰T_d ∘ T_part_grasp``
       (0.70 s) and guarded lowering (0.35 s; stops on > 20 N part-ground or
       robot-ground force); **drop check** during both: no finger touches the part
       for 3 consecutive control ticks (≈ 50 ms) -> ``dropped``;
    5. open at the same finger speed (0.20 s), retreat 8 cm along the hand axis (0.25 s), settle: until the
       part moves < 2 mm/s and < 0.02 rad/s for 3 consecutive ticks (max 1.0 s);
    6. read the part's end pose (its base pose = part frame, CoM origin), f_a.

Failure mode: ``none`` iff f_a succeeds; else the first of ``missed_grasp``,
``dropped`` (from the checks above), ``tipped`` (end tilt > 20° from upright),
``inaccurate``.

Motion: joint targets are interpolated linearly in joint space between iterated-IK
way-points with a smoothstep time profile; position control (the URDF's effort
limits) is commanded at ``control_hz`` (60 Hz: every 4 physics steps at 1/240 s).  Paths are planned
up-front from the estimate; guarded moves freeze at the measured joint positions.

Time, not steps: every duration, rate and gain is set in seconds and converted with the
step, so that ``-fine`` (dt/2) is the same robot stepped twice as often.  pybullet's
position control is a per-step fraction (``positionGain`` kp: each step the motor aims to
remove kp of the position error, a first-order lag of dt/kp); at the stock kp 0.1 the
arm lagged 42 ms at dt 1/240 but 21 ms at 1/480, so v2's fine profile was a stiffer
robot.  The gain is now ``dt / servo_time_constant_s`` (the same 0.1 at 1/240), and so is
the finger gear constraint's ERP; the descent guard integrates the contact impulse over
the control period instead of reading the force of the last physics step.

Determinism: no randomness inside; every episode starts from a state that does not
depend on earlier episodes (contact manifolds cleared on reset), so the same inputs
give bit-identical results in any order and in any process (tested).

Settings (configuration key ``panda-pybullet-v3``, :class:`SimConfig`): dt = 1/240 s,
50 solver iterations, control at 60 Hz (every 4 steps), trajectory samples at 30 Hz,
servo time constant 1/24 s, fingers at 0.05 m/s, descent 0.6 s; the grasp geometry is
:class:`imrisk.producers.task.FlangePart`'s, chosen with ``imrisk bench sensitivity``
(``ops/bench/results/sensitivity.png``: the study re-run on v3, n = 200 per point).

Campaign (``imrisk bench campaign``: 1000 sampled interactions per seed, the detections
``imrisk mission run --seed S`` draws, in-process; ``ops/bench/results/campaign.md``):

====  =========  ============  ==================  =========================
seed  successes  GNB accuracy  FF / FS / SF / SS   failures
====  =========  ============  ==================  =========================
0     641        0.685         157 / 201 / 113 / 527  missed 337, inaccurate 14, dropped 8
1     680        0.725         115 / 204 / 69 / 605   missed 291, inaccurate 20, dropped 9
2     652        0.717         166 / 181 / 101 / 550  missed 319, inaccurate 17, dropped 12
mean  657.7      0.709         paper: 641, 0.671, 127 / 231 / 98 / 543
====  =========  ============  ==================  =========================

v2 (retired) gave 636 / 679 / 646 and 0.685 / 0.727 / 0.710 on the same detections;
``imrisk mission run --seed 0`` reproduced v2's in-process seed 0 exactly (the worker
runs the same ``Simulator.run``); not re-run for v3.

Fidelity: success/failure agreement between v3 and ``v3-fine`` (dt/2 = 1/480 s, every
other setting equal) on 400 mission detections (seed 2024; ``tests/test_sim_fidelity.py``,
``imrisk bench sim``): 397/400 = 99.25 % (issue 16's bar: 98.5 %); successes 272 vs 271.
v2 agreed on 391/400, every disagreement a coarse miss that the fine step held (265 vs
274): the fine profile was a stiffer arm (the servo gain per step, above), fingers hit
the part at ~1 m/s (4 mm per step) and the pads hit a flange corner at ~0.3 m/s, so
the contact a step found decided shallow and lateral edge grasps.  Measured step by step
(same 400, dt vs dt/2): servo in seconds 390/400 (265 vs 275); plus the guard on a
period's impulse 391, plus the gear ERP in seconds 391 (265 vs 274: the arm now tracks
alike at both steps, the edge grasps still flip); plus fingers at 0.05 m/s 393 (267 vs
266: the one-sided bias is gone); plus the 0.6 s descent 397 (274 vs 273 at tips 1.5
cm: +9 successes on v2, so the tips moved to 1.7 cm, the sensitivity study's steepest
lever, to keep the campaign at the paper's rate: 397, 272 vs 271).  Not kept: a
servo of 10 ms (kp 0.42 per step at 1/240) — 353/400, the coarse arm rings.
The three left, all on the envelope's edge:

* #68, 1.99 cm across the flange: the pad's inner edge lands 2.4 mm onto the flange's
  top corner; at dt the guard stops the descent with the pad on the corner and the
  fingers close above the flange (``missed_grasp``), at dt/2 the pad slides 3 mm further
  down past the corner before the guard, and the grasp holds;
* #159, 2.5 cm too low and 1.9 cm along the flange (the pads keep ~1 mm of flange): both
  steps grasp the sliver; the coarse one holds it, the fine one drops it in transport;
* #211, 1.8 cm too low: the descent's target is below the ground and its last control
  period is not guarded (the guard is checked at the start of each period), so both
  steps end the descent with the fingertips pressing the ground with ~115 N; at dt/2 the
  ground's friction stalls the closing fingers at 3.4 cm (``missed_grasp``), at dt they
  close.  A guard on the final period would remove this edge (not done: it changes the
  campaign, see the report of this change).

~650 steps per interaction (2.7 s sim time; v2: ~530).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from imrisk.schemas.vocabulary import SIM_FAILURE_MODES

from .task import DEFAULT_TASK, TaskSpec, compose, tilt_from_upright_rad
from .robot_config import SimConfig
from .registry import CONFIG_KEY, CONFIGS
from .world import FINGER_TIP_TO_GRASP_TARGET_M, HOME_Q, World

__all__ = ["DEFAULT_CONFIG", "FAILURE_MODES", "SimResult", "Simulator"]

DEFAULT_CONFIG = CONFIGS[CONFIG_KEY]

FAILURE_MODES = SIM_FAILURE_MODES


@dataclass(frozen=True)
class SimResult:
    """Outcome of one interaction.  Poses ``[x y z qx qy qz qw]`` (world, m)."""

    success: bool
    fa_distance_m: float
    end_pose: np.ndarray
    desired_pose: np.ndarray  # true start ∘ ⁰T_d: the goal the operator wanted
    true_start_pose: np.ndarray
    estimated_pose: np.ndarray
    failure_mode: str
    tilt_rad: float
    steps: int
    sim_time_s: float
    traj_t_s: np.ndarray  # (N,)
    traj_q_rad: np.ndarray  # (N, 9): 7 arm joints [rad] + 2 finger joints [m]
    traj_object_pose: np.ndarray  # (N, 7)


def _smoothstep(s: float) -> float:
    return s * s * (3.0 - 2.0 * s)


def _lift(pose, dz: float) -> np.ndarray:
    out = np.array(pose, dtype=float)
    out[2] += dz
    return out


class Simulator:
    """One pybullet world per instance (and per process); call :meth:`run` repeatedly."""

    LIFT_M = 0.10
    RETREAT_M = 0.08
    CLOSE_MAX_S = 0.90
    LIFT_S = 0.35
    TRANSPORT_S = 0.70
    LOWER_S = 0.35
    OPEN_S = 0.20
    RETREAT_S = 0.25
    SETTLE_MAX_S = 1.0
    TIPPED_RAD = math.radians(20.0)

    def __init__(self, task: TaskSpec = DEFAULT_TASK, config: SimConfig = DEFAULT_CONFIG, **overrides):
        """``overrides`` replace fields of ``config`` (e.g. ``Simulator(dt_s=1/480)``)."""
        if overrides:
            config = dataclasses.replace(config, **overrides)
        self.task = task
        self.config = config
        self.dt = config.dt_s
        self.control_every = max(1, int(round(1.0 / (config.control_hz * self.dt))))
        self.stop_force_n = config.stop_force_n
        self.grip_force_n = config.grip_force_n
        self.finger_open_m = 0.5 * config.open_width_m
        self.record_every = max(1, int(math.floor(1.0 / (config.trajectory_hz * self.dt) + 1e-9)))
        kp = self.dt / config.servo_time_constant_s  # per-step gain of the same lag in seconds
        self.world = World(task.part, dt=self.dt, solver_iterations=config.solver_iterations,
                           pad_width_m=config.pad_width_m, servo_kp=kp, gear_erp=kp)
        self.T_part_grasp = task.part.grasp_in_body(FINGER_TIP_TO_GRASP_TARGET_M)
        self._nominal = self._nominal_plan()

    def close(self) -> None:
        self.world.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ plumbing
    def _step(self) -> None:
        self.world.step()
        self._steps += 1
        if self._steps % self.record_every == 0:
            self._record()

    def _record(self) -> None:
        q, _ = self.world.joint_state()
        self._t.append(self._steps * self.dt)
        self._q.append(q)
        self._obj.append(self.world.part_pose())

    def _move(self, q_to, duration_s: float, guard=None, watch=None) -> bool:
        """Interpolate the arm to ``q_to``; return False if the guard stopped it.

        ``guard()`` reads contact forces (N, a tuple) after every physics step; the move
        stops at a control tick when any of them, averaged over the control period just
        past (the impulse a force sensor integrates over one reflex cycle, divided by the
        period), exceeds ``stop_force_n``.
        """
        w = self.world
        q_from = w.joint_state()[0][:7]
        q_to = np.asarray(q_to, dtype=float)
        n = max(1, int(round(duration_s / self.dt)))
        ce = self.control_every
        impulse = None
        for i in range(n):
            if i % ce == 0:
                if impulse is not None and max(impulse) / ce > self.stop_force_n:
                    w.command_arm(w.joint_state()[0][:7])
                    for _ in range(ce):
                        self._step()
                    return False
                impulse = None
                if watch is not None and i > 0 and watch():
                    return True
                s = _smoothstep(min(1.0, (i + ce) / n))
                w.command_arm(q_from + s * (q_to - q_from))
            self._step()
            if guard is not None:
                f = guard()
                impulse = f if impulse is None else tuple(a + b for a, b in zip(impulse, f))
        return True

    def _fingers(self, target_m: float, max_s: float, stop_when_stalled: bool = False) -> None:
        """Move both fingers towards ``target_m`` at ``finger_speed_m_s`` (the finger
        target ramps at every control tick; position control with ``grip_force_n``), for
        at most ``max_s``; with ``stop_when_stalled`` end once both fingers stopped
        (blocked by the part, or closed) — checked from 0.05 s on."""
        w = self.world
        x0 = float(w.joint_state()[0][7:].mean())
        ce, v = self.control_every, self.config.finger_speed_m_s
        n, n_min = int(round(max_s / self.dt)), int(round(0.05 / self.dt))
        for i in range(n):
            if i % ce == 0:
                if stop_when_stalled and i >= n_min and float(np.abs(w.joint_state()[1][7:]).max()) < 1e-3:
                    return
                reach = v * (i + ce) * self.dt
                w.command_fingers(x0 + float(np.clip(target_m - x0, -reach, reach)), self.grip_force_n)
            self._step()

    def _wait(self, max_s: float, done, min_s: float = 0.0) -> None:
        n = int(round(max_s / self.dt))
        n_min = int(round(min_s / self.dt))
        for i in range(n):
            if i % self.control_every == 0 and i >= n_min and i > 0 and done():
                return
            self._step()

    # ------------------------------------------------------------------ the task
    def _waypoints(self, estimated_pose) -> dict[str, np.ndarray]:
        grasp = compose(estimated_pose, self.T_part_grasp)
        place = compose(compose(estimated_pose, self.task.T_0d), self.T_part_grasp)
        return dict(
            pre=compose(grasp, [0, 0, -self.config.pre_grasp_m, 0, 0, 0, 1]),
            grasp=grasp,
            lift=_lift(grasp, self.LIFT_M),
            above=_lift(place, self.LIFT_M),
            place=place,
            retreat=compose(place, [0, 0, -self.RETREAT_M, 0, 0, 0, 1]),
        )

    def _nominal_plan(self) -> dict[str, np.ndarray]:
        """Joint way-points for a perfect estimate, chained from ``HOME_Q``."""
        q, out = np.asarray(HOME_Q, dtype=float), {}
        for name, pose in self._waypoints(self.task.start_pose).items():
            q, err = self.world.solve_ik(pose, q)
            if err > 1e-3:
                raise RuntimeError(f"nominal way-point {name!r} unreachable: IK error {err:.4f} m")
            out[name] = q
        return out

    def plan(self, estimated_pose) -> dict[str, np.ndarray]:
        """Joint way-points (7,) planned from the estimated pose only.

        Each way-point's IK is seeded with, and pulled (null space) towards, the same
        way-point of the nominal plan, so every estimate gets the same arm
        configuration family (no elbow/wrist flips between pick and place).
        """
        return {name: self.world.solve_ik(pose, self._nominal[name], rest_q=self._nominal[name])[0]
                for name, pose in self._waypoints(estimated_pose).items()}

    def run(self, estimated_pose, true_pose) -> SimResult:
        """Pick the part (truly at ``true_pose``) believed at ``estimated_pose``; place it."""
        w = self.world
        estimated_pose = np.asarray(estimated_pose, dtype=float)
        true_pose = np.asarray(true_pose, dtype=float)
        plan = self.plan(estimated_pose)
        self._steps = 0
        self._t, self._q, self._obj = [], [], []
        w.reset(plan["pre"], self.finger_open_m, true_pose)
        self._record()

        # 1. guarded descent
        self._move(plan["grasp"], self.config.descend_s,
                   guard=lambda: (w.robot_ground_n(), w.robot_part_n()))
        # 2. close
        self._fingers(0.0, self.CLOSE_MAX_S, stop_when_stalled=True)
        # 3. lift + check
        self._move(plan["lift"], self.LIFT_S)
        left, right = w.finger_contact_n()
        lifted = left > 0 and right > 0 and w.part_pose()[2] - true_pose[2] >= 0.5 * self.LIFT_M
        missed = not lifted
        dropped = False
        if lifted:
            lost = [0]

            def no_contact() -> bool:
                lft, rgt = w.finger_contact_n()
                lost[0] = lost[0] + 1 if (lft <= 0 and rgt <= 0) else 0
                return lost[0] >= 3

            # 4. transport + guarded lowering, watching for a drop
            if self._move(plan["above"], self.TRANSPORT_S, watch=no_contact) and lost[0] < 3:
                self._move(plan["place"], self.LOWER_S, watch=no_contact,
                           guard=lambda: (w.part_ground_n(), w.robot_ground_n()))
            dropped = lost[0] >= 3
        # 5. release, retreat, settle
        self._fingers(self.finger_open_m, self.OPEN_S)
        if lifted and not dropped:
            self._move(plan["retreat"], self.RETREAT_S)

        def settled() -> bool:
            v, om = w.part_velocity()
            ok = float(np.linalg.norm(v)) < 2e-3 and float(np.linalg.norm(om)) < 2e-2
            calm[0] = calm[0] + 1 if ok else 0
            return calm[0] >= 3

        calm = [0]
        self._wait(self.SETTLE_MAX_S, settled, min_s=0.05)
        if self._steps % self.record_every != 0:
            self._record()
        # 6. outcome
        end = w.part_pose()
        desired = self.task.desired_from(true_pose)
        d = self.task.distance(desired, end)
        success = d <= self.task.threshold_m
        tilt = tilt_from_upright_rad(end)
        if success:
            mode = "none"
        elif missed:
            mode = "missed_grasp"
        elif dropped:
            mode = "dropped"
        elif tilt > self.TIPPED_RAD:
            mode = "tipped"
        else:
            mode = "inaccurate"
        return SimResult(
            success=bool(success), fa_distance_m=float(d), end_pose=end, desired_pose=desired,
            true_start_pose=true_pose.copy(), estimated_pose=estimated_pose.copy(), failure_mode=mode,
            tilt_rad=tilt, steps=self._steps, sim_time_s=self._steps * self.dt,
            traj_t_s=np.array(self._t), traj_q_rad=np.array(self._q), traj_object_pose=np.array(self._obj),
        )
