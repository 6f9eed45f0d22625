"""The `imrisk` command line. Argument parsing lives here only; each command's work is
a typed function in its own module, imported when the command runs (so --help is fast).

Exit codes: 0 ok, 1 the work failed, 2 bad arguments/config (a typed ImriskError),
3 the command is not built yet.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Callable, Sequence

from imrisk.schemas.errors import ImriskError

from .busargs import UP_COMPONENTS, add_bus_args

# command → (help, "module:function" or None while not built, argument adder)
_COMMANDS: dict[str, tuple[str, str | None, Callable[[argparse.ArgumentParser], None]]] = {}


def command(name: str, help: str, target: str):
    def deco(add_args: Callable[[argparse.ArgumentParser], None]):
        _COMMANDS[name] = (help, target, add_args)
        return add_args
    return deco


def _lazy(module: str):
    """Arguments defined by `module.add_arguments` (imported only to build the parser)."""
    def add(p):
        importlib.import_module(module).add_arguments(p)
    return add


@command("router", "run a zenoh router (this Python process routes; no zenohd needed)", "imrisk.ops.router:main")
def _router(p):
    add_bus_args(p, "tcp/127.0.0.1:7447")


command("mission", "run a whole mission: detections -> predictions -> simulated outcomes -> store",
        "imrisk.ops.cmd_mission:run")(_lazy("imrisk.ops.cmd_mission"))


command("sim-worker", "a pybullet simulation worker that joins missions over zenoh",
        "imrisk.ops.cmd_sim_worker:run")(_lazy("imrisk.ops.cmd_sim_worker"))


command("predictor", "the streaming online GNB predictor (rebuilds from history, then live)",
        "imrisk.ops.cmd_predictor:run")(_lazy("imrisk.ops.cmd_predictor"))


command("recorder", "record every event to the store (Parquet + MCAP) and serve history", "imrisk.ops.cmd_recorder:run")(_lazy("imrisk.ops.cmd_recorder"))


command("up", "start router, recorder, predictor and sim workers as supervised processes",
        "imrisk.ops.cmd_up:run")(_lazy("imrisk.ops.cmd_up"))


command("report", "the paper's tables and figures for missions in a store", "imrisk.ops.cmd_report:run")(_lazy("imrisk.ops.cmd_report"))


command("eval", "score every expert and the published probability on your own (σ, outcome) file, prequentially",
        "imrisk.ops.cmd_eval:run")(_lazy("imrisk.ops.cmd_eval"))


command("sql", "ask the mission history in SQL (DuckDB over the Parquet store)", "imrisk.ops.cmd_sql:run")(_lazy("imrisk.ops.cmd_sql"))


command("compact", "merge a store's small Parquet segments (safe beside a running recorder and readers)",
        "imrisk.ops.cmd_compact:run")(_lazy("imrisk.ops.cmd_compact"))


command("check", "verify a store: every segment and recording, and each stream's seq coverage (gaps, forged seqs); --quarantine moves bad files aside",
        "imrisk.ops.cmd_check:run")(_lazy("imrisk.ops.cmd_check"))


command("replay", "replay a recorded mission to the bus or into a rerun .rrd", "imrisk.ops.cmd_replay:run")(_lazy("imrisk.ops.cmd_replay"))


command("bench", "run the benchmarks and print ratios against their baselines", "imrisk.ops.cmd_bench:run")(
    _lazy("imrisk.ops.cmd_bench"))


command("ingest", "ROS 2 bag (PoseWithCovarianceStamped or Odometry) -> Detections into a mission or the store",
        "imrisk.ops.cmd_ingest:run")(_lazy("imrisk.ops.cmd_ingest"))
command("ros-bridge", "join a ROS 2 graph over rmw_zenoh: poses in, predictions out", "imrisk.ops.cmd_ros_bridge:run")(
    _lazy("imrisk.ops.cmd_ros_bridge"))
command("ros-export", "export a mission as a ros2-profile MCAP (CDR) for ROS tools and Foxglove",
        "imrisk.ops.cmd_ros_export:run")(_lazy("imrisk.ops.cmd_ros_export"))
command("outcome", "report one interaction's outcome (an operator or a vessel system) on the bus",
        "imrisk.ops.cmd_outcome:run")(_lazy("imrisk.ops.cmd_outcome"))
command("status", "live health and counters of every component", "imrisk.ops.cmd_status:run")(
    _lazy("imrisk.ops.cmd_status"))


def _up_defaults(command: str, argv: Sequence[str]) -> dict:
    """Defaults a component takes from ``--config FILE`` (an up config), before parsing."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", default=None)
    known, _ = pre.parse_known_args(list(argv))
    if command not in UP_COMPONENTS or not known.config:
        return {}
    from .supervisor import load_up_config
    cfg = load_up_config(known.config)
    out: dict = {"zenoh_config": cfg.zenoh_config}
    if command == "router":
        out["listen"] = [cfg.listen]
    else:
        out["connect"] = [cfg.listen]
    if command == "recorder":
        out |= {"store": cfg.store, "mission": cfg.mission}
    if command == "predictor":
        out |= {"mission": cfg.mission, "protocol": cfg.protocol}
    return out


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse the command line; a component's ``--config`` supplies defaults its flags override."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    command = next((a for a in argv if not a.startswith("-")), None)
    if command in UP_COMPONENTS:
        defaults = _up_defaults(command, argv[argv.index(command) + 1:])
        if defaults:
            parser._imrisk_subparsers[command].set_defaults(**defaults)
    return parser.parse_args(argv)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="imrisk",
        description="Probability that a robotic subsea interaction fails, from pose uncertainty σ; "
                    "learned online (river GaussianNB) over a zenoh event bus.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    parser._imrisk_subparsers = {}
    for name, (help_, target, add_args) in _COMMANDS.items():
        sp = sub.add_parser(name, help=help_ + ("" if target else " [not built yet]"), description=help_)
        add_args(sp)
        parser._imrisk_subparsers[name] = sp
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    import logging

    try:
        args = parse_args(argv)
    except ImriskError as err:  # a bad --config file
        print(f"imrisk: {err}", file=sys.stderr)
        return 2
    logging.basicConfig(level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not args.command:
        build_parser().print_help()
        return 2
    help_, target, _ = _COMMANDS[args.command]
    mod, fn = target.split(":")
    restore = _stop_signals()
    try:
        return int(getattr(importlib.import_module(mod), fn)(args) or 0)
    except ImriskError as err:
        print(f"imrisk {args.command}: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except OSError as exc:  # a boundary that did not say it more precisely: still one typed line
        where = f" {exc.filename}" if exc.filename else ""
        print(f"imrisk {args.command}: [os_error]{where}: {exc.strerror or exc}", file=sys.stderr)
        logging.getLogger("imrisk").debug("os error", exc_info=True)
        return 2
    except Exception as exc:  # a bug: one line for the user, the traceback with -vv
        print(f"imrisk {args.command}: [internal] {type(exc).__name__}: {exc} (a bug; -vv shows the traceback)",
              file=sys.stderr)
        logging.getLogger("imrisk").debug("internal error", exc_info=True)
        return 1
    finally:
        restore()


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _stop_signals() -> Callable[[], None]:
    """Explicit SIGINT and SIGTERM handlers (both raise KeyboardInterrupt) for every
    command; a command that needs a gentler stop installs its own over them. Explicit,
    because a process started with ``&`` from a script inherits SIGINT *ignored*, and
    Python then installs no handler of its own: Ctrl-C / ``kill -INT`` would do nothing.
    Returns a function restoring the previous handlers (for in-process callers)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    prev = {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}

    def restore():
        for s, h in prev.items():
            signal.signal(s, h)
    return restore


if __name__ == "__main__":
    sys.exit(main())
