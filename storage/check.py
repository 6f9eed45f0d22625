"""Verifying a store: every segment and recording, what is wrong with each, and moving a
bad file aside (`imrisk check --store S [--quarantine]`).

A **segment** (``events/<kind>/mission=<id>/part-*.parquet``) is checked for, in order:

- ``bad_name``: a file the views' glob ``part-*.parquet`` reads whose name does not say
  a stream and seq range (DuckDB would read it; imrisk's listing would not);
- ``no_magic``: no ``PAR1`` at both ends (truncated, or not Parquet);
- ``bad_footer``: the footer length or the footer itself cannot be read;
- ``no_kind`` / ``wrong_kind``: the ``imrisk.kind`` schema metadata is missing or is not
  the kind of its directory;
- ``bad_schema``: a required column of the kind's schema is missing or cannot be cast
  (older segments lacking a newer nullable column are fine: schema evolution);
- ``row_count``: the rows are not exactly the ``last_seq - first_seq + 1`` its name says;
- ``unreadable``: a data page cannot be decoded (the whole file is read);
- ``bad_seqs`` / ``wrong_mission`` / ``wrong_source``: its rows are not exactly the seqs,
  mission and source its name and directory say (a duplicate seq is ``bad_seqs``);
- ``overlap``: two segments of one stream hold some of the same seqs without one
  covering the other (never written by imrisk). A segment that another one *covers*
  (what a compaction merged, before its removal) is normal and not reported.

A **recording** (``recordings/*.mcap``): ``bad_name``, ``no_magic`` (no MCAP magic at the
start), ``truncated`` (no footer: a killed writer; its complete chunks are still
salvageable, the count is in the detail), ``corrupt_recording`` (damaged bytes, CRC),
``empty`` (no message at all).

`quick_check` is the cheap part (magic and footer length: 16 bytes read) that
`catalog.connect` and compaction run on every segment; `check_store` is everything.

Quarantine moves a bad file to ``<store>/quarantine/<its path in the store>`` (no glob
of the store reads there) and writes ``<that>.reason.json`` beside it (reason, detail,
original path, time). A quarantined segment's seqs are no longer "stored", so a
recorder started afterwards accepts them again when a publisher's cache re-sends them.
"""

from __future__ import annotations

import json
import os
import struct
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from imrisk.schemas.errors import StoreError
from imrisk.schemas.keys import EVENT_KINDS

from .layout import (SegmentRef, events_dir, list_segments, parse_recording_name, parse_segment_name, recordings_dir,
                     split_covered, store_dir)
from .segments import conform, fsync_dir

__all__ = ["Problem", "CheckReport", "quick_check", "check_segment", "check_recording", "check_store", "quarantine",
           "QUARANTINE_DIR"]

QUARANTINE_DIR = "quarantine"
_PAR1 = b"PAR1"
_MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class Problem:
    """One thing wrong with one file."""

    path: str
    reason: str
    detail: str

    def __str__(self) -> str:
        return f"{self.reason}: {self.path}: {self.detail}"


@dataclass
class CheckReport:
    segments: int = 0
    recordings: int = 0
    problems: list[Problem] | None = None

    def __post_init__(self):
        self.problems = self.problems or []

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict:
        return {"segments": self.segments, "recordings": self.recordings, "ok": self.ok,
                "problems": [asdict(p) for p in self.problems]}


def quick_check(path: Path) -> str | None:
    """What is wrong with a Parquet file from its first and last 8 bytes (None: nothing
    seen): ``no_magic`` or ``bad_footer``. Catches a truncated segment (its tail is gone)."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size < 12:
                return "no_magic"
            head = f.read(4)
            f.seek(size - 8)
            tail = f.read(8)
    except OSError:
        return "unreadable"
    if head != _PAR1 or tail[4:] != _PAR1:
        return "no_magic"
    (footer_len,) = struct.unpack("<I", tail[:4])
    if footer_len == 0 or footer_len > size - 12:
        return "bad_footer"
    return None


_QUICK_DETAIL = {"no_magic": "no PAR1 magic at both ends (truncated, or not Parquet)",
                 "bad_footer": "the footer length is impossible", "unreadable": "cannot be opened"}


def check_segment(ref: SegmentRef) -> list[Problem]:
    """Everything about one segment (see the module docstring); [] when it is sound."""
    path = str(ref.path)
    quick = quick_check(ref.path)
    if quick:
        return [Problem(path, quick, _QUICK_DETAIL[quick])]
    try:
        pf = pq.ParquetFile(ref.path)
        schema = pf.schema_arrow
        num_rows = pf.metadata.num_rows
    except (OSError, pa.ArrowException) as exc:
        return [Problem(path, "bad_footer", f"footer cannot be read ({exc})")]
    kind = (schema.metadata or {}).get(b"imrisk.kind")
    if kind is None:
        return [Problem(path, "no_kind", "no imrisk.kind in the schema metadata")]
    if kind.decode(errors="replace") != ref.kind:
        return [Problem(path, "wrong_kind", f"imrisk.kind is {kind.decode(errors='replace')!r}, "
                                            f"its directory says {ref.kind!r}")]
    try:
        conform(schema.empty_table(), ref.kind)
    except StoreError as err:
        return [Problem(path, "bad_schema", str(err))]
    if num_rows != ref.rows:
        return [Problem(path, "row_count", f"{num_rows} rows, its name says {ref.rows} "
                                           f"(seqs {ref.first_seq}..{ref.last_seq})")]
    try:
        table = pq.read_table(ref.path)
    except (OSError, pa.ArrowException) as exc:
        return [Problem(path, "unreadable", f"data cannot be decoded ({exc})")]
    out = []
    seqs = sorted(table.column("seq").to_pylist())
    if seqs != list(range(ref.first_seq, ref.last_seq + 1)):
        out.append(Problem(path, "bad_seqs", f"its seqs are not exactly {ref.first_seq}..{ref.last_seq}, each once"))
    for col, want, reason in (("mission_id", ref.mission_id, "wrong_mission"), ("source", ref.source, "wrong_source")):
        others = pc.unique(table.column(col)).to_pylist()
        if others != [want]:
            out.append(Problem(path, reason, f"{col} values {sorted(map(str, others))[:3]}, expected {want!r}"))
    return out


def check_recording(path: Path) -> list[Problem]:
    """Everything about one MCAP recording; [] when it is sound."""
    from .mcap_log import in_use, salvage_recording

    p = str(path)
    if parse_recording_name(path.name) is None:
        return [Problem(p, "bad_name", "not <mission>.mcap or <mission>+<n>.mcap")]
    if in_use(path):  # a live recorder's part: no footer yet (maybe not even a header on disk), by design
        return []
    try:
        with open(path, "rb") as f:
            head = f.read(len(_MCAP_MAGIC))
    except OSError as exc:
        return [Problem(p, "unreadable", str(exc))]
    if head != _MCAP_MAGIC:
        return [Problem(p, "no_magic", "no MCAP magic at the start")]

    n = 0
    try:
        for _ in salvage_recording(path):
            n += 1
    except StoreError as err:
        if err.reason == "truncated" and n == 0:
            return [Problem(p, "empty", "no complete message (a writer killed before its first chunk)")]
        if err.reason == "truncated":
            return [Problem(p, "truncated", f"no footer (a killed writer); {n} messages salvageable")]
        return [Problem(p, "corrupt_recording", f"{err} after {n} messages")]
    if n == 0:
        return [Problem(p, "empty", "no message")]
    return []


def _stray_segments(store: Path) -> list[Path]:
    """Files the views' glob reads that `list_segments` does not (names that do not parse)."""
    out = []
    for kind in EVENT_KINDS:
        d = events_dir(store, kind)
        if d.is_dir():
            out += [f for f in d.glob("mission=*/part-*.parquet") if parse_segment_name(f.name) is None]
    return sorted(out)


def check_store(store: str | Path, *, progress: bool = False) -> CheckReport:
    """Check every segment and recording of `store`."""
    store = Path(store)
    store = store_dir(store)
    rep = CheckReport()
    refs = list_segments(store)
    cover = split_covered(refs)
    rep.segments = len(refs)
    recs = sorted(recordings_dir(store).glob("*.mcap")) if recordings_dir(store).is_dir() else []
    rep.recordings = len(recs)
    items: list = [("stray", f) for f in _stray_segments(store)] + [("segment", r) for r in refs] + \
                  [("recording", f) for f in recs]
    if progress:
        from tqdm import tqdm
        items = tqdm(items, desc="check", unit="file")
    for what, item in items:
        if what == "stray":
            rep.problems.append(Problem(str(item), "bad_name", "read by the views' glob, but the name says no "
                                                               "stream and seq range"))
        elif what == "segment":
            rep.problems += check_segment(item)
        else:
            rep.problems += check_recording(item)
    for a, b in cover.overlapping:
        rep.problems.append(Problem(str(b.path), "overlap", f"holds some seqs of {a.path.name} too"))
    return rep


def quarantine(store: str | Path, problems: list[Problem], *, clock=time.time_ns) -> list[Path]:
    """Move each file a problem names to ``<store>/quarantine/<relative path>`` with a
    ``.reason.json`` beside it; returns the new paths. A file already gone is skipped."""
    store = Path(store).resolve()
    by_path: dict[str, list[Problem]] = {}
    for p in problems:
        by_path.setdefault(p.path, []).append(p)
    moved = []
    for path, probs in by_path.items():
        src = Path(path).resolve()
        if not src.exists():
            continue
        try:
            rel = src.relative_to(store)
        except ValueError:
            raise StoreError("not inside the store", reason="bad_path", field="path", value=path) from None
        dest = store / QUARANTINE_DIR / rel
        n = 1
        while dest.exists():
            dest = store / QUARANTINE_DIR / rel.with_name(f"{rel.name}.{n}")
            n += 1
        dest.parent.mkdir(parents=True, exist_ok=True)
        reason = {"path": str(rel), "problems": [asdict(p) | {"path": str(rel)} for p in probs],
                  "quarantined_at_ns": clock()}
        dest.with_name(dest.name + ".reason.json").write_text(json.dumps(reason, indent=1) + "\n")
        os.replace(src, dest)
        fsync_dir(src.parent)
        fsync_dir(dest.parent)
        moved.append(dest)
    return moved
