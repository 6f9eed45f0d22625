"""`imrisk status`: live health and counters of every component (imrisk/@health/*)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .busargs import add_bus_args
    p.add_argument("--once", action="store_true", help="collect for --wait seconds, print JSON, exit")
    p.add_argument("--wait", type=float, default=2.0, help="seconds to collect (default 2)")
    add_bus_args(p)


def run(args: argparse.Namespace) -> int:
    import json
    import threading
    import time

    from imrisk.schemas.transport.bus import LOOPBACK, Bus
    from imrisk.schemas.keys import health_key

    from .busargs import bus_config

    latest: dict[str, dict] = {}
    lock = threading.Lock()

    def on_health(sample):
        try:
            h = json.loads(sample.payload.to_bytes())
            with lock:
                latest[str(h["component"])] = h
        except (ValueError, KeyError, TypeError):
            pass  # not ours to judge; status only shows well-formed health

    with Bus.open(bus_config(args, mode="client" if not args.listen else "peer", connect=() if args.listen else (LOOPBACK,)),
                  component="status") as bus:
        bus.declare(bus.session.declare_subscriber(health_key(), on_health))
        if args.once:
            time.sleep(args.wait)
            print(json.dumps(latest, indent=2, sort_keys=True))
            return 0 if latest else 1
        try:
            while True:
                time.sleep(args.wait)
                with lock:
                    rows = sorted(latest.items())
                print("\x1b[2J\x1b[H" + f"{'component':<24}{'up s':>8}  counters")
                for name, h in rows:
                    c = " ".join(f"{k}={v}" for k, v in sorted(h.get("counters", {}).items()))
                    print(f"{name:<24}{h.get('uptime_s', 0):>8.0f}  {c}")
        except KeyboardInterrupt:
            return 0
