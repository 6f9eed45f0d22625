"""Test helpers shipped with the package: example events and a free loopback port.

For tests and examples only; nothing in the product imports this module.
"""

from __future__ import annotations

import socket

from .vocabulary import PAPER_XI0_POSE
from .events import Alert, DeadLetter, Detection, Gap, Metrics, Outcome, Plan, Pose, Prediction, Trajectory, Twin

XI0 = Pose(*PAPER_XI0_POSE)  # the paper's ξ₀ (roll 0, pitch −π, yaw 0)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def example_events(mission_id: str = "m-test", interaction_id: int = 1) -> dict[str, object]:
    """One valid event of every kind (envelope source/seq left for the publisher)."""
    env = dict(mission_id=mission_id, interaction_id=interaction_id, source="example-1", seq=1)
    return {
        "detection": Detection(**env, object_key="pump-part", task_key="pick-place", config_key="panda-sim",
                               estimated_pose=XI0, sigma=(0.01, 0.02, 0.005, 0.03, 0.04, 0.0),
                               covariance=tuple(float(i == j) * 1e-4 for i in range(6) for j in range(6)),
                               n_candidates=0, perception="sampled"),
        "prediction": Prediction(**env, detection_source="perception-1", detection_seq=1,
                                 model_key="pump-part/pick-place/panda-sim", model_version=10, status="ok",
                                 p_success=0.7, p_failure=0.3, ood_score=0.5, ood_flag=False,
                                 expected_cost=3.0, recommendation="proceed", reason="p_failure 0.30 < 0.40"),
        "outcome": Outcome(**env, success=True, failure_mode="none", fa_distance_m=0.01,
                           end_pose=Pose(0.8, 0.05, 0.02, 0, 1, 0, 0), desired_pose=Pose(0.8, 0.05, 0.02, 0, 1, 0, 0),
                           true_start_pose=XI0, sim_steps=1450, worker="sim-1"),
        "trajectory": Trajectory(**env, t_s=(0.0, 0.033), q_rad=((0.0,) * 9, (0.1,) * 9),
                                 object_pose=((0.6, 0.05, 0.02, 0, 1, 0, 0),) * 2),
        "metrics": Metrics(mission_id=mission_id, source="example-1", seq=1, model_key="pump-part/pick-place/panda-sim", n_outcomes=10,
                           n_predicted=9, accuracy=0.6, brier=0.2, log_loss=0.6, ece=0.1,
                           cm_ff=1, cm_fs=2, cm_sf=1, cm_ss=5),
        "alert": Alert(mission_id=mission_id, source="example-1", seq=1, model_key="pump-part/pick-place/panda-sim", alert_kind="drift",
                       message="error rate rose", value=0.4),
        "deadletter": DeadLetter(mission_id=mission_id, source="example-1", seq=1, key_expr="imrisk/m/detection/x", reason="not_arrow",
                                 field_name="payload", value="b'xx'", message="not arrow", payload=b"xx"),
        "gap": Gap(mission_id=mission_id, source="example-1", seq=1, observed_source="perception-1", observed_kind="detection",
                   expected_seq=3, received_seq=5),
        "twin": Twin(**env, detection_source="perception-1", detection_seq=1, model_key="pump-part/pick-place/panda-sim",
                     status="ok", n_sims=32, n_success=25, seed=12345, sim_s=3.9, worker="sim-1"),
        # ids 1..1000 from any source: the other examples stay within it whatever their source
        "plan": Plan(mission_id=mission_id, source="example-1", seq=1, interactions=1000, detection_sources=""),
    }


def wait_until(pred, timeout: float = 10.0, poll_s: float = 0.02) -> bool:
    """Poll `pred` until it is true or `timeout` seconds pass; returns its last value."""
    import time
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())
