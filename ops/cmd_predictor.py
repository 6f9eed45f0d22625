"""`imrisk predictor`: the streaming online GNB as its own process.

On start it rebuilds from the mission's history — or, without ``--mission``, from every
mission's, mission after mission in the order they started (the recorder's history
queryable over the bus, so it works from any machine), then goes live. It waits for a recorder to
serve that history (``--history-wait``) rather than start from nothing: a predictor
restarted while the recorder is also restarting must not forget what it had learned.
Missed live events are fetched from the publishers' caches (`schemas.recovery`). SIGTERM/SIGINT publish final
metrics and stop cleanly.
"""

from __future__ import annotations

import argparse
import signal
import threading

from imrisk.ops import heap
from imrisk.schemas.vocabulary import PROTOCOLS

HISTORY_ATTEMPTS = 3  # a history that does not end is asked for again, with twice the timeout, this often


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .busargs import add_bus_args
    p.add_argument("--mission", default=None,
                   help="one mission id (default: all missions; the rebuild then reads every mission's history, "
                        "mission after mission in the order they started)")
    p.add_argument("--protocol", choices=PROTOCOLS, default="prequential",
                   help="prequential (default, the paper's): interaction i of a mission is predicted once outcomes "
                        "1..i-1 are learned, so a rebuild reproduces every prediction; live: predict at once with "
                        "what is learned, learn outcomes as they arrive")
    p.add_argument("--policy", default=None, metavar="FILE", help="decision policy JSON (consequence cost, thresholds)")
    p.add_argument("--metrics-every", type=int, default=100, help="publish Metrics every N learned outcomes (default 100)")
    p.add_argument("--no-history", action="store_true", help="start empty instead of rebuilding from the recorder's history")
    p.add_argument("--history-timeout", type=float, default=5.0,
                   help="seconds to wait for the end of each history answer (default 5; asked up to 3 times, the "
                        "timeout doubling; a history that never ends — refused by the ACL, too slow — stops the "
                        "predictor with a history_unanswered Alert, it is never taken as empty)")
    p.add_argument("--history-wait", type=float, default=None, metavar="S",
                   help="seconds to wait for a recorder serving the mission's history before giving up "
                        "with an error (default: wait as long as it takes)")
    p.add_argument("--source", default=None, help="source id for published events (default predictor-<random>)")
    p.add_argument("--twin", action="store_true",
                   help="physics twin expert (off by default): hold each detection until its Twin event (K "
                        "simulations a sim worker ran, asked by `imrisk mission run --connect ... --twin K`) is "
                        "folded, and add the twin to the experts")
    p.add_argument("--require-plan", action="store_true",
                   help="hold every mission's detections and outcomes (bounded: 1000 events / 16 MiB, 10 s) until "
                        "its Plan comes from the mission driver (source mission[-*]); what no plan announces never "
                        "reaches the model (default: missions without a plan are predicted as before)")
    add_hold_arguments(p)
    add_bus_args(p)


def add_hold_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--hold-alert", type=float, default=10.0, metavar="S",
                   help="prequential: raise a 'held' Alert naming the awaited interaction when a detection is held "
                        "S seconds (default 10)")
    p.add_argument("--hold-timeout", type=float, default=None, metavar="S",
                   help="prequential: predict a detection held S seconds with what is learned by then, giving up on "
                        "the missing earlier outcomes (each give-up is a 'hold_timeout' Alert in the log, so a replay "
                        "reproduces it; default: wait for every outcome)")


def check_hold_arguments(args: argparse.Namespace) -> None:
    import math

    from imrisk.schemas.errors import ConfigError
    for flag, v in (("--hold-alert", args.hold_alert), ("--hold-timeout", args.hold_timeout)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise ConfigError("must be a number of seconds >= 0", field=flag, value=v)


def run(args: argparse.Namespace) -> int:
    from imrisk.schemas.transport.health import HealthPublisher
    from imrisk.consumers.services.predictor_service import PredictorService
    from imrisk.schemas.transport.bus import LOOPBACK, Bus
    from imrisk.schemas.errors import ConfigError, StoreError
    from imrisk.schemas.keys import check_id
    from imrisk.schemas.transport.history import fetch_history, wait_for_history_server

    from .busargs import bus_config
    from .policy import load_policies

    if args.history_wait is not None and args.history_wait < 0:
        raise ConfigError("must be >= 0", field="--history-wait", value=args.history_wait)
    check_hold_arguments(args)
    if args.metrics_every < 1:
        raise ConfigError("must be >= 1", field="--metrics-every", value=args.metrics_every)
    if args.mission is not None:
        check_id("--mission", args.mission)
    if args.source is not None:
        check_id("--source", args.source)
    default_policy, policies = load_policies(args.policy)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with Bus.open(bus_config(args, connect=() if args.listen else (LOOPBACK,)), component="predictor") as bus:
        history = None
        if not args.no_history:
            whose = f"{args.mission}'s" if args.mission else "every mission's"

            waited = False

            def history(kind: str):
                nonlocal waited
                if not waited:  # once, before the first kind is fetched
                    wait_for_history_server(bus, args.mission, args.history_wait, on_wait=lambda s: print(
                        f"predictor: waiting {s:.0f}s for a recorder serving {whose} history "
                        "(--no-history starts empty)", flush=True))
                    waited = True
                timeout_s = args.history_timeout
                for attempt in range(HISTORY_ATTEMPTS):  # no end of history: too slow, or refused
                    try:
                        return fetch_history(bus, args.mission, kind, timeout_s=timeout_s)
                    except StoreError as err:
                        if err.reason != "history_unanswered" or attempt == HISTORY_ATTEMPTS - 1:
                            raise  # never taken as an empty history: the predictor does not start
                        timeout_s *= 2
                        print(f"predictor: {err}; asking again with {timeout_s:g} s", flush=True)
        svc = PredictorService(bus, mission_id=args.mission, protocol=args.protocol, policies=policies,
                               default_policy=default_policy, metrics_every=args.metrics_every,
                               history=history, source=args.source, hold_alert_s=args.hold_alert,
                               hold_timeout_s=args.hold_timeout, twin=args.twin,
                               require_plan=args.require_plan).start()
        health = HealthPublisher(bus, "predictor", svc.counters).start()
        heap.settle()  # start-up state out of every later collection (ops/heap.py)
        print(f"predictor {svc.source} ready ({svc.core.counts['learned']} outcomes rebuilt)", flush=True)
        stop.wait()
        health.close()
        svc.close(final_metrics=True)
    return 0
