"""`imrisk ros-export`: a mission's detections and predictions as a ROS 2 MCAP recording.

    imrisk ros-export --store store --mission m-dive-7 --out m-dive-7.ros2.mcap
    ros2 bag play m-dive-7.ros2.mcap        # or open it in Foxglove

Detections → geometry_msgs/msg/PoseWithCovarianceStamped on --pose-topic, predictions →
std_msgs/msg/Float64MultiArray on --prediction-topic (layout in docs/ros2.md).
Exit: 0 written, 2 bad arguments or nothing to export.
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--store", required=True, metavar="DIR", help="store directory")
    p.add_argument("--mission", required=True, metavar="ID", help="mission id")
    p.add_argument("--out", required=True, metavar="FILE.mcap", help="output file (replaced atomically)")
    p.add_argument("--pose-topic", default="/imrisk/detection", help="topic of the detections (default /imrisk/detection)")
    p.add_argument("--prediction-topic", default="/imrisk/prediction",
                   help="topic of the predictions (default /imrisk/prediction)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from imrisk.schemas.errors import ConfigError
    from imrisk.storage.ros_export import export_mission

    from imrisk.storage.layout import store_dir
    store_dir(args.store)
    if not Path(args.out).parent.is_dir():
        raise ConfigError("its directory does not exist", field="--out", value=args.out)
    s = export_mission(args.store, args.mission, args.out, pose_topic=args.pose_topic,
                       prediction_topic=args.prediction_topic)
    print(f"wrote {s.path}: {s.detections} detections on {args.pose_topic}, {s.predictions} predictions on "
          f"{args.prediction_topic}, {s.bytes} bytes")
    return 0
