"""The robot *configuration* of paper 5.4 (arm, gripper, motion, physics) as one frozen value.

Outcomes learned under one configuration do not transfer to another (paper 5.4), so
each :class:`SimConfig` is registered under a configuration key in
:mod:`imrisk.producers.registry` and a Detection names the key it is for.  What belongs
to the *object and task* (the part's geometry, its friction, where on the flange it is
grasped) lives in :class:`imrisk.producers.task.FlangePart`; what belongs to the robot
and the simulator lives here.

Every number below was chosen from ``imrisk bench sensitivity``
(``ops/bench/results/sensitivity.png``); the reasons and ranges are in
``ops/bench/bench_sensitivity.py`` next to each swept parameter.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["SimConfig", "PANDA_STOCK_PAD_WIDTH_M"]

PANDA_STOCK_PAD_WIDTH_M = 0.021
"""Width of the stock Panda fingertip along the hand's x axis (pybullet_data
``franka_panda/meshes/collision/finger.obj``: x ∈ [-10.5, 10.5] mm).  The fingers close
along hand y; with the grasp frame of :meth:`FlangePart.grasp_in_body` hand x is the
part's flange axis, so this width is how much flange length the pad covers."""


@dataclass(frozen=True)
class SimConfig:
    """Robot, gripper, motion and physics settings of one configuration key.

    Physics (the *profile*: what a finer configuration changes)
        ``dt_s`` fixed time step; ``solver_iterations`` of Bullet's sequential-impulse
        solver; ``control_hz`` motor-command rate (position control with the URDF's
        effort limits); ``trajectory_hz`` recorded samples of sim time;
        ``servo_time_constant_s`` the joint servos' first-order lag (pybullet's
        ``positionGain`` is per step, so the gain is ``dt_s / servo_time_constant_s``;
        1/24 s is pybullet's stock 0.1 at 1/240 s, kept so the arm moves as in v2; the
        finger gear constraint's ERP is set the same way).  Everything else is in
        seconds or SI units too, so a finer profile changes ``dt_s`` only.
    Gripper
        ``open_width_m``: pre-grasp opening between the finger pads (the Panda hand's
        maximum is 0.08 m, what ``pymoveit2``'s Panda gripper interface opens to, as in
        the paper's setup); ``pad_width_m``: fingertip width along the flange (the
        stock collision mesh is scaled in x when it differs from
        :data:`PANDA_STOCK_PAD_WIDTH_M`); ``grip_force_n`` per finger (Franka Hand:
        70 N continuous, 140 N peak); ``finger_speed_m_s`` per finger when closing and
        opening (Franka Hand: 0.05 m/s per finger, 0.1 m/s on the width; v2 stepped the
        target and the fingers hit the part at ~1 m/s, 4 mm per physics step, so the
        contact they made depended on the step).
    Motion
        ``pre_grasp_m`` height of the pre-grasp pose above the grasp along the hand
        axis; ``descend_s`` duration of the descent from it (the approach speed is
        ``pre_grasp_m / descend_s`` on average, 1.5× that at the smoothstep's peak:
        0.2 m/s at 0.60 s; v2's 0.30 s hit a flange corner at ~0.3 m/s, 1.3 mm per
        step, and whether a pad slid off the corner or sat on it depended on the step);
        ``stop_force_n``: the descent guard — the descent (and the lowering at the
        place) stops when the robot pushes the ground or the part with more than this
        (a collision reflex: physics alone lets fingers dig in with hundreds of N).
    """

    dt_s: float = 1 / 240
    solver_iterations: int = 50
    servo_time_constant_s: float = 1 / 24
    control_hz: float = 60.0
    trajectory_hz: float = 30.0
    open_width_m: float = 0.08
    pad_width_m: float = PANDA_STOCK_PAD_WIDTH_M
    grip_force_n: float = 40.0
    finger_speed_m_s: float = 0.05
    pre_grasp_m: float = 0.08
    descend_s: float = 0.60
    stop_force_n: float = 20.0

    def __post_init__(self):
        from imrisk.schemas.errors import ConfigError
        dt_ok = isinstance(self.dt_s, (int, float)) and 1e-4 <= self.dt_s <= 1 / 30
        max_hz = 1 / self.dt_s if dt_ok else 0.0
        checks = (  # in order: the first failing field is reported
            ("dt_s", lambda: dt_ok),
            ("solver_iterations", lambda: isinstance(self.solver_iterations, int)
             and 1 <= self.solver_iterations <= 1000),
            ("servo_time_constant_s", lambda: dt_ok and 2 * self.dt_s <= self.servo_time_constant_s <= 1.0),
            ("control_hz", lambda: 1.0 <= self.control_hz <= max_hz + 1e-9),
            ("trajectory_hz", lambda: 0.0 < self.trajectory_hz <= max_hz + 1e-9),
            ("open_width_m", lambda: 0.0 < self.open_width_m <= 0.08),
            ("pad_width_m", lambda: 0.005 <= self.pad_width_m <= 0.06),
            ("grip_force_n", lambda: 0.0 < self.grip_force_n <= 140.0),
            ("finger_speed_m_s", lambda: 0.0 < self.finger_speed_m_s <= 0.5),
            ("pre_grasp_m", lambda: 0.0 < self.pre_grasp_m <= 0.3),
            ("descend_s", lambda: 0.02 <= self.descend_s <= 5.0),
            ("stop_force_n", lambda: self.stop_force_n > 0.0),
        )
        for name, ok in checks:
            try:
                good = bool(ok())
            except TypeError:
                good = False
            if not good:
                raise ConfigError("out of the simulator's range (see SimConfig)", reason="out_of_range",
                                  field=name, value=getattr(self, name))
