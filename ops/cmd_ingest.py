"""`imrisk ingest`: a ROS 2 MCAP bag's PoseWithCovarianceStamped or Odometry topic → a mission.

    imrisk ingest --bag run.mcap --topic /object_pose --mission m-dive-7 --connect tcp/127.0.0.1:7447
    imrisk ingest --bag run.mcap --topic /object_pose --mission m-dive-7 --store store \
        --outcome-topic /grasp_ok          # or --outcomes-csv outcomes.csv

Publishes the detections (then outcomes) over zenoh to a running mission/predictor, or
writes them straight into a store as Parquet segments. Malformed messages are counted
and reported (with the typed error naming field and value); the rest go through.
Exit: 0 done (even with rejected messages), 1 no message was accepted, 2 bad arguments.
"""

from __future__ import annotations

import argparse

from imrisk.ops.keyargs import add_model_key_args
import sys
import time

BATCH = 64  # events per payload: 64 Detections are ~36 KB (~0.6 KB a row, 3.8 KB alone)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bag", required=True, metavar="FILE.mcap", help="ROS 2 bag (MCAP, profile ros2, cdr messages)")
    p.add_argument("--topic", required=True,
                   help="geometry_msgs/msg/PoseWithCovarianceStamped or nav_msgs/msg/Odometry topic, e.g. /object_pose "
                        "(header.stamp becomes sensor_t_ns; t_ns is the wall time of the ingest)")
    p.add_argument("--mission", required=True, metavar="ID", help="mission id (a key chunk: [A-Za-z0-9._-]{1,64})")
    add_model_key_args(p)
    out = p.add_mutually_exclusive_group()
    out.add_argument("--outcome-topic", default=None, help="std_msgs/msg/Bool topic in the same bag (k-th Bool = k-th pose)")
    out.add_argument("--outcomes-csv", default=None, metavar="FILE", help="CSV interaction_id,success,failure_mode")
    dest = p.add_mutually_exclusive_group(required=True)
    dest.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                      help="publish over zenoh to this endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    dest.add_argument("--store", default=None, metavar="DIR", help="write Parquet segments into this store instead")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="with --connect: a zenoh json5 config file (loaded first; e.g. the TLS client config)")
    p.add_argument("--source", default="ros-ingest", help="source id of the events (default ros-ingest)")
    p.add_argument("--wait-s", type=float, default=5.0,
                   help="with --connect: seconds to wait for a subscriber before publishing (default 5)")
    p.add_argument("--batch", type=int, default=BATCH,
                   help=f"with --connect: events per payload (multi-row Arrow payloads, schemas/README.md; "
                        f"default {BATCH}, 1 = one event per payload)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from imrisk.producers import ros_ingest
    from imrisk.schemas.errors import ConfigError
    from imrisk.schemas.keys import check_id

    bag = Path(args.bag)
    if not bag.is_file():
        raise ConfigError("no such file", field="--bag", value=str(bag))
    if args.outcomes_csv and not Path(args.outcomes_csv).is_file():
        raise ConfigError("no such file", field="--outcomes-csv", value=args.outcomes_csv)
    if args.wait_s < 0:
        raise ConfigError("must be >= 0", field="--wait-s", value=args.wait_s)
    if not 1 <= args.batch <= 1024:
        raise ConfigError("must be in 1..1024", field="--batch", value=args.batch)
    check_id("--source", args.source)
    if args.store:
        from imrisk.storage.layout import store_dir
        store_dir(args.store, create=True)

    got = ros_ingest.read_bag(bag, args.topic, mission_id=args.mission, object_key=args.object,
                              task_key=args.task, config_key=args.config_key)
    results: dict[int, tuple[bool, str, int | None]] = {}
    dropped = 0
    if args.outcome_topic:
        for k, (ok, t_ns) in enumerate(ros_ingest.read_bag_outcomes(bag, args.outcome_topic)):
            iid = got.index_to_interaction.get(k)
            if iid is None:
                dropped += 1
            else:
                results[iid] = (ok, "none" if ok else "unknown", t_ns)
    elif args.outcomes_csv:
        for iid, (ok, mode) in ros_ingest.read_outcomes_csv(args.outcomes_csv).items():
            results[iid] = (ok, mode, None)
    outcomes = ros_ingest.outcomes_from_results(got.detections, results)
    dropped += len(results) - len(outcomes)

    print(got.report.summary(), file=sys.stderr)
    if args.outcome_topic or args.outcomes_csv:
        print(f"{len(outcomes)} outcomes ({dropped} without an accepted detection, dropped)", file=sys.stderr)
    if not got.detections:
        return 1
    if args.store:
        for path in ros_ingest.write_segments(args.store, args.source, [*got.detections, *outcomes]):
            print(f"wrote {path}", file=sys.stderr)
    else:
        _publish(args, got.detections, outcomes)
    print(f"{len(got.detections)} detections, {len(outcomes)} outcomes -> mission {args.mission}")
    return 0


def _publish(args, detections, outcomes) -> None:
    from imrisk.schemas.transport.bus import Bus

    from .busargs import bus_config

    with Bus.open(bus_config(args), component="ros-ingest") as bus:
        dpub = bus.publisher(args.mission, "detection", args.source)
        end = time.monotonic() + args.wait_s
        while time.monotonic() < end and not dpub._pub.matching_status.matching:
            time.sleep(0.02)
        if not dpub._pub.matching_status.matching:
            print(f"warning: no subscriber for {dpub.key} after {args.wait_s}s; publishing anyway", file=sys.stderr)
        _put_batches(dpub, detections, args.batch)
        if outcomes:
            opub = bus.publisher(args.mission, "outcome", args.source)
            end = time.monotonic() + args.wait_s
            while time.monotonic() < end and not opub._pub.matching_status.matching:
                time.sleep(0.02)
            _put_batches(opub, outcomes, args.batch)
        time.sleep(0.2)  # let the last samples leave before the session closes


def _put_batches(pub, events, batch: int) -> None:
    """Publish ``events`` in payloads of up to ``batch`` rows, in order: consecutive seqs,
    as one event per payload would have had."""
    for i in range(0, len(events), batch):
        pub.put(events[i:i + batch])
