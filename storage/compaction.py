"""Compaction: small segments merged into larger ones without ever leaving a reader
without data.

A recorder flushing every ``flush_ms`` writes many small segments (one row each when
events are slower than the flush); every query then opens every file. Compaction
merges runs of adjacent segments of one stream into segments of up to ``max_rows``.

Guarantees:

- **Merged first, removed later.** The merged segment is written atomically (temp name,
  fsync, rename, directory fsync) and holds exactly the seqs its name says; the small
  segments it covers are removed only ``grace_s`` later. A reader therefore always finds
  every event in at least one segment: one that lists the directory sees the small ones
  or the merged one (a directory listing racing a rename *and* the removals could see
  neither, so the removals wait); one that opens a small segment just removed gets
  ENOENT — `catalog.query` and `history` re-list and retry then.
- **No double counting.** While both exist the catalog's views deduplicate on
  ``(mission_id, source, seq)``, and the history queryable reads only covering segments
  (`layout.split_covered`). After a crash between the steps `recover` (every writer's
  start) removes the covered ones. At the end of a pass each event is in one segment.
- **Never races the writer.** Only renamed segments are listed, and those are
  immutable; a segment being written is a temp file no listing matches. New seqs go to
  new names, so a merged name never collides with a segment the writer makes.
- **Never merges a bad segment, never keeps one in silence.** Every segment of the
  partitions a pass looks at gets `check.quick_check` (magic bytes, footer length); a
  stream holding one that fails, or one that cannot be read while merging, is left
  untouched and the file is in `CompactionReport.bad` with its reason (`imrisk compact`
  prints it and exits 1; `imrisk check --quarantine` moves it aside).
- **One compactor at a time.** A pass holds `segments.maintenance_lock`, so a recorder's
  background passes and ``imrisk compact`` never merge the same segments twice.

Cost: a pass reads and rewrites the segments it merges (a growing merged segment is
rewritten each time new small ones join it, until it reaches ``max_rows``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import pyarrow as pa

from imrisk.schemas.errors import StoreError
from imrisk.schemas.keys import EVENT_KINDS

from .layout import SegmentRef, list_segments, mission_dir, segment_name, split_covered, store_dir
from .check import quick_check
from .segments import fsync_dir, maintenance_lock, read_segment, remove_covered, write_segment

log = logging.getLogger("imrisk.storage.compaction")

__all__ = ["CompactionPolicy", "CompactionReport", "compact", "compact_store", "partitions"]


@dataclass(frozen=True)
class CompactionPolicy:
    """When and how far to compact.

    A stream (mission, kind, source) is compacted when it has at least ``min_files``
    segments below ``max_rows`` rows; its adjacent segments are merged into segments of
    up to ``max_rows``. The merged-away segments are removed ``grace_s`` after the merged
    one is renamed. ``every_s``: the recorder's interval between background passes
    (0 = no background passes; the recorder still compacts at close). ``nice``: the
    background passes' thread runs this much nicer (Linux: that thread alone; its segments
    are read on it, not on Arrow's pool), so a pass takes only CPU that the writer, a
    predictor and the router on the same cores leave (0 = as the recorder)."""

    every_s: float = 30.0
    min_files: int = 8
    max_rows: int = 100_000
    grace_s: float = 1.0
    nice: int = 10

    def __post_init__(self):
        for name, lo in (("every_s", 0.0), ("grace_s", 0.0)):
            if not getattr(self, name) >= lo:
                raise StoreError(f"must be >= {lo:g}", reason="bad_option", field=name, value=getattr(self, name))
        for name, lo in (("min_files", 2), ("max_rows", 2)):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < lo:
                raise StoreError(f"must be an integer >= {lo}", reason="bad_option", field=name, value=getattr(self, name))
        if type(self.nice) is not int or not 0 <= self.nice <= 19:
            raise StoreError("must be an integer in 0..19", reason="bad_option", field="nice", value=self.nice)


@dataclass
class CompactionReport:
    """What one pass did (segment counts are over the partitions it looked at)."""

    segments_before: int = 0
    segments_after: int = 0
    merged: list[SegmentRef] = field(default_factory=list)
    removed: list[Path] = field(default_factory=list)
    rows_rewritten: int = 0
    bad: dict[str, str] = field(default_factory=dict)  # segment path -> why it was left alone

    def as_dict(self) -> dict:
        return {"segments_before": self.segments_before, "segments_after": self.segments_after,
                "merged": len(self.merged), "removed": len(self.removed), "rows_rewritten": self.rows_rewritten,
                "bad": dict(self.bad)}


def partitions(store: str | Path, mission_id: str | None = None) -> list[tuple[str, str]]:
    """Every (kind, mission) directory of the store (optionally of one mission)."""
    out = set()
    for r in list_segments(store, mission_id=mission_id):
        out.add((r.kind, r.mission_id))
    return sorted(out)


def compact(store: str | Path, kind: str, mission_id: str, *, source: str | None = None,
            max_rows: int = 100_000, min_files: int = 2, compression: str = "zstd", remove_small: bool = True,
            crash_point: Callable[[str], None] | None = None, bad: dict[str, str] | None = None,
            kept: list[SegmentRef] | None = None) -> list[SegmentRef]:
    """Merge runs of adjacent segments below `max_rows` of each stream of (kind, mission)
    into segments of up to `max_rows` rows (runs of fewer than `min_files` are left).
    Returns the new segments.

    The merged segment is written (atomically) before the small ones are removed —
    right away with ``remove_small=True``, else by a later `remove_covered` (what
    `compact_store` does after its grace period). Segments already covered by a merged
    one are ignored. A stream with a bad segment (`check.quick_check`, or unreadable while
    merging) is left alone and the file recorded in `bad` (path -> reason). The caller
    holds `maintenance_lock` (`compact_store` does). ``kept``: the partition's segments not
    covered (`split_covered`), each already checked and its failures in `bad` (a pass
    lists a partition once for all its streams), instead of listing and checking here."""
    bad = {} if bad is None else bad
    if kind not in EVENT_KINDS:
        raise StoreError(f"must be one of {', '.join(EVENT_KINDS)}", reason="bad_option", field="kind", value=kind)
    checked = kept is not None
    if kept is None:
        kept = split_covered(list_segments(store, kind, mission_id)).kept
    refs = [r for r in kept if source is None or r.source == source]
    by_source: dict[str, list[SegmentRef]] = {}
    for r in refs:
        by_source.setdefault(r.source, []).append(r)
    made: list[SegmentRef] = []
    for src, rs in by_source.items():
        damaged = {} if checked else {str(r.path): why for r in rs if (why := quick_check(r.path))}
        if damaged or any(str(r.path) in bad for r in rs):
            bad.update(damaged)
            continue
        rs.sort(key=lambda r: r.first_seq)
        group: list[SegmentRef] = []

        def close_group():
            if len(group) >= min_files:
                try:
                    made.append(_merge(store, kind, mission_id, src, list(group), compression, crash_point,
                                       remove_small))
                except StoreError as err:
                    if err.reason not in ("corrupt_segment", "bad_segment"):
                        raise
                    bad[str(err.value) if err.reason == "corrupt_segment" else str(group[0].path)] = str(err)
            group.clear()

        for r in rs:
            if r.rows >= max_rows:
                close_group()
                continue
            if group and (r.first_seq != group[-1].last_seq + 1 or sum(g.rows for g in group) + r.rows > max_rows):
                close_group()
            group.append(r)
        close_group()
    return made


def _merge(store, kind, mission, source, group: list[SegmentRef], compression, crash_point,
           remove_small: bool) -> SegmentRef:
    tables = []
    for r in group:
        try:
            tables.append(read_segment(r.path, kind, use_threads=False))  # on the (low-priority) caller
        except StoreError as err:  # name the file (a schema error names a column)
            raise StoreError(str(err), reason="corrupt_segment", field="segment", value=str(r.path)) from None
    table = pa.concat_tables(tables)
    first, last = group[0].first_seq, group[-1].last_seq
    if table.num_rows != last - first + 1:
        raise StoreError("segments hold other rows than their names say", reason="bad_segment",
                         field="segment", value=str(group[0].path))
    path = mission_dir(store, kind, mission) / segment_name(source, first, last)
    write_segment(path, table, compression=compression, crash_point=crash_point)
    if remove_small:
        if crash_point:
            crash_point("before_remove_small")
        for r in group:
            r.path.unlink(missing_ok=True)
        fsync_dir(path.parent)
    return SegmentRef(kind, mission, source, first, last, path)


def _due_streams(kept: list[SegmentRef], policy: CompactionPolicy, min_files: int) -> list[str]:
    small: dict[str, int] = {}
    for r in kept:
        if r.rows < policy.max_rows:
            small[r.source] = small.get(r.source, 0) + 1
    return sorted(s for s, n in small.items() if n >= min_files)


def compact_store(store: str | Path, policy: CompactionPolicy = CompactionPolicy(), *,
                  only: Iterable[tuple[str, str]] | None = None, mission_id: str | None = None,
                  min_files: int | None = None, sleep: Callable[[float], None] = time.sleep,
                  crash_point: Callable[[str], None] | None = None) -> CompactionReport:
    """One compaction pass: every partition (or the (kind, mission) pairs in `only`, or
    one mission's), each stream that has ``min_files`` (default ``policy.min_files``)
    small segments. Holds `maintenance_lock` throughout (waits for another compactor),
    removes what an earlier crashed pass left covered, merges, waits ``policy.grace_s``,
    then removes the merged-away segments. Blocks for at least the grace period when
    it merged anything."""
    store = Path(store)
    need = policy.min_files if min_files is None else min_files
    report = CompactionReport()
    store_dir(store, field="store")
    with maintenance_lock(store):
        parts = sorted(set(only)) if only is not None else partitions(store, mission_id)
        for kind, mission in parts:
            refs = list_segments(store, kind, mission)
            report.segments_before += len(refs)
            report.bad.update({str(r.path): why for r in refs if (why := quick_check(r.path))})
            report.removed += remove_covered(store, kind=kind, mission_id=mission)
            # one listing and one check of the partition serve all its streams (a farm's
            # partition holds thousands of small segments of hundreds of streams)
            kept = split_covered(refs).kept
            for src in _due_streams(kept, policy, need):
                made = compact(store, kind, mission, source=src, max_rows=policy.max_rows, min_files=2,
                               remove_small=False, crash_point=crash_point, bad=report.bad, kept=kept)
                report.merged += made
                report.rows_rewritten += sum(r.rows for r in made)
        if report.merged:
            if policy.grace_s > 0:
                sleep(policy.grace_s)
            if crash_point:
                crash_point("before_remove_small")
            for kind, mission in sorted({(r.kind, r.mission_id) for r in report.merged}):
                report.removed += remove_covered(store, kind=kind, mission_id=mission)
        report.segments_after = sum(len(list_segments(store, k, m)) for k, m in parts)
    if report.bad:
        log.warning("compaction left %d bad segment(s) alone: %s; run `imrisk check --store %s --quarantine`",
                    len(report.bad), ", ".join(sorted(report.bad)), store)
    if report.merged:
        log.info("compacted %s: %d -> %d segments (%d merged, %d rows rewritten)", store, report.segments_before,
                 report.segments_after, len(report.merged), report.rows_rewritten)
    return report
