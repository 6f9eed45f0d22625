"""The contract's vocabulary, each name once: feature names, enums, the paper's constants.

Everything a producer, a consumer or an integrator must agree on and that is not an event
field lives here, so that no module keeps its own copy.
"""

from __future__ import annotations

__all__ = [
    "SIGMA_NAMES", "POSE_NAMES", "FAILURE_MODES", "SIM_FAILURE_MODES", "PROTOCOLS", "RECOMMENDATIONS",
    "PERCEPTIONS", "S_EQ8", "PAPER_XI0_XYZRPY", "PAPER_XI0_POSE",
    "DEFAULT_OBJECT_KEY", "DEFAULT_TASK_KEY", "DEFAULT_CONFIG_KEY",
]

#: The model key of the simulated task (object / task / configuration), the default of
#: every command that names one; the registry (producers/registry.py) serves these.
DEFAULT_OBJECT_KEY = "brass_pump_flange_v1"
DEFAULT_TASK_KEY = "pick_place_x20cm_rz90"
DEFAULT_CONFIG_KEY = "panda-pybullet-v3"

#: σ, the six standard deviations of the pose estimate, in the order every model sees them
#: (units in the names: metres for x y z, radians for roll pitch yaw; paper eq. 2).
SIGMA_NAMES: tuple[str, ...] = ("sigma_x_m", "sigma_y_m", "sigma_z_m", "sigma_roll_rad", "sigma_pitch_rad",
                                "sigma_yaw_rad")

#: A pose: position in metres, unit quaternion in scalar-last (xyzw) order.
POSE_NAMES: tuple[str, ...] = ("x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")

#: What the simulator can tell apart (``none`` = success).
SIM_FAILURE_MODES: tuple[str, ...] = ("none", "missed_grasp", "dropped", "inaccurate", "tipped")

#: Every valid ``Outcome.failure_mode``: the simulator's, plus ``aborted`` (the operator
#: stopped the task) and ``unknown`` (the reporter could not tell why it failed).
FAILURE_MODES: tuple[str, ...] = SIM_FAILURE_MODES + ("aborted", "unknown")

#: ``prequential``: the prediction for interaction i uses exactly the outcomes before i
#: (the paper's protocol); ``live``: whatever is learned when the detection arrives.
PROTOCOLS: tuple[str, ...] = ("prequential", "live")

#: What a Prediction recommends (paper 5.3).
RECOMMENDATIONS: tuple[str, ...] = ("proceed", "re-observe", "abort")

#: Where a mission's detections come from: eq. 8-10, eq. 11 candidate sets, σ = 0.
PERCEPTIONS: tuple[str, ...] = ("sampled", "candidates", "perfect")

#: The eq.-8 scale of σ (Dataset 1): σ_k ~ |N(0, s_k)| with s = 1.5 cm (x y z) and 0.04 rad
#: (roll pitch yaw), in SIGMA_NAMES order.
S_EQ8: tuple[float, ...] = (0.015, 0.015, 0.015, 0.04, 0.04, 0.04)

#: The paper's start pose ξ₀ = [0.6, 0.05, 0.02, 0, -π, 0] (m, rad; scipy extrinsic xyz).
#: The simulator rests the part at its computed height instead of 0.02 m
#: (`imrisk.producers.task.XI0`); tests and synthetic data use the paper's numbers.
PAPER_XI0_XYZRPY: tuple[float, ...] = (0.6, 0.05, 0.02, 0.0, -3.141592653589793, 0.0)

#: ξ₀ as (x, y, z, qx, qy, qz, qw): Ry(-π) is the quaternion (0, 1, 0, 0) up to sign.
PAPER_XI0_POSE: tuple[float, ...] = (0.6, 0.05, 0.02, 0.0, 1.0, 0.0, 0.0)
