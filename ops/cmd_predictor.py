"""`imrisk predictor`: the streaming online GNB as its own process.

On start it rebuilds from the mission's history (the recorder's history queryable over
the bus, so it works from any machine), then goes live. SIGTERM/SIGINT publish final
metrics and stop cleanly.
"""

from __future__ import annotations

import argparse
import signal
import threading


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .cli import _bus_args
    p.add_argument("--mission", default=None, help="one mission id (default: all missions; history rebuild needs --mission)")
    p.add_argument("--protocol", choices=["prequential", "live"], default="prequential")
    p.add_argument("--policy", default=None, metavar="FILE", help="decision policy JSON (consequence cost, thresholds)")
    p.add_argument("--metrics-every", type=int, default=100, help="publish Metrics every N learned outcomes (default 100)")
    p.add_argument("--no-history", action="store_true", help="start empty instead of rebuilding from the recorder's history")
    p.add_argument("--history-timeout", type=float, default=5.0, help="seconds to wait for history replies (default 5)")
    p.add_argument("--source", default=None, help="source id for published events (default predictor-<random>)")
    _bus_args(p)


def run(args: argparse.Namespace) -> int:
    from imrisk.consumers.health import HealthPublisher
    from imrisk.consumers.predictor_service import PredictorService
    from imrisk.schemas.bus import LOOPBACK, Bus
    from imrisk.schemas.errors import ConfigError
    from imrisk.schemas.keys import check_id
    from imrisk.storage.history import fetch_history

    from .busargs import bus_config
    from .policy import load_policies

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
        if args.mission and not args.no_history:
            history = lambda kind: fetch_history(bus, args.mission, kind, timeout_s=args.history_timeout)
        svc = PredictorService(bus, mission_id=args.mission, protocol=args.protocol, policies=policies,
                               default_policy=default_policy, metrics_every=args.metrics_every,
                               history=history, source=args.source).start()
        health = HealthPublisher(bus, "predictor", svc.counters).start()
        print(f"predictor {svc.source} ready ({svc.core.counts['learned']} outcomes rebuilt)", flush=True)
        stop.wait()
        health.close()
        svc.close(final_metrics=True)
    return 0
