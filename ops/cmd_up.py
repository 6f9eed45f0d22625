"""`imrisk up [--config ops/configs/up.json]`: router, recorder, predictor, K workers, supervised.

Exit codes: 0 after Ctrl-C/SIGTERM; 1 when a component reached its start limit (the
message names it and its last error line); 2 when the router's port is taken, the store
is not a directory, or the config is bad (nothing is left running). See ops/supervisor.py.
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="JSON config (see ops/configs/up.json); flags below override it")
    p.add_argument("--listen", default=None, help="router endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--store", default=None, help="store directory (default ./store)")
    p.add_argument("--workers", type=int, default=None, help="simulation workers (default 2)")
    p.add_argument("--mission", default=None, help="record/predict one mission only (default: every mission)")
    p.add_argument("--twin", action="store_true", default=None,
                   help="physics twin (off by default): the predictor holds each detection for its Twin and adds the "
                        "twin expert; drive missions with `imrisk mission run --connect ENDPOINT --twin K`")


def run(args: argparse.Namespace) -> int:
    import sys

    from .supervisor import Supervisor, load_up_config
    cfg = load_up_config(args.config, listen=args.listen, store=args.store, workers=args.workers, mission=args.mission,
                          twin=args.twin)
    sup = Supervisor(cfg)
    names = ", ".join(c.name for c in sup.components)
    with sup.stop_on_signals():  # a Ctrl-C while it starts only asks it to stop (run then stops all)
        try:  # and a start that fails midway still ends what it started
            sup.start()
            code = sup.run(on_ready=lambda: print(f"imrisk up: {names} on {cfg.listen} (Ctrl-C stops everything)",
                                                  flush=True))
        finally:
            sup.stop()
    if sup.gave_up:
        print(f"imrisk up: gave up: {sup.gave_up}", file=sys.stderr, flush=True)
    return code
