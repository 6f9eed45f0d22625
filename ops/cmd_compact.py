"""`imrisk compact --store DIR [--mission ID] [--min-files N] [--max-rows N] [--grace-s S] [--json]`.

One compaction pass over a store (all missions, or one): every stream with at least
``--min-files`` segments below ``--max-rows`` rows has its adjacent segments merged
(storage/compaction.py). For stores recorded with ``--no-compact`` or before compaction
existed. Safe beside a running recorder and readers: it waits for the recorder's own
compaction pass (one store lock), never touches a segment being written, and removes
merged-away segments only ``--grace-s`` after writing the merged one. Prints the segment
counts before and after; exit 0, 1 when a bad segment was found (named, left alone: run
`imrisk check --store DIR --quarantine`), or 2 for a bad store/option.
"""

from __future__ import annotations

import argparse

from imrisk.ops.compaction_args import add_compaction_args, compaction_policy_from


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", required=True, metavar="DIR", help="store directory")
    parser.add_argument("--mission", default=None, metavar="ID", help="only this mission (default: every mission)")
    add_compaction_args(parser, min_files=2)
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    import json

    from imrisk.schemas.errors import StoreError
    from imrisk.schemas.keys import check_id
    from imrisk.storage.compaction import compact_store
    from imrisk.storage.layout import list_segments, store_dir

    if args.mission is not None:
        check_id("--mission", args.mission)
    policy = compaction_policy_from(args)
    store_dir(args.store)
    if args.mission is not None and not list_segments(args.store, mission_id=args.mission):
        raise StoreError("no such mission in the store", reason="unknown_mission", field="--mission", value=args.mission)
    report = compact_store(args.store, policy, mission_id=args.mission)
    out = report.as_dict() | {"store": str(args.store), "mission": args.mission}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{args.store}: {out['segments_before']} -> {out['segments_after']} segments "
              f"({out['merged']} merged, {out['removed']} removed, {out['rows_rewritten']} rows rewritten)")
        for path, why in sorted(report.bad.items()):
            print(f"bad segment left alone: {path}: {why}")
        if report.bad:
            print(f"run: imrisk check --store {args.store} --quarantine")
    return 1 if report.bad else 0
