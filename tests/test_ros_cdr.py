"""ROS 2 messages without ROS: RIHS01 hashes, CDR against mcap-ros2-support, the
PoseWithCovarianceStamped → Detection mapping and its typed errors."""

from __future__ import annotations

import dataclasses
import math
import random

import pytest
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from imrisk.schemas import ros
from imrisk.schemas import SchemaError, encode

# Published by ROS 2's own generators (rosidl_generator_c *__description.c / the issue).
KNOWN_HASHES = {
    "geometry_msgs/msg/PoseWithCovarianceStamped": "26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
    "std_msgs/msg/Header": "f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    "builtin_interfaces/msg/Time": "b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
    "geometry_msgs/msg/Point": "6963084842a9b04494d6b2941d11444708d892da2f4b09843b9c43f42a7f6881",
    "std_msgs/msg/Float64MultiArray": "1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f",
    "std_msgs/msg/Bool": "feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9",
    # as a live rmw_zenoh graph names it (a topic key `…/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc9…`)
    "nav_msgs/msg/Odometry": "3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
}


def _theirs(type_name):
    text = ros.msgdef(type_name)
    return serialize_dynamic(type_name, text)[type_name], generate_dynamic(type_name, text)[type_name]


def _diag_cov(variances):
    return tuple(float(variances[i]) if i == j else 0.0 for i in range(6) for j in range(6))


def _msg(rng: random.Random, frame_len: int) -> ros.PoseCovMsg:
    a = [[rng.gauss(0, 1e-3) for _ in range(6)] for _ in range(6)]
    cov = [sum(a[i][k] * a[j][k] for k in range(6)) for i in range(6) for j in range(6)]  # A Aᵀ: symmetric
    q = [rng.gauss(0, 1) for _ in range(4)]
    n = math.sqrt(sum(x * x for x in q))
    return ros.PoseCovMsg(rng.randrange(0, 2**31) * 10**9 + rng.randrange(10**9), "f" * frame_len,
                          tuple(rng.uniform(-5, 5) for _ in range(3)), tuple(x / n for x in q), tuple(cov))


@pytest.mark.parametrize("type_name", sorted(KNOWN_HASHES))
def test_rihs01_type_hash_matches_ros(type_name):
    assert ros.type_hash(type_name) == "RIHS01_" + KNOWN_HASHES[type_name]


def test_dds_type_name_is_rmw_zenohs_key_chunk():
    assert ros.dds_type_name(ros.POSE_COV_STAMPED) == "geometry_msgs::msg::dds_::PoseWithCovarianceStamped_"


@pytest.mark.parametrize("frame_len", range(0, 9))  # every string length mod 8: all paddings
def test_cdr_bytes_identical_to_mcap_ros2(frame_len):
    enc, dec = _theirs(ros.POSE_COV_STAMPED)
    m = _msg(random.Random(frame_len), frame_len)
    theirs = enc(ros._as_ros_value(m))
    assert ros.encode_pose_cov(m) == theirs
    assert ros.encode_cdr(ros.POSE_COV_STAMPED, ros._as_ros_value(m)) == theirs
    assert ros.pose_cov_from_ros(dec(ros.encode_pose_cov(m))) == m
    assert ros.decode_pose_cov(theirs) == m


def test_prediction_array_identical_to_mcap_ros2():
    from imrisk.schemas.testing import example_events
    p = example_events()["prediction"]
    enc, dec = _theirs(ros.FLOAT64_MULTI_ARRAY)
    ours = ros.encode_prediction(p)
    assert ours == enc(ros.prediction_to_array(p))
    back = dec(ours)
    assert back.layout.dim[0].label == "imrisk_prediction_v1"
    data = dict(zip(ros.PREDICTION_LAYOUT, back.data))
    assert data["p_success"] == 0.7 and data["p_failure"] == 0.3 and data["expected_cost"] == 3.0
    assert data["recommendation"] == ros.RECOMMENDATION_CODES["proceed"]
    assert math.isnan(data["p_success_calibrated"])  # null → NaN


def test_big_endian_cdr_decodes():
    import struct
    m = ros.PoseCovMsg(5 * 10**9 + 7, "map", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), _diag_cov([1e-4] * 6))
    raw = "map".encode() + b"\0"
    be = b"\x00\x00\x00\x00" + struct.pack(">iII", 5, 7, len(raw)) + raw  # 16 bytes after the header: the doubles need no padding
    be += struct.pack(">43d", *m.position_m, *m.orientation, *m.covariance)
    assert ros.decode_pose_cov(be) == m


@pytest.mark.parametrize("cut", [0, 3, 4, 10, 16, 20, 60, 363])
def test_truncated_cdr_is_a_typed_error_naming_the_field(cut):
    data = ros.encode_pose_cov(_msg(random.Random(1), 3))
    with pytest.raises(SchemaError) as e:
        ros.decode_pose_cov(data[:cut])
    assert e.value.reason == "truncated"
    assert e.value.field and e.value.value == cut
    if cut == 363:  # one byte short of 364
        assert e.value.field == "pose.covariance"


def test_bad_encapsulation_and_huge_string_length():
    data = bytearray(ros.encode_pose_cov(_msg(random.Random(2), 3)))
    with pytest.raises(SchemaError) as e:
        ros.decode_pose_cov(b"\x00\x07" + bytes(data[2:]))
    assert e.value.field == "encapsulation" and e.value.value == "00070000"
    data[12:16] = (2**31).to_bytes(4, "little")  # frame_id length
    with pytest.raises(SchemaError) as e:
        ros.decode_pose_cov(bytes(data))
    assert e.value.field == "header.frame_id" and e.value.reason == "out_of_range"


def _detection(cov, q=(0.0, 0.0, 0.0, 1.0)):
    m = ros.PoseCovMsg(1, "map", (0.6, 0.05, 0.02), q, tuple(cov))
    return ros.detection_from_pose_cov(m, mission_id="m-ros", interaction_id=1)


def test_sigma_is_sqrt_of_the_diagonal_and_zero_variance_is_legal():
    var = [1e-4, 4e-4, 0.0, 9e-4, 0.0, 2.5e-3]
    cov = list(_diag_cov(var))
    cov[1] = cov[6] = 1e-5  # a correlation x-y: kept whole
    d = _detection(cov)
    assert d.sigma == tuple(math.sqrt(v) for v in var)
    assert d.covariance == tuple(cov)
    assert d.object_key == "brass_pump_flange_v1" and d.task_key == "pick_place_x20cm_rz90"
    assert d.config_key == "panda-pybullet-v3" and d.frame_id == "map" and d.sensor_t_ns == 1
    encode(dataclasses.replace(d, source="ros-1", seq=1))  # the wire contract accepts it


@pytest.mark.parametrize("index,value,reason,field", [
    (1, 1e-3, "not_symmetric", "pose.covariance"),
    (14, math.nan, "non_finite", "pose.covariance"),
    (21, -1e-4, "negative_sigma", "pose.covariance[3,3]"),
])
def test_bad_covariance_is_a_typed_error(index, value, reason, field):
    cov = list(_diag_cov([1e-4] * 6))
    cov[index] = value
    with pytest.raises(SchemaError) as e:
        _detection(cov)
    assert e.value.reason == reason and e.value.field == field
    assert e.value.value == value or (math.isnan(value) and math.isnan(e.value.value)) or reason == "not_symmetric"


def test_all_zero_covariance_is_unknown_not_certain():
    with pytest.raises(SchemaError) as e:
        _detection([0.0] * 36)
    assert e.value.reason == "unknown_covariance" and e.value.field == "pose.covariance"


def test_non_unit_quaternion_is_rejected_and_float_noise_renormalised():
    with pytest.raises(SchemaError) as e:
        _detection(_diag_cov([1e-4] * 6), q=(0.0, 0.0, 0.0, 0.0))
    assert e.value.reason == "non_unit_quaternion" and e.value.field == "pose.pose.orientation"
    d = _detection(_diag_cov([1e-4] * 6), q=(0.0, 0.0, 0.0, 1.0 + 1e-5))
    assert d.estimated_pose.qw == 1.0


@pytest.mark.parametrize("topic", ["object_pose", "/", "/a//b", "/a/", "/1abc", "/a b", "/ä", None])
def test_wrong_topic_name_is_a_typed_error(topic):
    with pytest.raises(SchemaError) as e:
        ros.check_topic(topic)
    assert e.value.field == "topic" and e.value.value == topic


def test_rotation_block_in_body_frame_is_a_similarity():
    import numpy as np
    cov = np.zeros((6, 6))
    cov[3:, 3:] = np.diag([1e-4, 4e-4, 9e-4])
    # 90° about Z: the body's X is the fixed Y axis
    q = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    body = ros.rotation_block_in_body_frame(cov.ravel(), q)
    assert np.allclose(np.diag(body), [4e-4, 1e-4, 9e-4])


def test_export_mapping_keeps_sigma_the_model_saw():
    from imrisk.schemas.testing import example_events
    d = example_events()["detection"]  # its covariance diagonal (1e-4) disagrees with its sigma
    m = ros.pose_cov_from_detection(d)
    assert [m.covariance[7 * i] for i in range(6)] == [s * s for s in d.sigma]
    back = ros.detection_from_pose_cov(m, mission_id="m", interaction_id=1)
    assert back.sigma == pytest.approx(d.sigma, abs=1e-15)


def test_odometry_is_read_as_a_pose_estimate_and_agrees_with_mcap_ros2():
    """nav_msgs/msg/Odometry (robot_localization, EKFs): header and pose are used, the twist not."""
    enc, dec = _theirs(ros.ODOMETRY)
    cov = _diag_cov([0.01, 0.04, 0.0, 0.0, 0.0, 0.0025])  # planar: exactly-zero z/roll/pitch variance
    value = {"header": {"stamp": {"sec": 12, "nanosec": 5}, "frame_id": "odom"}, "child_frame_id": "base_link",
             "pose": {"pose": {"position": {"x": 1.0, "y": 2.0, "z": 0.0},
                               "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}, "covariance": list(cov)},
             "twist": {"twist": {"linear": {"x": 0.1, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.2}},
                       "covariance": [0.0] * 36}}
    ours = ros.encode_cdr(ros.ODOMETRY, value)
    assert bytes(enc(value)) == ours
    m = ros.decode_pose_cov(ours, ros.ODOMETRY)
    assert (m.stamp_ns, m.frame_id, m.position_m) == (12 * 10**9 + 5, "odom", (1.0, 2.0, 0.0))
    assert ros.pose_cov_from_ros(dec(ours)) == m
    d = ros.detection_from_pose_cov(m, mission_id="m-odo", interaction_id=1)
    assert d.sigma == (0.1, 0.2, 0.0, 0.0, 0.0, 0.05) and d.sensor_t_ns == 12 * 10**9 + 5
    with pytest.raises(SchemaError) as e:
        ros.decode_pose_cov(ours, ros.BOOL)
    assert e.value.reason == "wrong_type"


def test_prediction_diagnostics_agree_with_mcap_ros2():
    from imrisk.schemas.testing import example_events
    p = example_events("m-1")["prediction"]
    enc, dec = _theirs(ros.DIAGNOSTIC_ARRAY)
    ours = ros.encode_prediction_diagnostics(p, stamp_ns=7 * 10**9 + 3, frame_id="rov_base")
    assert bytes(enc(ros.prediction_to_diagnostics(p, stamp_ns=7 * 10**9 + 3, frame_id="rov_base"))) == ours
    msg = dec(ours)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (7, 3, "rov_base")
    values = {kv.key: kv.value for kv in msg.status[0].values}
    assert set(ros.PREDICTION_LAYOUT) <= set(values) and values["detection_source"] == p.detection_source
    assert msg.status[0].level == ros.DIAGNOSTIC_LEVELS[p.recommendation]
