"""`imrisk sim-worker --connect tcp/HOST:PORT [--id NAME] [--mission ID]`.

With ``--mission`` the worker serves that mission only: it announces the binding
(``imrisk/@sim/<worker>/mission/<mission>``) so other missions' drivers skip it, and
refuses their detections (``wrong_mission``)."""

from __future__ import annotations

import argparse
import signal
import threading


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .busargs import add_bus_args
    p.add_argument("--id", default=None, help="worker id (a key chunk; default sim-<random>)")
    p.add_argument("--max-tasks", type=int, default=None, help="exit after this many tasks (default: run until stopped)")
    p.add_argument("--mission", dest="serve_mission", default=None, metavar="ID",
                   help="serve only this mission (default: any mission that asks)")
    add_bus_args(p)


def run(args: argparse.Namespace) -> int:
    from imrisk.schemas.transport.health import HealthPublisher
    from imrisk.producers.worker import SimWorker
    from imrisk.schemas.transport.bus import LOOPBACK, Bus
    from imrisk.schemas.keys import check_id

    from .busargs import bus_config

    if args.id is not None:
        check_id("id", args.id)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    cfg = bus_config(args, connect=() if args.listen else (LOOPBACK,))
    with Bus.open(cfg, component="sim-worker") as bus:
        if args.serve_mission is not None:
            check_id("--mission", args.serve_mission)
        worker = SimWorker(bus, args.id, mission_id=args.serve_mission)
        print(f"sim-worker {worker.worker_id} joined via {', '.join(cfg.connect or cfg.listen)}", flush=True)
        health = HealthPublisher(bus, worker.worker_id, lambda: {"tasks": worker.done, "rejected": worker.rejected,
                                                                 "twins": worker.twins, "twin_sims": worker.twin_sims,
                                                                 **bus.counters.snapshot()}).start()
        try:
            worker.serve(stop, args.max_tasks)
        finally:
            health.close()
            worker.close()
    return 0
