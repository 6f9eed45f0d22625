"""The compaction flags of ``imrisk compact`` and ``imrisk recorder``, defined once.

``compact`` names them ``--min-files``, ``--max-rows``, ``--grace-s``; the recorder prefixes
them (``--compact-min-files`` ...) and adds ``--compact-every-s`` and ``--compact-nice``. A bad value is a
ConfigError naming the flag the user typed (the policy itself names its field)."""

from __future__ import annotations

import argparse


def add_compaction_args(group, *, prefix: str = "", min_files: int, every_s: float | None = None) -> None:
    """Add the flags to ``group`` (a parser or an argument group). ``every_s``: also add
    ``--{prefix}every-s`` with that default (the recorder's background passes)."""
    if every_s is not None:
        group.add_argument(f"--{prefix}every-s", type=float, default=every_s, metavar="S",
                           help=f"seconds between background passes (default {every_s:g}; 0 = only at exit)")
        group.add_argument(f"--{prefix}nice", type=int, default=10, metavar="N",
                           help="run the background passes N nicer, 0..19, so the recorder's writer and a predictor "
                                "on the same cores go first (default 10; Linux)")
    at_exit = "; at exit: 2" if every_s is not None else ""
    group.add_argument(f"--{prefix}min-files", type=int, default=min_files, metavar="N",
                       help=f"merge a stream once it has N small segments (default {min_files}{at_exit})")
    group.add_argument(f"--{prefix}max-rows", type=int, default=100_000, metavar="N",
                       help="rows per merged segment at most; bigger segments are left alone (default 100000)")
    group.add_argument(f"--{prefix}grace-s", type=float, default=1.0, metavar="S",
                       help="keep merged-away segments this long for readers that listed them (default 1)")


def compaction_policy_from(args: argparse.Namespace, *, prefix: str = ""):
    """The flags as a CompactionPolicy (``every_s`` 0 when the command has no such flag)."""
    from imrisk.schemas.errors import ConfigError, StoreError
    from imrisk.storage.compaction import CompactionPolicy

    attr = prefix.replace("-", "_")
    values = {f: getattr(args, attr + f, 0.0 if f == "every_s" else None)
              for f in ("every_s", "min_files", "max_rows", "grace_s")}
    if hasattr(args, attr + "nice"):  # only the recorder's background passes have it; else the policy's
        values["nice"] = getattr(args, attr + "nice")
    try:
        return CompactionPolicy(**values)
    except StoreError as err:
        flag = f"--{prefix}{err.field.replace('_', '-')}"
        raise ConfigError(err.message, reason="bad_option", field=flag, value=err.value) from None
