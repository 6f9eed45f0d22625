"""A detection-only ROS 2 bag, as the field has them: sim-time stamps (1970), exactly-zero
variance on z/roll/pitch, no outcomes. Ingested over real zenoh into a real recorder and a
prequential predictor with --hold-timeout, every detection gets a Prediction; the
hold decisions are in the log, so a replay reproduces them; the ros-export spans the
bag's own duration; lag_ms is pipeline lag, not the 57 years between sim and wall time."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer

from imrisk.consumers.core.predictor import HOLD_TIMEOUT, PredictorCore
from imrisk.consumers.services.predictor_service import PredictorService
from imrisk.consumers.services.recorder import Recorder
from imrisk.schemas import Prediction, ros
from imrisk.schemas.testing import wait_until
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.transport.history import fetch_history

pytestmark = [pytest.mark.integration, pytest.mark.slow]

M, N = "m-amcl", 135
T0_SIM = 1234 * 10**9 + 500_000_000  # sim time: 20 minutes after the Unix epoch
DT = 100_000_000  # 10 Hz


def _write_bag(path):
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef(ros.POSE_COV_STAMPED, ros.msgdef(ros.POSE_COV_STAMPED))
        for k in range(N):
            st = T0_SIM + k * DT
            var = [(1 + k % 4) * 1e-3, (1 + k % 3) * 2e-3, 0.0, 0.0, 0.0, (1 + k % 5) * 1e-3]  # 2-D amcl
            w.write_message("/amcl_pose", schema, {
                "header": {"stamp": {"sec": st // 10**9, "nanosec": st % 10**9}, "frame_id": "map"},
                "pose": {"pose": {"position": {"x": 0.1 * k, "y": 0.0, "z": 0.0},
                                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                         "covariance": [var[i] if i == j else 0.0 for i in range(6) for j in range(6)]}},
                log_time=st, publish_time=st)
        w.finish()
    return path


def test_detection_only_bag_gets_every_prediction_and_exports_on_its_own_timeline(tmp_path, endpoint):
    bag = _write_bag(tmp_path / "amcl.mcap")
    store = tmp_path / "store"
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="recorder") as bus:
        rec = Recorder(bus, store, flush_ms=50).start()
        pred = PredictorService(bus, mission_id=M, hold_timeout_s=1.0, hold_alert_s=0.5).start()
        try:
            r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "ingest", "--bag", str(bag), "--topic",
                                "/amcl_pose", "--mission", M, "--connect", endpoint], capture_output=True, text=True,
                               timeout=120)
            assert r.returncode == 0, r.stdout + r.stderr
            assert wait_until(lambda: rec.stats().get("intake.in.prediction", 0) == N, 60), (pred.counters(),
                                                                                            rec.stats())
            assert pred.core.holds() == []
            lag_ms = pred.counters()["lag_ms"]
            assert 0 <= lag_ms < 60_000, lag_ms  # pipeline lag; sim vs wall time would be ~5.7e13 ms
            rec.flush()
            history = {k: fetch_history(bus, M, k) for k in ("detection", "prediction", "alert")}
        finally:
            pred.close(final_metrics=False)
            rec.close()
    dets, preds = history["detection"], history["prediction"]
    assert len(dets) == N and sorted(p.interaction_id for p in preds) == list(range(1, N + 1))
    assert all(d.sensor_t_ns == T0_SIM + (d.interaction_id - 1) * DT for d in dets)
    assert all(d.t_ns > 1_700_000_000 * 10**9 for d in dets)  # t_ns is the wall time of publication
    assert all(d.sigma[2:5] == (0.0, 0.0, 0.0) for d in dets)
    decisions = [a for a in history["alert"] if a.alert_kind == HOLD_TIMEOUT]
    assert decisions and all(p.model_version == 0 for p in preds)
    # a replay of the log with its hold decisions reproduces every prediction
    fresh = PredictorCore()
    replayed = [e for ev in dets + decisions for e in fresh.on_event(ev, replaying=True) if isinstance(e, Prediction)]
    assert {(p.interaction_id, p.status, p.model_version) for p in replayed} == \
        {(p.interaction_id, p.status, p.model_version) for p in preds}

    out = tmp_path / "amcl.ros2.mcap"
    r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "ros-export", "--store", str(store), "--mission", M,
                        "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    with open(out, "rb") as f:
        msgs = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    by_topic: dict[str, list] = {}
    for _, ch, m, msg in msgs:
        by_topic.setdefault(ch.topic, []).append((m.log_time, msg))
    det_times = [t for t, _ in by_topic["/imrisk/detection"]]
    assert det_times == [T0_SIM + k * DT for k in range(N)]  # the bag's own clock and duration
    delay = {p.interaction_id: p.t_ns - next(d.t_ns for d in dets if d.seq == p.detection_seq) for p in preds}
    bag_span = (N - 1) * DT
    span = max(m.log_time for *_, m, _ in msgs) - min(m.log_time for *_, m, _ in msgs)
    assert bag_span <= span <= bag_span + max(delay.values())
    for t, msg in by_topic["/imrisk/prediction_diagnostics"]:
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert msg.header.frame_id == "map" and T0_SIM <= stamp <= t  # stamped like its detection, logged after
    assert len(by_topic["/imrisk/prediction_diagnostics"]) == len(by_topic["/imrisk/prediction"]) == N
