"""The live bridge against a second zenoh session that plays the ROS 2 side exactly as
rmw_zenoh does: topic key, liveliness tokens, 33-byte attachment, CDR payload."""

from __future__ import annotations

from imrisk.schemas.testing import wait_until
import struct
import time

import pytest
from mcap_ros2._dynamic import generate_dynamic
from zenoh.ext import Int64, z_serialize

from imrisk.consumers.services import ros_bridge as rb
from imrisk.schemas import ros
from imrisk.schemas import Prediction, SchemaError
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.testing import loopback_endpoint

POSE_KEY = ("0/object_pose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/"
            "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e")
PRED_KEY = ("0/imrisk/prediction/std_msgs::msg::dds_::Float64MultiArray_/"
            "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f")


def _wait(pred, timeout=10.0):
    return wait_until(pred, timeout)


def _pose_cdr(k: int) -> bytes:
    var = [1e-4, 4e-4, 0.0, 9e-4, 1e-4, 0.0]
    cov = tuple(var[i] if i == j else 0.0 for i in range(6) for j in range(6))
    return ros.encode_pose_cov(ros.PoseCovMsg(1_765_000_000 * 10**9 + k, "rov_base", (0.6, 0.05, 0.02),
                                              (0.0, 1.0, 0.0, 0.0), cov))


def test_keys_match_rmw_zenoh():
    assert rb.topic_key(0, "/object_pose", ros.POSE_COV_STAMPED) == POSE_KEY
    assert rb.topic_key(0, "/imrisk/prediction", ros.FLOAT64_MULTI_ARRAY) == PRED_KEY
    assert rb.topic_key(7, "/a/b", ros.BOOL).startswith("7/a/b/std_msgs::msg::dds_::Bool_/RIHS01_")
    key = rb.liveliness_key(0, "abc123", 0, 2, "MP", "imrisk_bridge", topic="/imrisk/prediction",
                            type_name=ros.FLOAT64_MULTI_ARRAY)
    assert key == ("@ros2_lv/0/abc123/0/2/MP/%/%/imrisk_bridge/%imrisk%prediction/"
                   "std_msgs::msg::dds_::Float64MultiArray_/" + PRED_KEY.rsplit("/", 1)[1] + "/:2:,10:,:,:,,")
    assert rb.liveliness_key(3, "abc", 0, 0, "NN", "n", namespace="/ns/sub") == "@ros2_lv/3/abc/0/0/NN/%/%ns%sub/n"
    with pytest.raises(SchemaError) as e:
        rb.topic_key(0, "object_pose", ros.POSE_COV_STAMPED)
    assert e.value.value == "object_pose"
    with pytest.raises(SchemaError):
        rb.topic_key(300, "/x", ros.BOOL)


def test_attachment_is_zenoh_ext_serialisation_of_i64_i64_bytes():
    gid = bytes(range(16))
    ours = rb.encode_attachment(7, 1_765_000_000_123_456_789, gid)
    assert len(ours) == 33 and ours[16] == 16
    assert ours == z_serialize((Int64(7), Int64(1_765_000_000_123_456_789), gid)).to_bytes()
    assert rb.decode_attachment(ours) == rb.Attachment(7, 1_765_000_000_123_456_789, gid)
    for bad in (b"", ours[:32], ours[:16] + b"\x0f" + ours[17:]):
        with pytest.raises(SchemaError) as e:
            rb.decode_attachment(bad)
        assert e.value.reason == "bad_attachment" and e.value.field == "attachment"


class RosSide:
    """A second zenoh session doing what an rmw_zenoh node does (no ROS here)."""

    def __init__(self, endpoint: str):
        self.bus = Bus.open(BusConfig(connect=(endpoint,)), component="ros-side")
        s = self.bus.session
        self.zid = str(s.zid())
        self.tokens: set[str] = set()
        self.samples: list[tuple[bytes, bytes | None]] = []
        self.bus.declare(s.liveliness().declare_subscriber("@ros2_lv/0/**", self._on_token, history=True))
        self.bus.declare(s.declare_subscriber(PRED_KEY, self._on_sample))
        key = rb.liveliness_key(0, self.zid, 0, 1, "MP", "pose_estimator", topic="/object_pose",
                                type_name=ros.POSE_COV_STAMPED)
        self.gid = rb.gid_of(key)
        self.bus.declare(s.liveliness().declare_token(key))
        self.pub = self.bus.declare(s.declare_publisher(POSE_KEY))
        self.seq = 0

    def _on_token(self, sample):
        k = str(sample.key_expr)
        (self.tokens.add if str(sample.kind) == "SampleKind.PUT" or "PUT" in str(sample.kind) else self.tokens.discard)(k)

    def _on_sample(self, sample):
        att = sample.attachment
        self.samples.append((sample.payload.to_bytes(), None if att is None else att.to_bytes()))

    def publish(self, payload: bytes, with_attachment: bool = True):
        self.seq += 1
        if with_attachment:
            self.pub.put(payload, attachment=rb.encode_attachment(self.seq, time.time_ns(), self.gid))
        else:
            self.pub.put(payload)


def test_bridge_against_an_rmw_zenoh_style_peer():
    ep = loopback_endpoint()
    imrisk_bus = Bus.open(BusConfig(listen=(ep,)), component="bridge")
    detections = []
    imrisk_bus.subscribe("imrisk/m-ros/detection/*", lambda ev, key: detections.append(ev))
    bridge = rb.RosBridge(imrisk_bus, mission_id="m-ros", pose_topic="/object_pose", source="ros-bridge-1",
                          clock=lambda: 1_765_000_000_000_000_042).start()
    side = RosSide(ep)
    try:
        zid = str(imrisk_bus.session.zid())
        want = {f"@ros2_lv/0/{zid}/0/0/NN/%/%/imrisk_bridge",
                f"@ros2_lv/0/{zid}/0/1/MS/%/%/imrisk_bridge/%object_pose/"
                f"geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/{POSE_KEY.rsplit('/', 1)[1]}/:2:,10:,:,:,,",
                f"@ros2_lv/0/{zid}/0/2/MP/%/%/imrisk_bridge/%imrisk%prediction/"
                f"std_msgs::msg::dds_::Float64MultiArray_/{PRED_KEY.rsplit('/', 1)[1]}/:2:,10:,:,:,,"}
        assert _wait(lambda: want <= side.tokens), side.tokens
        assert _wait(lambda: side.pub.matching_status.matching)

        side.publish(_pose_cdr(0), with_attachment=False)       # rmw_zenoh would drop it
        side.publish(_pose_cdr(1))
        side.publish(_pose_cdr(2)[:50])                          # truncated
        side.publish(_pose_cdr(3))
        assert _wait(lambda: len(detections) == 2 and sum(bridge.snapshot().values()) >= 4), bridge.snapshot()
        c = bridge.snapshot()
        assert c["ros.rejected.missing_attachment"] == 1 and c["ros.rejected.truncated"] == 1
        assert c["ros.accepted"] == 2
        d1, d2 = detections
        assert (d1.interaction_id, d2.interaction_id) == (1, 2) and d1.sensor_t_ns == 1_765_000_000 * 10**9 + 1
        assert d1.sigma[2] == 0.0 and d1.sigma[0] == pytest.approx(1e-2) and d1.source == "ros-bridge-1"

        # the predictor (here: a test publisher on the imrisk bus) answers interaction 2
        pred = Prediction(mission_id="m-ros", interaction_id=2, detection_source="ros-bridge-1",
                          detection_seq=d2.seq, model_key=d2.model_key, model_version=40, status="ok",
                          p_success=0.8, p_failure=0.2, expected_cost=20.0, recommendation="proceed")
        other = Prediction(mission_id="m-ros", interaction_id=9, detection_source="perception-1",
                           detection_seq=1, model_key=d2.model_key, model_version=40, status="untrained")
        ppub = imrisk_bus.publisher("m-ros", "prediction", "predictor-1")
        assert _wait(lambda: ppub._pub.matching_status.matching)
        ppub.put(other)  # not a detection of the bridge: not sent to ROS
        ppub.put(pred)
        assert _wait(lambda: len(side.samples) == 1)
        time.sleep(0.2)
        assert len(side.samples) == 1
        payload, att = side.samples[0]
        a = rb.decode_attachment(att)
        assert a.sequence_number == 1 and a.source_timestamp_ns == 1_765_000_000_000_000_042
        assert a.source_gid == bridge.entities[2].gid
        assert struct.unpack_from("<qq", att) == (1, 1_765_000_000_000_000_042)
        msg = generate_dynamic(ros.FLOAT64_MULTI_ARRAY, ros.msgdef(ros.FLOAT64_MULTI_ARRAY))[ros.FLOAT64_MULTI_ARRAY](payload)
        values = dict(zip(ros.PREDICTION_LAYOUT, msg.data))
        assert values["p_success"] == 0.8 and values["p_failure"] == 0.2 and values["expected_cost"] == 20.0
        assert values["recommendation"] == 0.0 and values["interaction_id"] == 2.0 and values["model_version"] == 40.0
        assert payload[:4] == b"\x00\x01\x00\x00"

        bridge.close()  # tokens go away: the node leaves the ROS graph
        assert _wait(lambda: not any(t.startswith(f"@ros2_lv/0/{zid}/") for t in side.tokens)), side.tokens
    finally:
        side.bus.close()
        bridge.close()
        imrisk_bus.close()


ODOM_KEY = "0/odometry/filtered/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"


def test_bridge_takes_odometry_and_answers_with_a_stamped_diagnostic_array():
    """nav_msgs/msg/Odometry in (an EKF's output, sim-time stamp); the prediction goes back as a
    DiagnosticArray whose header is the stamp and frame of the pose it answers."""
    ep = loopback_endpoint()
    imrisk_bus = Bus.open(BusConfig(listen=(ep,)), component="bridge")
    detections, diags = [], []
    imrisk_bus.subscribe("imrisk/m-odo/detection/*", lambda ev, key: detections.append(ev))
    bridge = rb.RosBridge(imrisk_bus, mission_id="m-odo", pose_topic="/odometry/filtered", source="ros-bridge-2",
                          pose_type=ros.ODOMETRY).start()
    assert bridge.pose_key == ODOM_KEY
    side = Bus.open(BusConfig(connect=(ep,)), component="ros-side")
    try:
        diag_key = rb.topic_key(0, "/imrisk/prediction_diagnostics", ros.DIAGNOSTIC_ARRAY)
        side.declare(side.session.declare_subscriber(diag_key, lambda smp: diags.append(
            (smp.payload.to_bytes(), smp.attachment.to_bytes()))))
        pub = side.declare(side.session.declare_publisher(ODOM_KEY))
        assert _wait(lambda: pub.matching_status.matching)
        cov = [0.0] * 36
        cov[0], cov[7], cov[35] = 0.01, 0.04, 0.0025  # planar EKF: z, roll, pitch variance exactly 0
        odom = {"header": {"stamp": {"sec": 42, "nanosec": 7}, "frame_id": "odom"}, "child_frame_id": "base_link",
                "pose": {"pose": {"position": {"x": 1.0, "y": 2.0, "z": 0.0},
                                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}, "covariance": cov},
                "twist": {"twist": {"linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                                    "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}, "covariance": [0.0] * 36}}
        pub.put(ros.encode_cdr(ros.ODOMETRY, odom), attachment=rb.encode_attachment(1, time.time_ns(), b"g" * 16))
        assert _wait(lambda: len(detections) == 1), bridge.snapshot()
        (d,) = detections
        assert d.sigma == (0.1, 0.2, 0.0, 0.0, 0.0, 0.05) and d.sensor_t_ns == 42 * 10**9 + 7 and d.frame_id == "odom"
        assert d.t_ns > d.sensor_t_ns  # publication wall time, not the sim-time stamp
        ppub = imrisk_bus.publisher("m-odo", "prediction", "predictor-1")
        assert _wait(lambda: ppub._pub.matching_status.matching)
        ppub.put(Prediction(mission_id="m-odo", interaction_id=1, detection_source="ros-bridge-2",
                            detection_seq=d.seq, model_key=d.model_key, model_version=0, status="untrained",
                            recommendation="re-observe", reason="no outcome learned yet"))
        assert _wait(lambda: len(diags) == 1)
        payload, att = diags[0]
        msg = generate_dynamic(ros.DIAGNOSTIC_ARRAY, ros.msgdef(ros.DIAGNOSTIC_ARRAY))[ros.DIAGNOSTIC_ARRAY](payload)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (42, 7, "odom")
        assert msg.status[0].level == 1 and msg.status[0].message.startswith("re-observe: no outcome")
        assert rb.decode_attachment(att).source_gid == bridge.entities[3].gid
    finally:
        side.close()
        bridge.close()
        imrisk_bus.close()


def _main(argv):
    import argparse

    from imrisk.ops import cmd_ros_bridge
    from imrisk.schemas import ImriskError
    p = argparse.ArgumentParser(prog="imrisk ros-bridge")
    cmd_ros_bridge.add_arguments(p)
    try:
        return cmd_ros_bridge.run(p.parse_args(argv))
    except SystemExit as e:
        return int(e.code)
    except ImriskError:
        return 2


@pytest.mark.parametrize("argv", [
    ["--pose-topic", "/p"],                                        # no mission
    ["--mission", "m", "--pose-topic", "/p", "--domain", "999"],
    ["--mission", "m", "--pose-topic", "object_pose", "--duration-s", "0.1"],
    ["--mission", "m/x", "--pose-topic", "/p", "--duration-s", "0.1"],
    ["--mission", "m", "--pose-topic", "/p", "--connect", "nonsense", "--duration-s", "0.1"],
])
def test_cli_bad_args_exit_2(argv):
    assert _main(argv) == 2


def test_cli_runs_for_a_duration_and_prints_counters(capsys):
    assert _main(["--mission", "m-cli", "--pose-topic", "/object_pose", "--listen", loopback_endpoint(),
                  "--duration-s", "0.2", "--predictor"]) == 0
    assert capsys.readouterr().out.strip().startswith("{")
