"""`imrisk check --store DIR [--quarantine] [--json] [--no-progress]`.

Verifies every segment (Parquet magic bytes, footer, schema, ``imrisk.kind`` metadata,
rows against the name's seq range, seqs/mission/source, overlaps) and every recording
(MCAP magic, footer, CRCs, emptiness) of a store: `imrisk.storage.check`. Prints one line
per problem (``<reason>: <file>: <detail>``) and a summary; exit 0 when all is sound,
1 when anything is wrong, 2 for a bad store path. ``--quarantine`` moves each bad file to
``<store>/quarantine/…`` with a ``.reason.json`` beside it (it still exits 1: something
was wrong; run check again to see the store clean).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", required=True, metavar="DIR", help="store directory")
    parser.add_argument("--quarantine", action="store_true",
                        help="move each bad file to <store>/quarantine/ with a .reason.json beside it")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from imrisk.storage.check import check_store, quarantine

    report = check_store(args.store, progress=not (args.no_progress or args.json) and sys.stderr.isatty())
    moved = quarantine(args.store, report.problems) if args.quarantine and report.problems else []
    if args.json:
        print(json.dumps(report.as_dict() | {"store": str(args.store), "quarantined": [str(p) for p in moved]}))
    else:
        for p in report.problems:
            print(p)
        for p in moved:
            print(f"moved to {p} (reason in {p.name}.reason.json)")
        state = "ok" if report.ok else f"{len(report.problems)} problem(s)"
        print(f"{args.store}: {report.segments} segments, {report.recordings} recordings: {state}")
    return 0 if report.ok else 1
