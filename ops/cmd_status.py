"""`imrisk status`: live health and counters of every component (imrisk/@health/*).

``--once`` collects for ``--wait`` seconds and prints one JSON object
``{"healthy": bool, "alive": N, "components": {name: {..., "alive": bool, "last_seen_s":
S}}}``: a component is *alive* when its last health message (sent every second) came at
most ``--stale-s`` seconds before the end of the window; the whole is *healthy* when
at least one component was heard, every one heard is alive, and every ``--expect NAME``
was heard. A component that died before the window is never heard: name the ones that
must run with ``--expect``. Exit 0 when healthy, 1 otherwise.
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .busargs import add_bus_args
    p.add_argument("--once", action="store_true",
                   help="collect for --wait seconds, print JSON with an overall 'healthy' field, exit 0 if healthy")
    p.add_argument("--wait", type=float, default=2.0, help="seconds to collect (default 2)")
    p.add_argument("--stale-s", type=float, default=3.0, metavar="S",
                   help="--once: a component not heard from for S seconds is not alive (default 3)")
    p.add_argument("--expect", action="append", default=[], metavar="NAME",
                   help="--once: a component that must be alive for 'healthy' (repeatable), e.g. recorder")
    add_bus_args(p)


def run(args: argparse.Namespace) -> int:
    import json
    import threading
    import time

    from imrisk.schemas.transport.bus import LOOPBACK, Bus
    from imrisk.schemas.keys import health_key

    from .busargs import bus_config

    latest: dict[str, dict] = {}
    heard: dict[str, float] = {}  # monotonic receive time of each component's last health
    lock = threading.Lock()

    def on_health(sample):
        try:
            h = json.loads(sample.payload.to_bytes())
            with lock:
                latest[str(h["component"])] = h
                heard[str(h["component"])] = time.monotonic()
        except (ValueError, KeyError, TypeError):
            pass  # not ours to judge; status only shows well-formed health

    with Bus.open(bus_config(args, mode="client" if not args.listen else "peer", connect=() if args.listen else (LOOPBACK,)),
                  component="status") as bus:
        bus.declare(bus.session.declare_subscriber(health_key(), on_health))
        if args.once:
            time.sleep(args.wait)
            now = time.monotonic()
            with lock:
                comps = {name: dict(h) | {"last_seen_s": round(now - heard[name], 3),
                                          "alive": now - heard[name] <= args.stale_s} for name, h in latest.items()}
            missing = [n for n in args.expect if n not in comps]
            alive = sum(h["alive"] for h in comps.values())
            healthy = bool(comps) and alive == len(comps) and not missing
            print(json.dumps({"healthy": healthy, "alive": alive, "missing": missing, "components": comps},
                             indent=2, sort_keys=True))
            return 0 if healthy else 1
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
