"""A mission as a ROS 2 recording: an MCAP file, profile ``ros2``, for ``ros2 bag play``,
Foxglove or any ROS 2 MCAP reader.

Reads the mission's detections and predictions from the store's Parquet segments and
writes

- detections as ``geometry_msgs/msg/PoseWithCovarianceStamped`` on ``pose_topic``
  (header.stamp = the detection's sensor stamp ``sensor_t_ns``, else its ``t_ns``;
  frame = its ``frame_id``; the full covariance, or σ² on the diagonal when the
  detection had none),
- predictions as ``diagnostic_msgs/msg/DiagnosticArray`` on ``diagnostics_topic``
  (header.stamp and frame = those of the detection it answers, see
  `imrisk.schemas.ros.prediction_to_diagnostics`) and as ``std_msgs/msg/Float64MultiArray``
  on ``prediction_topic`` (layout `imrisk.schemas.ros.PREDICTION_LAYOUT`, no header),

CDR-encoded (schema encoding ``ros2msg``, message encoding ``cdr``), each channel with
the metadata rosbag2 writes (``offered_qos_profiles`` YAML, ``topic_type_hash``).

**One timeline.** A detection is logged at the time it is about: its sensor stamp when it
has one (a bag's header.stamp, sim time included), else its publication time. A
prediction is logged at its detection's time plus the pipeline's delay between them
(prediction ``t_ns`` − detection ``t_ns``, both wall times, ≥ 0), so the recording spans
the sensor's own duration plus at most the slowest prediction's delay, and each
prediction follows its detection as it did live. A prediction whose detection is not in
the store is shifted by the mission's first detection's offset between the clocks.
Sequence = the event's ``seq``; messages in log-time order; events deduplicated by
(kind, source, seq). The file is written to a temp name and renamed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from imrisk.schemas import ros
from imrisk.schemas.errors import StoreError
from imrisk.schemas.keys import check_id

from .layout import temp_path

__all__ = ["ExportSummary", "export_mission", "placed"]


@dataclass(frozen=True)
class ExportSummary:
    path: Path
    detections: int
    predictions: int
    bytes: int


def _mission_events(store: str | Path, mission_id: str, kind: str) -> list:
    """Every stored event of `kind` in the mission (the store's own read path: covered
    segments skipped, each identity once), in (t_ns, source, seq) order."""
    from .eventlog import ParquetEventLog

    out = ParquetEventLog(store).read(check_id("mission_id", mission_id), kind)
    out.sort(key=lambda e: (e.t_ns, e.source, e.seq))
    return out


def placed(detections: list, predictions: list) -> tuple[list[tuple[int, object, int, str]], list[tuple[int, object, int, str]]]:
    """The one timeline: ``(log_time_ns, event, header_stamp_ns, frame_id)`` for each
    detection and prediction (see the module docstring)."""
    by_det = {(d.source, d.seq): d for d in detections}
    offset = (ros.stamp_of(detections[0]) - detections[0].t_ns) if detections else 0
    dets = [(ros.stamp_of(d), d, ros.stamp_of(d), d.frame_id) for d in detections]
    preds = []
    for p in predictions:
        d = by_det.get((p.detection_source, p.detection_seq))
        if d is not None:
            at = ros.stamp_of(d)
            preds.append((at + max(0, p.t_ns - d.t_ns), p, at, d.frame_id))
        else:
            preds.append((p.t_ns + offset, p, p.t_ns + offset, "world"))
    return dets, preds


def export_mission(store: str | Path, mission_id: str, out: str | Path, *, pose_topic: str = "/imrisk/detection",
                   prediction_topic: str = "/imrisk/prediction",
                   diagnostics_topic: str = "/imrisk/prediction_diagnostics") -> ExportSummary:
    from mcap.writer import CompressionType, Writer

    ros.check_topic(pose_topic, "--pose-topic")
    ros.check_topic(prediction_topic, "--prediction-topic")
    ros.check_topic(diagnostics_topic, "--diagnostics-topic")
    detections = _mission_events(store, mission_id, "detection")
    predictions = _mission_events(store, mission_id, "prediction")
    if not detections and not predictions:
        raise StoreError("no detection or prediction segments for this mission", reason="empty",
                         field="--mission", value=mission_id)
    dets, preds = placed(detections, predictions)
    rows = [(t, 0, ev, stamp, frame) for t, ev, stamp, frame in dets]
    rows += [(t, k, ev, stamp, frame) for t, ev, stamp, frame in preds for k in (1, 2)]
    rows.sort(key=lambda r: (r[0], r[1], r[2].source, r[2].seq))
    out = Path(out)
    tmp = temp_path(out)
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="imrisk ros_export")
        channels = {}
        for kind, topic, typ in ((0, pose_topic, ros.POSE_COV_STAMPED), (1, prediction_topic, ros.FLOAT64_MULTI_ARRAY),
                                 (2, diagnostics_topic, ros.DIAGNOSTIC_ARRAY)):
            sid = w.register_schema(typ, "ros2msg", ros.msgdef(typ).encode())
            channels[kind] = w.register_channel(topic, "cdr", sid, metadata=ros.channel_metadata(typ))
        for t_ns, kind, ev, stamp, frame in rows:
            if kind == 0:
                data = ros.encode_pose_cov(ros.pose_cov_from_detection(ev))
            elif kind == 1:
                data = ros.encode_prediction(ev)
            else:
                data = ros.encode_prediction_diagnostics(ev, stamp_ns=stamp, frame_id=frame)
            w.add_message(channels[kind], log_time=t_ns, publish_time=t_ns, data=data, sequence=ev.seq & 0xFFFFFFFF)
        w.add_metadata("imrisk", {"mission_id": mission_id, "prediction_layout": ",".join(ros.PREDICTION_LAYOUT),
                                  "timeline": "sensor" if any(d.sensor_t_ns is not None for d in detections)
                                  else "wall"})
        w.finish()
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, out)
    return ExportSummary(out, len(detections), len(predictions), out.stat().st_size)
