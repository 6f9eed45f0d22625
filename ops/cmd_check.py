"""`imrisk check --store DIR [--mission ID] [--max-seq-jump N] [--json]`.

Reads the store's segment names only (no file is opened, memory per segment, never per
missing seq) and reports per stream:

- ``gap``: seq ranges missing below the stream's last stored seq;
- ``poisoned``: seqs stored more than ``--max-seq-jump`` past what precedes them (a
  forged seq such as 2**62 recorded before the seq window existed). A recorder leaves
  them out of its bookkeeping, so the real stream is unaffected; the rows stay queryable.

Exit 0 when no stream is poisoned (gaps are reported, they are not errors: a publisher
that died takes its unsent tail with it), 1 when one is, 2 for a bad store/option.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", required=True, metavar="DIR", help="store directory")
    parser.add_argument("--mission", default=None, metavar="ID", help="only this mission (default: every mission)")
    parser.add_argument("--max-seq-jump", type=int, default=None, metavar="N",
                        help="the seq window the recorder uses (default 2**24)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from imrisk.schemas.errors import ConfigError, StoreError
    from imrisk.schemas.intake import MAX_SEQ_JUMP
    from imrisk.schemas.keys import check_id
    from imrisk.storage.segments import check_store

    if args.mission is not None:
        check_id("--mission", args.mission)
    if args.max_seq_jump is not None and args.max_seq_jump < 1:
        raise ConfigError("must be >= 1", reason="bad_option", field="--max-seq-jump", value=args.max_seq_jump)
    if not Path(args.store).is_dir():
        raise StoreError("no such store directory", reason="no_store", field="--store", value=args.store)
    rep = check_store(args.store, args.mission, args.max_seq_jump or MAX_SEQ_JUMP)
    poisoned = [p for p in rep["problems"] if p["problem"] == "poisoned"]
    if args.json:
        print(json.dumps(rep))
    else:
        print(f"{rep['streams']} streams, {rep['events']} events stored, {rep['missing']} seqs missing")
        for p in rep["problems"]:
            rs = ", ".join(f"{a}..{b}" for a, b in p["ranges"])
            print(f"{p['problem']}: {p['stream']}: {rs}")
    return 1 if poisoned else 0
