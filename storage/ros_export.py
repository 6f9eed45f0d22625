"""A mission as a ROS 2 recording: an MCAP file, profile ``ros2``, for ``ros2 bag play``,
Foxglove or any ROS 2 MCAP reader.

Reads the mission's detections and predictions from the store's Parquet segments and
writes

- detections as ``geometry_msgs/msg/PoseWithCovarianceStamped`` on ``pose_topic``
  (header.stamp = the detection's ``t_ns``, frame = its ``frame_id``, the full
  covariance, or σ² on the diagonal when the detection had none),
- predictions as ``std_msgs/msg/Float64MultiArray`` on ``prediction_topic``
  (layout `imrisk.schemas.ros.PREDICTION_LAYOUT`),

CDR-encoded (schema encoding ``ros2msg``, message encoding ``cdr``), log/publish time =
the event's ``t_ns``, sequence = its ``seq``, messages in time order. Events are
deduplicated by (kind, source, seq). The file is written to a temp name and renamed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from imrisk.schemas import ros
from imrisk.schemas.errors import StoreError
from imrisk.schemas.keys import check_id

from .layout import temp_path

__all__ = ["ExportSummary", "export_mission"]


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


def export_mission(store: str | Path, mission_id: str, out: str | Path, *, pose_topic: str = "/imrisk/detection",
                   prediction_topic: str = "/imrisk/prediction") -> ExportSummary:
    from mcap.writer import CompressionType, Writer

    ros.check_topic(pose_topic, "--pose-topic")
    ros.check_topic(prediction_topic, "--prediction-topic")
    detections = _mission_events(store, mission_id, "detection")
    predictions = _mission_events(store, mission_id, "prediction")
    if not detections and not predictions:
        raise StoreError("no detection or prediction segments for this mission", reason="empty",
                         field="--mission", value=mission_id)
    rows = [(d.t_ns, 0, d) for d in detections] + [(p.t_ns, 1, p) for p in predictions]
    rows.sort(key=lambda r: (r[0], r[1], r[2].source, r[2].seq))
    out = Path(out)
    tmp = temp_path(out)
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="imrisk ros_export")
        channels = {}
        for kind, topic, typ in ((0, pose_topic, ros.POSE_COV_STAMPED), (1, prediction_topic, ros.FLOAT64_MULTI_ARRAY)):
            sid = w.register_schema(typ, "ros2msg", ros.msgdef(typ).encode())
            channels[kind] = w.register_channel(topic, "cdr", sid, metadata={"offered_qos_profiles": ""})
        for t_ns, kind, ev in rows:
            data = ros.encode_pose_cov(ros.pose_cov_from_detection(ev)) if kind == 0 else ros.encode_prediction(ev)
            w.add_message(channels[kind], log_time=t_ns, publish_time=t_ns, data=data, sequence=ev.seq & 0xFFFFFFFF)
        w.add_metadata("imrisk", {"mission_id": mission_id, "prediction_layout": ",".join(ros.PREDICTION_LAYOUT)})
        w.finish()
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, out)
    return ExportSummary(out, len(detections), len(predictions), out.stat().st_size)
