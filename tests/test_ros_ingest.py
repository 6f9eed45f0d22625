"""ROS 2 bags written by mcap-ros2-support's Writer → a mission's Detections and Outcomes."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from mcap_ros2.writer import Writer

from imrisk.consumers.core.model import RiskModel
from imrisk.ops import cmd_ingest
from imrisk.schemas import ros
from imrisk.producers import ros_ingest
from imrisk.schemas import ImriskError, from_table
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.testing import loopback_endpoint

T0 = 1_765_000_000 * 10**9


def variances(k: int) -> list[float]:
    """Message k's diagonal: every third message has exactly zero variance on z and pitch."""
    v = [(1 + k % 5) * 1e-5, (1 + k % 3) * 4e-5, 2e-5, (1 + k % 4) * 1e-4, 3e-4, (1 + k % 2) * 2e-4]
    if k % 3 == 0:
        v[2] = v[4] = 0.0
    return v


def _pose_value(k: int, cov=None, stamp_ns=None):
    st = T0 + k * 10**8 if stamp_ns is None else stamp_ns
    return {"header": {"stamp": {"sec": st // 10**9, "nanosec": st % 10**9}, "frame_id": "rov_base"},
            "pose": {"pose": {"position": {"x": 0.6 + k * 1e-3, "y": 0.05, "z": 0.02},
                              "orientation": {"x": 0.0, "y": 1.0, "z": 0.0, "w": 0.0}},
                     "covariance": cov if cov is not None else
                     [variances(k)[i] if i == j else 0.0 for i in range(6) for j in range(6)]}}


def write_bag(path: Path, n: int, bad: dict[int, list[float]] | None = None, outcomes: list[bool] | None = None):
    with open(path, "wb") as f:
        w = Writer(f)
        pose = w.register_msgdef(ros.POSE_COV_STAMPED, ros.msgdef(ros.POSE_COV_STAMPED))
        boolean = w.register_msgdef(ros.BOOL, ros.msgdef(ros.BOOL))
        for k in range(n):
            t = T0 + k * 10**8 + 5
            w.write_message("/object_pose", pose, _pose_value(k, (bad or {}).get(k)), log_time=t, publish_time=t)
            if outcomes is not None:
                w.write_message("/grasp_ok", boolean, {"data": outcomes[k]}, log_time=t + 50_000_000)
        w.finish()
    return path


def test_bag_messages_become_detections_with_sqrt_diagonal_sigma(tmp_path):
    bag = write_bag(tmp_path / "run.mcap", 30)
    before = time.time_ns()
    got = ros_ingest.read_bag(bag, "/object_pose", mission_id="m-bag")
    after = time.time_ns()
    assert got.report.messages == 30 and got.report.accepted == 30 and not got.report.rejected
    assert [d.interaction_id for d in got.detections] == list(range(1, 31))
    for k, d in enumerate(got.detections):
        assert d.sigma == tuple(math.sqrt(v) for v in variances(k))
        assert d.sensor_t_ns == T0 + k * 10**8  # the header stamp, not the log time
        assert before <= d.t_ns <= after  # t_ns: the wall time of the ingest (publication)
        assert d.frame_id == "rov_base" and d.perception == "ros2:/object_pose"
        assert d.model_key == "brass_pump_flange_v1/pick_place_x20cm_rz90/panda-pybullet-v3"
    assert sum(d.sigma[2] == 0.0 for d in got.detections) == 10


def test_gnb_predicts_on_ingested_sigmas_including_zero_variance_axes(tmp_path):
    bag = write_bag(tmp_path / "run.mcap", 30)
    dets = ros_ingest.read_bag(bag, "/object_pose", mission_id="m-bag").detections
    model = RiskModel()
    for i, d in enumerate(dets):
        if i >= 2:
            p = model.predict_proba_one(d.sigma)
            assert p is not None and all(math.isfinite(x) and 0.0 <= x <= 1.0 for x in p.values())
        model.learn_one(d.sigma, success=i % 2 == 0)
    assert model.version == 30


def test_malformed_messages_are_counted_and_the_rest_go_through(tmp_path):
    nonsym = [1e-4 if i == j else 0.0 for i in range(6) for j in range(6)]
    nonsym[1] = 5e-5
    nan = [1e-4 if i == j else 0.0 for i in range(6) for j in range(6)]
    nan[0] = math.nan
    neg = [1e-4 if i == j else 0.0 for i in range(6) for j in range(6)]
    neg[35] = -1e-4
    bag = write_bag(tmp_path / "bad.mcap", 10, bad={2: nonsym, 5: nan, 7: neg, 8: [0.0] * 36},
                    outcomes=[k % 2 == 0 for k in range(10)])
    got = ros_ingest.read_bag(bag, "/object_pose", mission_id="m-bag")
    assert got.report.accepted == 6
    assert dict(got.report.rejected) == {"not_symmetric": 1, "non_finite": 1, "negative_sigma": 1,
                                         "unknown_covariance": 1}
    idx = {i: e for i, e in got.report.errors}
    assert idx[7].field == "pose.covariance[5,5]" and idx[7].value == -1e-4
    assert [d.interaction_id for d in got.detections] == [1, 2, 3, 4, 5, 6]  # gap-free
    assert got.index_to_interaction == {0: 1, 1: 2, 3: 3, 4: 4, 6: 5, 9: 6}
    assert "rejected not_symmetric: 1" in got.report.summary()


def test_truncated_cdr_in_a_bag_is_reported_with_the_field(tmp_path):
    from mcap.writer import Writer as McapWriter
    path = tmp_path / "cut.mcap"
    good = ros.encode_pose_cov(ros.pose_cov_from_ros(_pose_value(0)))
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(ros.POSE_COV_STAMPED, "ros2msg", ros.msgdef(ros.POSE_COV_STAMPED).encode())
        cid = w.register_channel("/object_pose", "cdr", sid)
        for k, data in enumerate([good, good[:100], good, good[:10]]):
            w.add_message(cid, log_time=T0 + k, publish_time=T0 + k, data=data)
        w.finish()
    got = ros_ingest.read_bag(path, "/object_pose", mission_id="m-bag")
    assert got.report.accepted == 2 and got.report.rejected["truncated"] == 2
    (i1, e1), (i3, e3) = got.report.errors
    assert (i1, e1.field, e1.value) == (1, "pose.covariance", 100)
    assert (i3, e3.value) == (3, 10) and e3.field.startswith("header")


def test_wrong_topic_is_a_typed_error(tmp_path):
    bag = write_bag(tmp_path / "run.mcap", 2, outcomes=[True, False])
    with pytest.raises(ImriskError) as e:
        ros_ingest.read_bag(bag, "/nope", mission_id="m-bag")
    assert e.value.field == "--topic" and e.value.value == "/nope" and "/object_pose" in str(e.value)
    with pytest.raises(ImriskError) as e:
        ros_ingest.read_bag(bag, "/grasp_ok", mission_id="m-bag")  # a Bool topic, not a pose
    assert e.value.reason == "wrong_type"
    with pytest.raises(ImriskError) as e:
        ros_ingest.read_bag(bag, "object_pose", mission_id="m-bag")
    assert e.value.reason == "bad_key"


def _main(argv: list[str]) -> int:
    """What ops/cli.main does with a command module: argparse, run, typed errors → 2."""
    p = argparse.ArgumentParser(prog="imrisk ingest")
    cmd_ingest.add_arguments(p)
    try:
        return cmd_ingest.run(p.parse_args(argv))
    except SystemExit as e:
        return int(e.code)
    except ImriskError:
        return 2


def test_cli_ingest_into_store_with_outcome_topic(tmp_path, capsys):
    bag = write_bag(tmp_path / "run.mcap", 12, bad={4: [0.0] * 36}, outcomes=[k % 3 != 0 for k in range(12)])
    store = tmp_path / "store"
    rc = _main(["--bag", str(bag), "--topic", "/object_pose", "--mission", "m-ros-1", "--store", str(store),
                "--outcome-topic", "/grasp_ok", "--object", "valve_handle_v2"])
    assert rc == 0
    files = sorted(Path(store).glob("events/*/mission=m-ros-1/part-*.parquet"))
    assert [f.name for f in files] == ["part-ros-ingest-000000000001-000000000011.parquet"] * 2
    dets = from_table(pq.read_table(files[0]), "detection")
    outs = from_table(pq.read_table(files[1]), "outcome")
    assert len(dets) == 11 and dets[0].object_key == "valve_handle_v2" and [d.seq for d in dets] == list(range(1, 12))
    # message 4 was rejected: its Bool is dropped, message 5's Bool belongs to interaction 5
    assert [o.interaction_id for o in outs] == list(range(1, 12))
    want = [k % 3 != 0 for k in range(12) if k != 4]
    assert [o.success for o in outs] == want
    assert "1 without an accepted detection" in capsys.readouterr().err
    # same source again: never overwrites
    assert _main(["--bag", str(bag), "--topic", "/object_pose", "--mission", "m-ros-1", "--store", str(store)]) == 2


def test_cli_ingest_outcomes_csv(tmp_path):
    bag = write_bag(tmp_path / "run.mcap", 3)
    csv = tmp_path / "outcomes.csv"
    csv.write_text("interaction_id,success,failure_mode\n1,true,\n2,false,dropped\n3,0,\n")
    store = tmp_path / "store"
    assert _main(["--bag", str(bag), "--topic", "/object_pose", "--mission", "m-csv", "--store", str(store),
                  "--outcomes-csv", str(csv)]) == 0
    outs = from_table(pq.read_table(next(Path(store).glob("events/outcome/mission=m-csv/*.parquet"))), "outcome")
    assert [(o.success, o.failure_mode) for o in outs] == [(True, "none"), (False, "dropped"), (False, "unknown")]
    csv.write_text("interaction_id,success,failure_mode\n1,maybe,\n")
    with pytest.raises(ImriskError) as e:
        ros_ingest.read_outcomes_csv(csv)
    assert e.value.field.endswith(":2:success") and e.value.value == "maybe"


@pytest.mark.parametrize("argv", [
    [],                                                                       # nothing
    ["--bag", "x.mcap", "--topic", "/p", "--mission", "m"],                   # neither --connect nor --store
    ["--bag", "x.mcap", "--topic", "/p", "--mission", "m", "--store", "s", "--connect", "tcp/127.0.0.1:1"],
    ["--bag", "/does/not/exist.mcap", "--topic", "/p", "--mission", "m", "--store", "s"],
])
def test_cli_bad_args_exit_2(argv):
    assert _main(argv) == 2


def test_cli_bad_mission_and_topic_exit_2(tmp_path):
    bag = write_bag(tmp_path / "run.mcap", 2)
    assert _main(["--bag", str(bag), "--topic", "/object_pose", "--mission", "bad/id", "--store", str(tmp_path)]) == 2
    assert _main(["--bag", str(bag), "--topic", "no_slash", "--mission", "m", "--store", str(tmp_path)]) == 2


def test_cli_ingest_publishes_over_zenoh(tmp_path):
    bag = write_bag(tmp_path / "run.mcap", 5, outcomes=[True, False, True, True, False])
    ep = loopback_endpoint()
    got = []
    with Bus.open(BusConfig(listen=(ep,)), component="test") as bus:
        bus.subscribe("imrisk/m-live/*/*", lambda ev, key: got.append(ev))
        rc = _main(["--bag", str(bag), "--topic", "/object_pose", "--mission", "m-live", "--connect", ep,
                    "--outcome-topic", "/grasp_ok"])
        end = time.monotonic() + 5
        while len(got) < 10 and time.monotonic() < end:
            time.sleep(0.02)
    assert rc == 0
    kinds = [e.KIND for e in got]
    assert kinds.count("detection") == 5 and kinds.count("outcome") == 5
    assert [e.sigma for e in got if e.KIND == "detection"][0] == tuple(math.sqrt(v) for v in variances(0))


@pytest.mark.parametrize("batch,payloads", [(1, 5), (2, 3), (64, 1)])
def test_cli_ingest_publishes_multi_row_payloads_with_consecutive_seqs(tmp_path, batch, payloads):
    from imrisk.schemas import decode
    bag = write_bag(tmp_path / "run.mcap", 5)
    ep = loopback_endpoint()
    got = []  # (rows, seqs) per raw payload
    with Bus.open(BusConfig(listen=(ep,)), component="test") as bus:
        sub = bus.session.declare_subscriber(
            "imrisk/m-live/detection/*", lambda s: got.append([e.seq for e in decode(s.payload.to_bytes())]))
        rc = _main(["--bag", str(bag), "--topic", "/object_pose", "--mission", "m-live", "--connect", ep,
                    "--batch", str(batch)])
        end = time.monotonic() + 5
        while sum(map(len, got)) < 5 and time.monotonic() < end:
            time.sleep(0.02)
        sub.undeclare()
    assert rc == 0
    assert len(got) == payloads and [s for p in got for s in p] == [1, 2, 3, 4, 5]
    assert max(map(len, got)) == min(batch, 5)


@pytest.mark.parametrize("batch", ["0", "1025", "x"])
def test_cli_ingest_refuses_a_bad_batch(tmp_path, batch):
    bag = write_bag(tmp_path / "run.mcap", 2)
    assert _main(["--bag", str(bag), "--topic", "/object_pose", "--mission", "m", "--connect", "tcp/127.0.0.1:1",
                  "--batch", batch]) == 2


def test_an_odometry_bag_becomes_detections(tmp_path):
    """nav_msgs/msg/Odometry (an EKF's output): header and pose are read, the twist ignored."""
    path = tmp_path / "ekf.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef(ros.ODOMETRY, ros.msgdef(ros.ODOMETRY))
        for k in range(5):
            st = 60 * 10**9 + k * 10**8  # sim time
            var = [1e-4, 4e-4, 0.0, 0.0, 0.0, 9e-4]
            w.write_message("/odometry/filtered", schema, {
                "header": {"stamp": {"sec": st // 10**9, "nanosec": st % 10**9}, "frame_id": "odom"},
                "child_frame_id": "base_link",
                "pose": {"pose": {"position": {"x": 0.1 * k, "y": 0.0, "z": 0.0},
                                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                         "covariance": [var[i] if i == j else 0.0 for i in range(6) for j in range(6)]},
                "twist": {"twist": {"linear": {"x": 1.0, "y": 0.0, "z": 0.0},
                                    "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}, "covariance": [0.0] * 36}},
                log_time=st, publish_time=st)
        w.finish()
    got = ros_ingest.read_bag(path, "/odometry/filtered", mission_id="m-ekf")
    assert got.report.accepted == 5 and not got.report.rejected
    assert [d.sensor_t_ns for d in got.detections] == [60 * 10**9 + k * 10**8 for k in range(5)]
    assert all(d.sigma == pytest.approx((0.01, 0.02, 0.0, 0.0, 0.0, 0.03)) and d.frame_id == "odom"
               for d in got.detections)
    assert got.detections[3].estimated_pose.x_m == pytest.approx(0.3)
