"""`imrisk check --store DIR [--quarantine] [--mission ID] [--max-seq-jump N] [--json] [--no-progress]`.

Two checks of a store, one report:

1. **Files** (`imrisk.storage.check`): every segment (Parquet magic bytes, footer,
   schema, ``imrisk.kind`` metadata, rows against the name's seq range, seqs/mission/
   source, overlaps) and every recording (MCAP magic, footer, CRCs, emptiness). One line
   per problem (``<reason>: <file>: <detail>``). ``--quarantine`` moves each bad file to
   ``<store>/quarantine/…`` with a ``.reason.json`` beside it (it still exits 1:
   something was wrong; run check again to see the store clean).
2. **Seq coverage** (`imrisk.storage.segments.seq_coverage`, from segment names only:
   memory per segment, never per missing seq), per stream: ``gap`` — seq ranges missing
   below the stream's last stored seq (reported, not an error: a publisher that died
   takes its unsent tail with it); ``poisoned`` — seqs stored more than
   ``--max-seq-jump`` past what precedes them (a forged seq such as 2**62 recorded before
   the seq window existed; a recorder leaves them out of its bookkeeping).

Exit 0 when every file is sound and no stream is poisoned, 1 when anything is wrong, 2
for a bad store path or option. ``--json``: one object, the file check's fields plus
``coverage`` (streams, events, missing, problems).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", required=True, metavar="DIR", help="store directory")
    parser.add_argument("--quarantine", action="store_true",
                        help="move each bad file to <store>/quarantine/ with a .reason.json beside it")
    parser.add_argument("--mission", default=None, metavar="ID",
                        help="seq coverage of this mission only (default: every mission)")
    parser.add_argument("--max-seq-jump", type=int, default=None, metavar="N",
                        help="the seq window the recorder uses (default 2**24)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from imrisk.schemas.errors import ConfigError
    from imrisk.schemas.intake import MAX_SEQ_JUMP
    from imrisk.schemas.keys import check_id
    from imrisk.storage.check import check_store, quarantine
    from imrisk.storage.layout import store_dir
    from imrisk.storage.segments import seq_coverage

    if args.mission is not None:
        check_id("--mission", args.mission)
    if args.max_seq_jump is not None and args.max_seq_jump < 1:
        raise ConfigError("must be >= 1", reason="bad_option", field="--max-seq-jump", value=args.max_seq_jump)
    store_dir(args.store)  # a typed error for a missing store, a file, a path under a file
    report = check_store(args.store, progress=not (args.no_progress or args.json) and sys.stderr.isatty())
    moved = quarantine(args.store, report.problems) if args.quarantine and report.problems else []
    cov = seq_coverage(args.store, args.mission, args.max_seq_jump or MAX_SEQ_JUMP)
    poisoned = [p for p in cov["problems"] if p["problem"] == "poisoned"]
    if args.json:
        print(json.dumps(report.as_dict() | {"store": str(args.store), "quarantined": [str(p) for p in moved],
                                             "coverage": cov}))
    else:
        for p in report.problems:
            print(p)
        for p in moved:
            print(f"moved to {p} (reason in {p.name}.reason.json)")
        for p in cov["problems"]:
            rs = ", ".join(f"{a}..{b}" for a, b in p["ranges"])
            print(f"{p['problem']}: {p['stream']}: {rs}")
        state = "ok" if report.ok and not poisoned else f"{len(report.problems) + len(poisoned)} problem(s)"
        print(f"{args.store}: {report.segments} segments, {report.recordings} recordings, {cov['streams']} streams, "
              f"{cov['events']} events stored, {cov['missing']} seqs missing: {state}")
    return 0 if report.ok and not poisoned else 1
