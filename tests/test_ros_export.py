"""A mission in the store → a ros2-profile MCAP that mcap-ros2-support reads back."""

from __future__ import annotations

import argparse
import dataclasses
import math

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from imrisk.ops import cmd_ros_export
from imrisk.schemas import ros
from imrisk.producers import ros_ingest
from imrisk.schemas import ImriskError, Prediction
from imrisk.schemas.testing import example_events


def _store(tmp_path, n=4):
    base = example_events("m-exp")["detection"]
    cov = [s * s if i == j else 0.0 for i, s in enumerate(base.sigma) for j in range(6)]
    cov[1] = cov[6] = 1e-5
    dets = [dataclasses.replace(base, interaction_id=i, t_ns=1_765_000_000 * 10**9 + i * 10**8,
                                covariance=None if i == 2 else tuple(cov), frame_id="rov_base")
            for i in range(1, n + 1)]
    preds = [Prediction(mission_id="m-exp", interaction_id=i, t_ns=d.t_ns + 1000, detection_source="ros-ingest",
                        detection_seq=i, model_key=d.model_key, model_version=i - 1,
                        status="untrained" if i == 1 else "ok", p_success=None if i == 1 else 0.6,
                        p_failure=None if i == 1 else 0.4, expected_cost=None if i == 1 else 40.0,
                        recommendation="re-observe")
             for i, d in enumerate(dets, start=1)]
    store = tmp_path / "store"
    ros_ingest.write_segments(store, "ros-ingest", dets)
    ros_ingest.write_segments(store, "predictor-1", preds)
    return store, dets, preds


def _main(argv):
    p = argparse.ArgumentParser(prog="imrisk ros-export")
    cmd_ros_export.add_arguments(p)
    try:
        return cmd_ros_export.run(p.parse_args(argv))
    except SystemExit as e:
        return int(e.code)
    except ImriskError:
        return 2


def test_export_reads_back_through_mcap_ros2_with_the_right_types(tmp_path):
    store, dets, preds = _store(tmp_path)
    out = tmp_path / "m-exp.mcap"
    assert _main(["--store", str(store), "--mission", "m-exp", "--out", str(out)]) == 0
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        msgs = list(reader.iter_decoded_messages())
    poses = [(s, c, m, d) for s, c, m, d in msgs if c.topic == "/imrisk/detection"]
    arrays = [(s, c, m, d) for s, c, m, d in msgs if c.topic == "/imrisk/prediction"]
    assert len(poses) == 4 and len(arrays) == 4
    assert {s.name for s, *_ in poses} == {ros.POSE_COV_STAMPED} and {c.message_encoding for _, c, *_ in msgs} == {"cdr"}
    assert {s.name for s, *_ in arrays} == {ros.FLOAT64_MULTI_ARRAY} and {s.encoding for s, *_ in msgs} == {"ros2msg"}
    assert [m.log_time for *_, m, _ in msgs] == sorted(m.log_time for *_, m, _ in msgs)
    for (_, _, m, msg), det in zip(poses, dets):
        back = ros.pose_cov_from_ros(msg)
        assert back.stamp_ns == det.t_ns == m.log_time and back.frame_id == "rov_base"
        assert back.position_m == (det.estimated_pose.x_m, det.estimated_pose.y_m, det.estimated_pose.z_m)
        d2 = ros.detection_from_pose_cov(back, mission_id="m-exp", interaction_id=det.interaction_id)
        assert d2.sigma == pytest.approx(det.sigma, abs=1e-15)
    assert list(poses[1][3].pose.covariance) == [det ** 2 if i == j else 0.0 for i in range(6) for j, det in
                                                 enumerate(dets[1].sigma)]
    assert list(poses[0][3].pose.covariance) == list(dets[0].covariance)  # kept whole
    first = dict(zip(ros.PREDICTION_LAYOUT, arrays[0][3].data))
    assert math.isnan(first["p_success"]) and first["recommendation"] == 1.0 and first["interaction_id"] == 1.0
    last = dict(zip(ros.PREDICTION_LAYOUT, arrays[3][3].data))
    assert (last["p_success"], last["p_failure"], last["expected_cost"]) == (0.6, 0.4, 40.0)
    assert arrays[0][3].layout.dim[0].label == "imrisk_prediction_v1"
    # predictions with a header: DiagnosticArray, stamped and framed like their detection
    diags = [(s, c, m, d) for s, c, m, d in msgs if c.topic == "/imrisk/prediction_diagnostics"]
    assert len(diags) == 4 and {s.name for s, *_ in diags} == {ros.DIAGNOSTIC_ARRAY}
    for (_, _, m, msg), det, pred in zip(diags, dets, preds):
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == det.t_ns
        assert msg.header.frame_id == "rov_base" and m.log_time == pred.t_ns  # delay 1 µs after its detection
        (st,) = msg.status
        values = {kv.key: kv.value for kv in st.values}
        assert st.name == "imrisk/prediction" and st.hardware_id == pred.model_key
        assert int(values["detection_seq"]) == pred.detection_seq and values["detection_source"] == "ros-ingest"
    last = {kv.key: kv.value for kv in diags[3][3].status[0].values}
    assert (float(last["p_success"]), float(last["expected_cost"]), diags[3][3].status[0].level) == (0.6, 40.0, 1)
    # channel metadata as rosbag2 writes it
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    for ch in summary.channels.values():
        typ = summary.schemas[ch.schema_id].name
        assert ch.metadata == {"offered_qos_profiles": ros.OFFERED_QOS_YAML, "topic_type_hash": ros.type_hash(typ)}
    assert ros.OFFERED_QOS_YAML.startswith("- history: keep_last\n  depth: 10\n  reliability: reliable\n")


def test_export_bad_args_exit_2(tmp_path):
    store, *_ = _store(tmp_path, 1)
    assert _main(["--store", str(store), "--mission", "m-none", "--out", str(tmp_path / "x.mcap")]) == 2
    assert _main(["--store", str(tmp_path / "nope"), "--mission", "m-exp", "--out", str(tmp_path / "x.mcap")]) == 2
    assert _main(["--store", str(store), "--mission", "m-exp", "--out", str(tmp_path / "no" / "x.mcap")]) == 2
    assert _main(["--store", str(store), "--mission", "m-exp", "--out", str(tmp_path / "x.mcap"),
                  "--pose-topic", "bad topic"]) == 2
    assert _main(["--store", str(store)]) == 2
