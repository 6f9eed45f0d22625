"""`imrisk ros-bridge`: join a ROS 2 graph that runs rmw_zenoh, without ROS installed.

    imrisk ros-bridge --mission m-dive-7 --pose-topic /object_pose --connect tcp/127.0.0.1:7447

Connect to the same zenoh router as the ROS nodes (rmw_zenoh's ``ros2 run rmw_zenoh_cpp
rmw_zenohd`` listens on tcp/localhost:7447). The bridge subscribes to a
``geometry_msgs/msg/PoseWithCovarianceStamped`` topic, publishes Detections on the
imrisk bus, and publishes the mission's Predictions back as
``std_msgs/msg/Float64MultiArray`` on ``--prediction-topic`` (see docs/ros2.md).
``--predictor`` runs the online predictor in this process too. Runs until Ctrl-C /
SIGTERM (or ``--duration-s``) and prints its counters on exit.
"""

from __future__ import annotations

import argparse

from imrisk.ops.keyargs import add_model_key_args
import json
import signal
import sys
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mission", required=True, metavar="ID", help="mission id")
    p.add_argument("--pose-topic", required=True, help="pose topic, e.g. /object_pose or /odometry/filtered")
    p.add_argument("--pose-type", default="geometry_msgs/msg/PoseWithCovarianceStamped",
                   choices=["geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry"],
                   help="message type of --pose-topic (default PoseWithCovarianceStamped)")
    p.add_argument("--prediction-topic", default="/imrisk/prediction",
                   help="Float64MultiArray topic the predictions go to (default /imrisk/prediction)")
    p.add_argument("--diagnostics-topic", default="/imrisk/prediction_diagnostics",
                   help="DiagnosticArray topic the predictions go to, with the header (stamp, frame) of the pose "
                        "they answer (default /imrisk/prediction_diagnostics)")
    p.add_argument("--domain", type=int, default=0, help="ROS_DOMAIN_ID (default 0)")
    p.add_argument("--node", default="imrisk_bridge", help="ROS node name (default imrisk_bridge)")
    p.add_argument("--namespace", default="/", help="ROS namespace (default /)")
    add_model_key_args(p)
    p.add_argument("--source", default=None, help="source id of the detections (default ros-bridge-<random>)")
    p.add_argument("--first-interaction", type=int, default=1, help="interaction id of the first pose (default 1)")
    p.add_argument("--predictor", action="store_true", help="also run the online predictor in this process")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this many seconds (default: run until stopped)")
    g = p.add_argument_group("bus (zenoh)")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", help="endpoint to listen on (repeatable)")
    g.add_argument("--mode", choices=["peer", "client", "router"], default=None, help="zenoh session mode (default peer)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE", help="a zenoh json5 config file (loaded first)")


def run(args: argparse.Namespace) -> int:
    from imrisk.schemas.errors import ConfigError

    if not 0 <= args.domain <= 232:
        raise ConfigError("a ROS domain id is 0..232", field="--domain", value=args.domain)
    if args.first_interaction < 1:
        raise ConfigError("must be >= 1", field="--first-interaction", value=args.first_interaction)
    if args.duration_s is not None and args.duration_s <= 0:
        raise ConfigError("must be > 0", field="--duration-s", value=args.duration_s)

    from imrisk.consumers.services.ros_bridge import RosBridge
    from imrisk.schemas.transport.bus import Bus

    from .busargs import bus_config

    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    with Bus.open(bus_config(args), component="ros-bridge") as bus:
        bridge = RosBridge(bus, mission_id=args.mission, pose_topic=args.pose_topic,
                           prediction_topic=args.prediction_topic, diagnostics_topic=args.diagnostics_topic,
                           pose_type=args.pose_type, domain=args.domain, node=args.node,
                           namespace=args.namespace, object_key=args.object, task_key=args.task,
                           config_key=args.config_key, source=args.source,
                           first_interaction=args.first_interaction).start()
        predictor = None
        if args.predictor:
            from imrisk.consumers.services.predictor_service import PredictorService
            predictor = PredictorService(bus, mission_id=args.mission).start()
        print(f"ros-bridge: {args.pose_topic} -> imrisk/{args.mission}/detection/{bridge.source}; "
              f"predictions -> {args.prediction_topic} (domain {args.domain})", file=sys.stderr)
        end = None if args.duration_s is None else time.monotonic() + args.duration_s
        try:
            while not stop["now"] and (end is None or time.monotonic() < end):
                time.sleep(0.1)
        except KeyboardInterrupt:
            pass
        if predictor is not None:
            predictor.close()
        bridge.close()
        print(json.dumps(bridge.snapshot(), sort_keys=True))
    return 0
