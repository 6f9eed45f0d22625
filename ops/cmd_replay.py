"""`imrisk replay`: a recorded mission back onto the bus (`--to-bus`) or into rerun (`--rrd FILE`)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .busargs import add_bus_args
    p.add_argument("--store", required=True, metavar="DIR", help="store directory")
    p.add_argument("--mission", required=True, metavar="ID", help="mission to replay")
    out = p.add_argument_group("destination (one of)")
    out.add_argument("--to-bus", action="store_true", help="re-publish the MCAP recording on its original keys")
    out.add_argument("--rrd", metavar="FILE", default=None, help="write a rerun recording of the mission")
    g = p.add_argument_group("--to-bus options")
    g.add_argument("--speed", type=float, default=1.0, metavar="X", help="time scale (default 1 = as recorded): 2 = twice as fast, 0 = no waiting")
    g.add_argument("--wait-s", type=float, default=1.0, metavar="S", help="wait before the first message so subscribers connect")
    g.add_argument("--kinds", default=None, metavar="K[,K...]",
                   help="replay only these event kinds (default: everything recorded, the old predictions too); "
                        "detection,outcome re-runs a predictor on the mission. Events keep their original source and seq")
    r = p.add_argument_group("--rrd options")
    r.add_argument("--interaction", type=int, default=None, metavar="I", help="record only this interaction")
    r.add_argument("--spawn", action="store_true", help="also open a rerun viewer (needs a display)")
    r.add_argument("--no-robot", action="store_true", help="leave the Panda model out (smaller file)")
    r.add_argument("--screenshots", metavar="DIR", default=None,
                   help="also open FILE in rerun's headless viewer (needs a Vulkan device, e.g. mesa-vulkan-drivers) "
                        "and save approach/place/missed-grasp PNGs into DIR; exit 1 if any view reports an error")
    add_bus_args(p)


def run(args: argparse.Namespace) -> int:
    from imrisk.schemas.errors import ConfigError
    if bool(args.to_bus) == bool(args.rrd):
        raise ConfigError("give exactly one of --to-bus or --rrd FILE", reason="bad_option", field="destination",
                          value={"to_bus": args.to_bus, "rrd": args.rrd})
    if args.rrd:
        from . import cmd_replay_rrd
        return cmd_replay_rrd.run(args)
    from . import cmd_replay_bus
    return cmd_replay_bus.run(args)
