"""`imrisk router`: this Python process is a zenoh router until interrupted."""

from __future__ import annotations

import argparse
import signal
import threading

from imrisk.schemas.transport.bus import LOOPBACK, Bus

from .busargs import bus_config


def run_router(args: argparse.Namespace, stop: threading.Event | None = None) -> int:
    cfg = bus_config(args, mode="router", listen=(LOOPBACK,))
    stop = stop or threading.Event()
    from imrisk.schemas.transport.health import HealthPublisher

    with Bus.open(cfg, component="router") as bus:
        print(f"imrisk router {bus.session.zid()} listening on {', '.join(cfg.listen) or '(config file)'}", flush=True)
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        info = bus.session.info
        health = HealthPublisher(bus, "router", lambda: {"routers": len(list(info.routers_zid())),
                                                         "peers": len(list(info.peers_zid()))}).start()
        try:
            while not stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
        health.close()
    return 0


def main(args: argparse.Namespace) -> int:
    return run_router(args)
