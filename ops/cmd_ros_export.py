"""`imrisk ros-export`: a mission's detections and predictions as a ROS 2 MCAP recording.

    imrisk ros-export --store store --mission m-dive-7 --out m-dive-7.ros2.mcap
    ros2 bag play m-dive-7.ros2.mcap        # or open it in Foxglove

Detections → geometry_msgs/msg/PoseWithCovarianceStamped on --pose-topic, predictions →
diagnostic_msgs/msg/DiagnosticArray (with the header of the detection they answer) on
--diagnostics-topic and std_msgs/msg/Float64MultiArray on --prediction-topic (layouts in
docs/ros2.md). One timeline: the detections' sensor stamps (a bag's own clock) when they
have them, predictions after their detection by the pipeline's delay.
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
                   help="topic of the predictions as Float64MultiArray (default /imrisk/prediction)")
    p.add_argument("--diagnostics-topic", default="/imrisk/prediction_diagnostics",
                   help="topic of the predictions as DiagnosticArray, with a header "
                        "(default /imrisk/prediction_diagnostics)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from imrisk.schemas.errors import ConfigError
    from imrisk.storage.ros_export import export_mission

    from imrisk.storage.layout import store_dir
    store_dir(args.store)
    if not Path(args.out).parent.is_dir():
        raise ConfigError("its directory does not exist", field="--out", value=args.out)
    s = export_mission(args.store, args.mission, args.out, pose_topic=args.pose_topic,
                       prediction_topic=args.prediction_topic, diagnostics_topic=args.diagnostics_topic)
    print(f"wrote {s.path}: {s.detections} detections on {args.pose_topic}, {s.predictions} predictions on "
          f"{args.prediction_topic} and {args.diagnostics_topic}, {s.bytes} bytes")
    return 0
