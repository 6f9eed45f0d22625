"""`imrisk recorder --store DIR [--mission ID] [--flush-events N] [--flush-ms T] [--max-segments-per-s R]` + compaction and bus flags.

Records until SIGTERM/SIGINT, then flushes everything, compacts what it wrote and exits
0. Prints one JSON line ``{"event": "ready", ...}`` on stdout once subscribed; with
``--print-acks`` also one line per durable segment: ``{"event": "stored", "kind",
"mission_id", "source", "first_seq", "last_seq"}`` — printed only after the segment is
renamed and fsynced (a later compaction moves those events into a merged segment; they
stay stored). The last line is ``{"event": "closed", ...counters}``.

Compaction (on by default): every ``--compact-every-s`` a stream with
``--compact-min-files`` segments below ``--compact-max-rows`` rows is merged; merged-away
segments are removed ``--compact-grace-s`` later (see storage/compaction.py).
"""

from __future__ import annotations

import argparse

from imrisk.ops import heap
from imrisk.ops.compaction_args import add_compaction_args, compaction_policy_from


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from imrisk.ops.busargs import add_bus_args

    parser.add_argument("--store", default=None, metavar="DIR", help="store directory (created if missing; required unless --config gives it)")
    parser.add_argument("--mission", default=None, metavar="ID", help="record one mission only (default: all)")
    parser.add_argument("--flush-events", type=int, default=1000, metavar="N", help="write a segment every N events per stream (default 1000)")
    parser.add_argument("--flush-ms", type=float, default=500.0, metavar="T", help="... or when its oldest event is T ms old (default 500)")
    parser.add_argument("--max-segments-per-s", type=float, default=None, metavar="R",
                        help="with many streams, flush aged ones later so they cost at most R segments a second "
                             "(default 200: up to 100 streams flush every --flush-ms; 0: no bound)")
    parser.add_argument("--no-mcap", action="store_true", help="do not write the MCAP raw recording")
    parser.add_argument("--mcap-chunk-kib", type=int, default=256, metavar="KIB", help="MCAP chunk size (bounds the raw-log loss on a kill)")
    parser.add_argument("--mcap-part-mib", type=int, default=1024, metavar="MIB",
                        help="go on in the mission's next MCAP part once this many MiB of payloads are in one "
                             "(default 1024; bounds the writer's in-memory chunk index)")
    parser.add_argument("--no-history", action="store_true", help="do not serve imrisk/<mission>/history/<kind>")
    parser.add_argument("--print-acks", action="store_true", help="print a JSON line per durable segment")
    g = parser.add_argument_group("integrity (what an outsider controls is bounded)")
    g.add_argument("--max-seq-jump", type=int, default=None, metavar="N",
                   help="a stream's seq may move at most N ahead; beyond: a seq_jump DeadLetter + Alert (default 2**24)")
    g.add_argument("--max-payload-bytes", type=int, default=None, metavar="N",
                   help="payloads over N bytes are dropped unread and counted (default 4 MiB)")
    g.add_argument("--require-plan", action="store_true",
                   help="hold every mission's events (bounded: 1000 events / 16 MiB, 10 s) until its Plan comes from "
                        "the mission driver (source mission[-*]), then judge them by it; what no plan announces is "
                        "dead-lettered `unannounced` (default: streams without a plan are stored as before)")
    g = parser.add_argument_group("compaction (small segments merged while recording and at exit)")
    add_compaction_args(g, prefix="compact-", min_files=8, every_s=30.0)
    g.add_argument("--no-compact", action="store_true", help="never compact (imrisk compact can do it later)")
    add_bus_args(parser)


def compaction_policy(args: argparse.Namespace):
    """The --compact-* flags as a CompactionPolicy (None with --no-compact); a bad value is a
    ConfigError naming its flag."""
    if args.no_compact:
        return None
    return compaction_policy_from(args, prefix="compact-")


def run(args: argparse.Namespace) -> int:
    import json
    import signal
    import sys
    import threading

    from imrisk.consumers.services.recorder import Recorder
    from imrisk.ops.busargs import bus_config
    from imrisk.schemas.transport.bus import Bus
    from imrisk.schemas.errors import ConfigError
    from imrisk.schemas.keys import check_id

    if not args.store:
        raise ConfigError("a store directory is required (or --config with a store)", reason="bad_option",
                          field="--store", value=None)
    if args.flush_events < 1:
        raise ConfigError("must be >= 1", reason="bad_option", field="--flush-events", value=args.flush_events)
    if args.flush_ms < 0:
        raise ConfigError("must be >= 0", reason="bad_option", field="--flush-ms", value=args.flush_ms)
    if args.mcap_part_mib < 1:
        raise ConfigError("must be >= 1", reason="bad_option", field="--mcap-part-mib", value=args.mcap_part_mib)
    from imrisk.consumers.services.recorder import MAX_SEGMENTS_PER_S
    segments_per_s = MAX_SEGMENTS_PER_S if args.max_segments_per_s is None else args.max_segments_per_s
    if not segments_per_s >= 0:
        raise ConfigError("must be >= 0", reason="bad_option", field="--max-segments-per-s", value=segments_per_s)
    if args.mission is not None:
        check_id("--mission", args.mission)
    from imrisk.storage.layout import store_dir
    store_dir(args.store, create=True)
    compaction = compaction_policy(args)
    from imrisk.schemas.intake import MAX_SEQ_JUMP, Admission
    for flag, value in (("--max-seq-jump", args.max_seq_jump), ("--max-payload-bytes", args.max_payload_bytes)):
        if value is not None and value < 1:
            raise ConfigError("must be >= 1", reason="bad_option", field=flag, value=value)
    admission = Admission(max_payload_bytes=args.max_payload_bytes) if args.max_payload_bytes else None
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
                           mcap_part_bytes=args.mcap_part_mib * 1024 * 1024,
                           serve_history=not args.no_history, on_stored=acks if args.print_acks else None,
                           compaction=compaction, max_seq_jump=args.max_seq_jump or MAX_SEQ_JUMP,
                           admission=admission, require_plan=args.require_plan, max_segments_per_s=segments_per_s)
            rec.start()
            from imrisk.schemas.transport.health import HealthPublisher
            health = HealthPublisher(bus, "recorder", rec.stats).start()
            heap.settle()  # start-up state out of every later collection (ops/heap.py)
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
