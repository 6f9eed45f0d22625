"""`imrisk recorder --store DIR [--mission ID] [--flush-events N] [--flush-ms T]` + bus flags.

Records until SIGTERM/SIGINT, then flushes everything and exits 0. Prints one JSON line
``{"event": "ready", ...}`` on stdout once subscribed; with ``--print-acks`` also one line
per durable segment: ``{"event": "stored", "kind", "mission_id", "source", "first_seq",
"last_seq"}`` — printed only after the segment is renamed and fsynced.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from imrisk.ops.cli import _bus_args

    parser.add_argument("--store", required=True, metavar="DIR", help="store directory (created if missing)")
    parser.add_argument("--mission", default=None, metavar="ID", help="record one mission only (default: all)")
    parser.add_argument("--flush-events", type=int, default=1000, metavar="N", help="write a segment every N events per stream (default 1000)")
    parser.add_argument("--flush-ms", type=float, default=500.0, metavar="T", help="... or when its oldest event is T ms old (default 500)")
    parser.add_argument("--no-mcap", action="store_true", help="do not write the MCAP raw recording")
    parser.add_argument("--mcap-chunk-kib", type=int, default=256, metavar="KIB", help="MCAP chunk size (bounds the raw-log loss on a kill)")
    parser.add_argument("--no-history", action="store_true", help="do not serve imrisk/<mission>/history/<kind>")
    parser.add_argument("--print-acks", action="store_true", help="print a JSON line per durable segment")
    _bus_args(parser)


def run(args: argparse.Namespace) -> int:
    import json
    import signal
    import sys
    import threading

    from imrisk.consumers.recorder import Recorder
    from imrisk.ops.busargs import bus_config
    from imrisk.schemas.bus import Bus
    from imrisk.schemas.errors import ConfigError
    from imrisk.schemas.keys import check_id

    if args.flush_events < 1:
        raise ConfigError("must be >= 1", reason="bad_option", field="--flush-events", value=args.flush_events)
    if args.flush_ms < 0:
        raise ConfigError("must be >= 0", reason="bad_option", field="--flush-ms", value=args.flush_ms)
    if args.mission is not None:
        check_id("--mission", args.mission)
    out_lock = threading.Lock()

    def emit(obj) -> None:
        with out_lock:
            sys.stdout.write(json.dumps(obj) + "\n")
            sys.stdout.flush()

    def acks(refs) -> None:
        for r in refs:
            emit({"event": "stored", "kind": r.kind, "mission_id": r.mission_id, "source": r.source,
                  "first_seq": r.first_seq, "last_seq": r.last_seq})

    stop = threading.Event()
    prev = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        with Bus.open(bus_config(args), component="recorder") as bus:
            rec = Recorder(bus, args.store, mission_id=args.mission, flush_events=args.flush_events,
                           flush_ms=args.flush_ms, mcap=not args.no_mcap, mcap_chunk_bytes=args.mcap_chunk_kib * 1024,
                           serve_history=not args.no_history, on_stored=acks if args.print_acks else None)
            rec.start()
            from imrisk.consumers.health import HealthPublisher
            health = HealthPublisher(bus, "recorder", rec.stats).start()
            try:
                emit({"event": "ready", "store": str(args.store), "mission": args.mission})
                while not stop.wait(0.2):
                    pass
            finally:
                health.close()
                rec.close()
            emit({"event": "closed", **rec.stats()})
    finally:
        for s, h in prev.items():
            signal.signal(s, h)
    return 0


def main(argv=None) -> int:
    """``python -m imrisk.ops.cmd_recorder``: the `imrisk recorder` command itself."""
    import sys

    from imrisk.ops.cli import main as cli_main

    return cli_main(["recorder", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())
