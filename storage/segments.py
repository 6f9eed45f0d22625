"""Parquet segments: immutable files of accepted events, written so a crash leaves the
whole segment or nothing.

Guarantees:

- **Atomic segments.** A segment is written to ``.<name>.tmp`` (no glob matches it),
  flushed and fsynced, renamed with `os.replace`, and its directory fsynced. After a
  crash at any instant the store holds the whole segment or nothing of it; `recover`
  (run by every `SegmentWriter` at start) removes leftover temp files.
- **Names are the truth about seqs.** A segment holds exactly the seqs
  ``first_seq..last_seq`` of one stream (mission, kind, source), each once: the writer
  sorts each buffer and splits it into contiguous runs. So `stored_streams` rebuilds
  "what is stored" from file names alone, and the recorder seeds its dedupe from it.
- **Durable means renamed.** `SegmentWriter.flush` returns the segments that became
  durable; an event is *stored* only once its segment is in that list.
- **Covered segments.** Compaction (`compaction`) writes a merged segment before it
  removes the small ones it merged; until then (or after a crash in between) both
  exist. `recover` deletes segments whose seq range another segment of the same stream
  covers (`layout.split_covered`); readers read only the covering ones or deduplicate.
- **One maintainer at a time.** `recover` and compaction passes hold
  `maintenance_lock` (an flock on ``<store>/.maintenance.lock``, released by the kernel
  when its holder dies), so a recorder starting beside an ``imrisk compact`` never
  deletes the temp file the compaction is writing.
- **Schema evolution.** `read_segment` conforms an older segment to the current schema
  (missing nullable columns become nulls); DuckDB views use ``union_by_name``.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from imrisk.schemas.codec import arrow_schema, to_table
from imrisk.schemas.errors import StoreError
from imrisk.schemas.events import Event
from imrisk.schemas.intake import MAX_SEQ_JUMP, SeqTracker
from imrisk.schemas.onerow import ENVELOPE, event_of_values, table_of_events, table_of_rows

from .layout import SegmentRef, list_segments, mission_dir, segment_name, split_covered, temp_path

log = logging.getLogger("imrisk.storage.segments")

__all__ = ["SegmentWriter", "write_segment", "SMALL_ROWS", "read_segment", "conform", "recover", "CrashCleanup", "remove_covered",
           "maintenance_lock", "stored_streams", "StreamCoverage", "seed_tracker", "seq_coverage", "fsync_dir"]

LOCK_NAME = ".maintenance.lock"


def fsync_dir(path: Path) -> None:
    """fsync a directory so a rename or create inside it is durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _mkdirs(path: Path) -> None:
    """mkdir -p, fsyncing each parent of a directory this call created."""
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        try:
            d.mkdir()
        except FileExistsError:
            pass
        fsync_dir(d.parent)


SMALL_ROWS = 1024
"""A segment of fewer rows is written *small*: snappy, without column statistics or
dictionary pages. A recorder flushing many streams every ``flush_ms`` writes mostly such
segments, and there the statistics and dictionaries make the file larger and the write
dearer, while no reader skips a row group of a few rows anyway (measured on 2-10-row
Detections, Outcomes and Predictions, fsync included: 15-40 % less CPU a segment and
5.3-7.3 KB against 8.2-10.2 KB). Compaction merges them into segments of up to its
``max_rows``, and those of `SMALL_ROWS` or more are written with ``compression`` and
full statistics."""
_SMALL = {"compression": "snappy", "write_statistics": False, "use_dictionary": False}


def write_segment(path: Path, table: pa.Table, *, compression: str = "zstd",
                  crash_point: Callable[[str], None] | None = None, small_rows: int = SMALL_ROWS,
                  sync_dir: bool = True) -> Path:
    """Write `table` to `path` atomically (temp name, fsync, rename, fsync dir); a table
    of fewer than `small_rows` rows is written small (see `SMALL_ROWS`). ``sync_dir=False``:
    the rename is durable only once the caller fsyncs the directory (`SegmentWriter.flush`
    does, once per directory for all the segments of a flush)."""
    path = Path(path)
    _mkdirs(path.parent)
    tmp = temp_path(path)
    opts = _SMALL if table.num_rows < small_rows else {"compression": compression}
    try:
        with open(tmp, "wb") as f:
            pq.write_table(table, f, **opts)
            f.flush()
            if crash_point:
                crash_point("before_fsync")
            os.fsync(f.fileno())
        if crash_point:
            crash_point("before_rename")
        os.replace(tmp, path)
        if sync_dir:
            fsync_dir(path.parent)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise StoreError(f"cannot write segment: {exc}", reason="write_failed", field="segment", value=str(path)) from None
    return path


def conform(table: pa.Table, kind: str) -> pa.Table:
    """A table of an older (or equal) schema of `kind` → exactly `arrow_schema(kind)`.

    Missing nullable columns are filled with nulls; a missing required column or a type
    that cannot be cast raises StoreError."""
    want = arrow_schema(kind)
    if table.schema.equals(want, check_metadata=False):
        return table.replace_schema_metadata(want.metadata)
    cols = []
    for f in want:
        i = table.schema.get_field_index(f.name)
        if i < 0:
            if not f.nullable:
                raise StoreError(f"a stored {kind} lacks required column", reason="bad_segment", field=f.name, value=None)
            cols.append(pa.nulls(table.num_rows, f.type))
        else:
            try:
                cols.append(table.column(i).cast(f.type))
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
                raise StoreError(f"cannot cast to {f.type}: {exc}", reason="bad_segment", field=f.name,
                                 value=str(table.schema.field(i).type)) from None
    return pa.Table.from_arrays(cols, schema=want)


def read_segment(path: Path, kind: str, *, use_threads: bool = True) -> pa.Table:
    """One segment, conformed to the current schema of `kind`; StoreError names a bad file.
    ``use_threads=False``: decoded on the calling thread only (not Arrow's CPU pool)."""
    try:  # the file itself (`ParquetFile`): half the cost of `read_table`'s dataset for a small segment
        with pq.ParquetFile(path) as f:
            table = f.read(use_threads=use_threads)
    except (OSError, pa.ArrowException) as exc:
        raise StoreError(f"unreadable segment ({exc})", reason="corrupt_segment", field="segment", value=str(path)) from None
    return conform(table, kind)


# ----------------------------------------------------------------------------- recovery

@dataclass
class CrashCleanup:
    """What `recover` cleaned up."""

    temp_files: list[Path] = field(default_factory=list)
    covered_segments: list[Path] = field(default_factory=list)
    overlapping: list[tuple[Path, Path]] = field(default_factory=list)


@contextlib.contextmanager
def maintenance_lock(store: str | Path, *, blocking: bool = True):
    """Hold the store's maintenance lock (recover, compaction) across processes; yields
    True when held, False if ``blocking=False`` and another process holds it."""
    path = Path(store) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise StoreError(f"cannot open the store's lock file: {exc.strerror}", reason="bad_store", field="lock",
                         value=str(path)) from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def remove_covered(store: str | Path, *, kind: str | None = None, mission_id: str | None = None) -> list[Path]:
    """Delete every segment whose seq range a wider segment of the same stream holds
    (what a compaction merged); returns the deleted paths. The caller holds
    `maintenance_lock` or is the compaction that made the covering segments."""
    removed: list[Path] = []
    dirs = set()
    for ref, _by in split_covered(list_segments(store, kind, mission_id)).covered:
        ref.path.unlink(missing_ok=True)
        removed.append(ref.path)
        dirs.add(ref.path.parent)
    for d in dirs:
        fsync_dir(d)
    return removed


def recover(store: str | Path) -> CrashCleanup:
    """Make the store consistent after a crash: delete temp files (never renamed, so never
    durable), and delete segments whose seq range is covered by a (compacted) segment of
    the same stream. Partial overlaps (not produced by imrisk) are reported, not touched.

    Holds `maintenance_lock`; if another process holds it (a compaction is running), it
    does nothing — that process is making the store consistent — and says so in the log."""
    store = Path(store)
    rec = CrashCleanup()
    if not store.is_dir():
        return rec
    with maintenance_lock(store, blocking=False) as held:
        if not held:
            log.info("store %s is being maintained by another process: recovery skipped", store)
            return rec
        events = store / "events"
        if events.is_dir():
            for tmp in events.glob("*/mission=*/.*.tmp"):
                try:
                    tmp.unlink()
                    rec.temp_files.append(tmp)
                except FileNotFoundError:
                    pass
        cover = split_covered(list_segments(store))
        for a, b in cover.overlapping:
            log.warning("segments overlap: %s and %s", a.path, b.path)
        rec.overlapping = [(a.path, b.path) for a, b in cover.overlapping]
        rec.covered_segments = remove_covered(store)
    if rec.temp_files or rec.covered_segments:
        log.info("recovered store %s: removed %d temp files, %d covered segments", store,
                 len(rec.temp_files), len(rec.covered_segments))
    return rec


@dataclass(frozen=True)
class StreamCoverage:
    """What the store holds of one stream: every seq ≤ last_seq except the `missing`
    ranges ``((lo, hi), ...)``, inclusive.

    ``poisoned``: stored seq ranges beyond the stream's seq window (more than
    `intake.MAX_SEQ_JUMP` past what precedes them, e.g. a forged seq 2**62 stored before
    the window existed). They are not part of the stream's bookkeeping: ``last_seq`` and
    ``missing`` describe the stream below them, so a recorder seeded from this store
    keeps accepting the real stream and never tracks a gap of 10**18 seqs.
    """

    stream: str
    last_seq: int
    missing: tuple[tuple[int, int], ...]
    count: int
    poisoned: tuple[tuple[int, int], ...] = ()

    @property
    def missing_count(self) -> int:
        return sum(b - a + 1 for a, b in self.missing)

    def holds(self, seq: int) -> bool:
        """Is `seq` of this stream stored?"""
        if any(a <= seq <= b for a, b in self.poisoned):
            return True
        return 1 <= seq <= self.last_seq and not any(a <= seq <= b for a, b in self.missing)


def stored_streams(store: str | Path, mission_id: str | None = None,
                   max_jump: int = MAX_SEQ_JUMP) -> dict[str, StreamCoverage]:
    """Per stream (``mission/kind/source``): highest stored seq and the seq ranges below
    it that are not stored, from segment names alone (no file is opened). Memory is per
    segment, never per missing seq."""
    ranges: dict[str, list[tuple[int, int]]] = {}
    for ref in list_segments(store, mission_id=mission_id):
        ranges.setdefault(ref.stream, []).append((ref.first_seq, ref.last_seq))
    out = {}
    for stream, rs in ranges.items():
        rs.sort()
        missing: list[tuple[int, int]] = []
        poisoned: list[tuple[int, int]] = []
        nxt, count = 1, 0
        for a, b in rs:
            if poisoned or a - nxt > max_jump:
                poisoned.append((a, b))
                continue
            if a > nxt:
                missing.append((nxt, a - 1))
            count += max(0, b + 1 - max(a, nxt))
            nxt = max(nxt, b + 1)
        out[stream] = StreamCoverage(stream, nxt - 1, tuple(missing), count, tuple(poisoned))
    return out


def seed_tracker(tracker: SeqTracker, store: str | Path, mission_id: str | None = None) -> dict[str, StreamCoverage]:
    """Seed an Intake's SeqTracker with what is stored, so a re-delivered or replayed
    event already in the store is dropped as a duplicate and a missing one is accepted.
    Poisoned ranges (see `StreamCoverage`) are left out and logged."""
    cov = stored_streams(store, mission_id, tracker.max_jump)
    for c in cov.values():
        if c.last_seq >= 1 or c.missing:
            tracker.seed(c.stream, c.last_seq, c.missing)
        if c.poisoned:
            log.warning("stream %s holds seqs beyond its seq window (%s): left out of its bookkeeping",
                        c.stream, ", ".join(f"{a}..{b}" for a, b in c.poisoned[:3]))
    return cov


def seq_coverage(store: str | Path, mission_id: str | None = None, max_jump: int = MAX_SEQ_JUMP) -> dict:
    """What `imrisk check` reports: per stream its coverage, and the problems found.

    → ``{"streams": n, "events": n, "missing": n, "problems": [{"stream", "problem",
    "ranges"}...]}`` with problem ``gap`` (seqs missing below the last one) or
    ``poisoned`` (seqs stored beyond the stream's seq window). From names only."""
    cov = stored_streams(store, mission_id, max_jump)
    problems = []
    for c in sorted(cov.values(), key=lambda c: c.stream):
        if c.poisoned:
            problems.append({"stream": c.stream, "problem": "poisoned", "ranges": [list(r) for r in c.poisoned[:10]],
                             "segments": len(c.poisoned)})
        if c.missing:
            problems.append({"stream": c.stream, "problem": "gap", "ranges": [list(r) for r in c.missing[:10]],
                             "missing": c.missing_count})
    return {"streams": len(cov), "events": sum(c.count for c in cov.values()),
            "missing": sum(c.missing_count for c in cov.values()), "problems": problems}


# ----------------------------------------------------------------------------- writer

def _runs(table: pa.Table) -> list[tuple[str, str, int, int, pa.Table]]:
    """Rows of one kind → (mission, source, first_seq, last_seq, rows) per contiguous run,
    sorted by stream then seq (a late arrival that filled a gap splits a run)."""
    if table.num_rows == 0:
        return []
    order = pc.sort_indices(table, sort_keys=[("mission_id", "ascending"), ("source", "ascending"), ("seq", "ascending")])
    t = table.take(order)
    seq = t.column("seq").to_numpy().astype(np.int64)
    key = pc.binary_join_element_wise(t.column("mission_id"), t.column("source"), "\x00")
    codes = pc.dictionary_encode(key).combine_chunks().indices.to_numpy()
    same_stream = codes[1:] == codes[:-1]
    dup = same_stream & (seq[1:] == seq[:-1])
    if dup.any():
        i = int(np.argmax(dup)) + 1
        raise StoreError("the same seq twice in one buffer", reason="duplicate", field="seq", value=int(seq[i]))
    cut = np.flatnonzero(~(same_stream & (seq[1:] == seq[:-1] + 1))) + 1
    bounds = [0, *cut.tolist(), t.num_rows]
    missions, sources = t.column("mission_id"), t.column("source")
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        out.append((missions[a].as_py(), sources[a].as_py(), int(seq[a]), int(seq[b - 1]), t.slice(a, b - a)))
    return out


_SOURCE, _MISSION = ENVELOPE.index("source"), ENVELOPE.index("mission_id")  # in a row's values


@dataclass
class _Stream:
    n: int
    since: float


class SegmentWriter:
    """Buffers accepted events per (kind, mission, source) and writes segments.

    Events come one at a time (`add`) or as Arrow rows of the contract schema
    (`add_table`, any mix of streams of one kind: no Python object per row). A stream's
    rows are written when it holds `flush_events` of them or its oldest is `flush_ms`
    old, whichever comes first — when the owner calls `flush(due_only=True)` (the
    recorder's flusher thread does, every few ms) — or on `flush()`. With
    ``write_threads`` > 1, a flush of at least ``parallel_from`` segments (many streams
    due at once, as in a farm) writes them from that many threads, so their fsyncs share
    the file system's journal commits (measured on ext4 here: 300 small segments 6.3 →
    0.4 ms each with 4 threads); a flush of fewer is written by one thread (with few
    streams, quicker flushes would only mean more and smaller segments). Each segment is
    still fsynced, renamed and its directory fsynced before it counts.
    Thread-safe: `add`/`add_table` may be called from any thread; flushes are serialised.

    ``max_segments_per_s`` (0: none) bounds how many segments aged streams cost: with more
    than ``max_segments_per_s * flush_ms / 1000`` streams buffered, a stream is due by age
    only once its oldest row is ``1000 * streams / max_segments_per_s`` ms old (a farm's
    hundreds of streams, a few rows each: fewer, larger segments; a small segment costs
    about the same CPU whatever its rows). Full streams (`flush_events`) are due at once.

    The caller must not add the same (stream, seq) twice (the recorder's Intake dedupes);
    a duplicate within one buffer raises StoreError.
    """

    def __init__(self, store: str | Path, *, flush_events: int = 1000, flush_ms: float = 500.0,
                 compression: str = "zstd", clock: Callable[[], float] = time.monotonic,
                 crash_point: Callable[[str], None] | None = None, write_threads: int = 1,
                 parallel_from: int = 16, max_segments_per_s: float = 0.0):
        if flush_events < 1:
            raise StoreError("must be >= 1", reason="bad_option", field="flush_events", value=flush_events)
        if flush_ms < 0:
            raise StoreError("must be >= 0", reason="bad_option", field="flush_ms", value=flush_ms)
        if not max_segments_per_s >= 0:
            raise StoreError("must be >= 0", reason="bad_option", field="max_segments_per_s", value=max_segments_per_s)
        self.max_segments_per_s = max_segments_per_s
        if write_threads < 1:
            raise StoreError("must be >= 1", reason="bad_option", field="write_threads", value=write_threads)
        self.store = Path(store)
        self.flush_events, self.flush_ms = flush_events, flush_ms
        self.compression, self.clock, self.crash_point = compression, clock, crash_point
        self.write_threads, self.parallel_from = write_threads, parallel_from
        self._events: dict[str, list[Event]] = {}  # kind → events added one by one
        self._rows: dict[str, list[Sequence]] = {}  # kind → rows' values added (`add_rows`)
        self._tables: dict[str, list[pa.Table]] = {}  # kind → Arrow rows (any streams)
        self._streams: dict[tuple[str, str, str], _Stream] = {}
        self._buf_lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._pool = None
        self.segments_written = 0
        self.events_written = 0
        self.recovery = recover(self.store)

    def _count(self, kind: str, mission: str, source: str, n: int) -> bool:
        key = (kind, mission, source)
        st = self._streams.get(key)
        if st is None:
            st = self._streams[key] = _Stream(0, self.clock())
        st.n += n
        return st.n >= self.flush_events

    def add(self, event: Event) -> bool:
        """Buffer one event; True if its stream's buffer is now full (flush it soon)."""
        with self._buf_lock:
            self._events.setdefault(event.KIND, []).append(event)
            return self._count(event.KIND, event.mission_id, event.source, 1)

    def add_rows(self, kind: str, rows: Sequence[Sequence]) -> bool:
        """Buffer rows of `kind` as their values in column order (`onerow.trusted_row`: a
        recorder's one-event payloads, never made events); made a table when flushed, as
        events are. True if a stream's buffer is now full."""
        full = False
        with self._buf_lock:
            self._rows.setdefault(kind, []).extend(rows)
            for r in rows:
                full |= self._count(kind, r[_MISSION], r[_SOURCE], 1)
        return full

    def add_table(self, kind: str, table: pa.Table | pa.RecordBatch) -> bool:
        """Buffer Arrow rows of `kind` (its contract schema, any streams); True if a
        stream's buffer is now full."""
        if isinstance(table, pa.RecordBatch):
            table = pa.Table.from_batches([table])
        if table.num_rows == 0:
            return False
        missions, sources = table.column("mission_id").to_pylist(), table.column("source").to_pylist()
        per: dict[tuple[str, str], int] = {}
        for k in zip(missions, sources):
            per[k] = per.get(k, 0) + 1
        full = False
        with self._buf_lock:
            self._tables.setdefault(kind, []).append(table)
            for (m, s), n in per.items():
                full |= self._count(kind, m, s, n)
        return full

    def pending(self) -> int:
        with self._buf_lock:
            return sum(st.n for st in self._streams.values())

    def due(self) -> bool:
        now = self.clock()
        with self._buf_lock:
            age_ms = self.age_ms()
            return any(self._is_due(st, now, age_ms) for st in self._streams.values())

    def age_ms(self) -> float:
        """How old a stream's oldest row must be for it to be due by age now: ``flush_ms``,
        or more with many streams buffered (``max_segments_per_s``)."""
        if self.max_segments_per_s <= 0:
            return self.flush_ms
        return max(self.flush_ms, 1000.0 * len(self._streams) / self.max_segments_per_s)

    def _is_due(self, st: _Stream, now: float, age_ms: float) -> bool:
        return st.n >= self.flush_events or (now - st.since) * 1000.0 >= age_ms

    def buffered(self, kind: str, mission_id: str) -> list[Event]:
        """Events of (kind, mission) not yet durable (a copy)."""
        from imrisk.schemas.codec import from_table
        with self._buf_lock:
            evs = [e for e in self._events.get(kind, ()) if e.mission_id == mission_id]
            evs += [event_of_values(kind, r) for r in self._rows.get(kind, ()) if r[_MISSION] == mission_id]
            tabs = list(self._tables.get(kind, ()))
        for t in tabs:
            t = t.filter(pc.equal(t.column("mission_id"), mission_id))
            evs += from_table(t, kind)
        return evs

    def _take(self, kinds_streams: dict[str, set[tuple[str, str]]], everything: set[str]) -> dict[str, pa.Table]:
        """Remove the rows of the chosen streams from the buffers → one table per kind."""
        out: dict[str, pa.Table] = {}
        for kind, streams in kinds_streams.items():
            evs = self._events.pop(kind, [])
            rows = self._rows.pop(kind, [])
            tabs = self._tables.pop(kind, [])
            if kind not in everything:  # keep the events and rows of streams not chosen
                keep = [e for e in evs if (e.mission_id, e.source) not in streams]
                evs = [e for e in evs if (e.mission_id, e.source) in streams]
                if keep:
                    self._events[kind] = keep
                keep = [r for r in rows if (r[_MISSION], r[_SOURCE]) not in streams]
                rows = [r for r in rows if (r[_MISSION], r[_SOURCE]) in streams]
                if keep:
                    self._rows[kind] = keep
            parts = (([table_of_events(evs) or to_table(evs)] if evs else []) + ([table_of_rows(kind, rows)] if rows else [])
                     + tabs)
            if not parts:
                continue
            t = pa.concat_tables(parts) if len(parts) > 1 else parts[0]
            if kind not in everything and tabs:
                key = pc.binary_join_element_wise(t.column("mission_id"), t.column("source"), "\x00")
                mask = pc.is_in(key, value_set=pa.array([f"{m}\x00{s}" for m, s in streams], pa.string()))
                rest = t.filter(pc.invert(mask))
                t = t.filter(mask)
                if rest.num_rows:
                    self._tables[kind] = [rest]
            if t.num_rows:
                out[kind] = t
            for m, s in streams:
                self._streams.pop((kind, m, s), None)
        return out

    def _put_back(self, kind: str, table: pa.Table) -> None:
        with self._buf_lock:
            self._tables.setdefault(kind, []).insert(0, table)
            per: dict[tuple[str, str], int] = {}
            for k in zip(table.column("mission_id").to_pylist(), table.column("source").to_pylist()):
                per[k] = per.get(k, 0) + 1
            for (m, s), n in per.items():
                self._count(kind, m, s, n)

    def flush(self, *, due_only: bool = False, kind: str | None = None, mission_id: str | None = None) -> list[SegmentRef]:
        """Write buffered events (all, or only full/aged streams, or one kind/mission)
        and return the segments that are now durable. On a write error the rows not
        written stay buffered and StoreError is raised."""
        with self._write_lock:
            now = self.clock()
            with self._buf_lock:
                chosen: dict[str, set[tuple[str, str]]] = {}
                age_ms = self.age_ms()
                for (k, m, s), st in self._streams.items():
                    if (not due_only or self._is_due(st, now, age_ms)) and (kind is None or k == kind) \
                            and (mission_id is None or m == mission_id):
                        chosen.setdefault(k, set()).add((m, s))
                everything = {k for k, ss in chosen.items()
                              if len(ss) == sum(1 for (kk, _, _) in self._streams if kk == k)}
                taken = self._take(chosen, everything)
            runs = []
            for k, t in taken.items():
                try:
                    runs += [(k, *r) for r in _runs(t)]
                except StoreError:
                    self._put_back(k, t)
                    raise
            if not runs:
                return []
            if len(runs) < max(2, self.parallel_from) or self.write_threads == 1:
                results = []
                for r in runs:
                    try:
                        results.append(self._write_run(*r))
                    except BaseException as exc:
                        results.append(exc)
            else:
                if self._pool is None:
                    from concurrent.futures import ThreadPoolExecutor
                    self._pool = ThreadPoolExecutor(self.write_threads, thread_name_prefix="segment-write")
                futs = [self._pool.submit(self._write_run, *r) for r in runs]
                results = []
                for f in futs:
                    try:
                        results.append(f.result())
                    except BaseException as exc:
                        results.append(exc)
            done = [r for r in results if isinstance(r, SegmentRef)]
            failed = [(run, r) for run, r in zip(runs, results) if not isinstance(r, SegmentRef)]
            # group commit: the renames of this flush made durable once per directory (a
            # flush of many streams of one mission and kind shares one), before any is returned
            for d in dict.fromkeys(r.path.parent for r in done):
                try:
                    fsync_dir(d)
                except OSError as exc:  # the segments are in place; their durability is not known
                    raise StoreError(f"cannot sync the segments' directory: {exc}", reason="write_failed",
                                     field="segment", value=str(d)) from None
            self.segments_written += len(done)
            self.events_written += sum(r.rows for r in done)
            if failed:
                for run, _ in failed:  # not durable: buffered again
                    self._put_back(run[0], run[5])
                raise failed[0][1]
            return done

    def _write_run(self, kind: str, mission: str, source: str, first: int, last: int, rows: pa.Table) -> SegmentRef:
        path = mission_dir(self.store, kind, mission) / segment_name(source, first, last)
        if path.exists():
            raise StoreError("segment exists already (were these seqs stored twice?)", reason="duplicate",
                             field="segment", value=str(path))
        write_segment(path, rows.replace_schema_metadata(arrow_schema(kind).metadata), compression=self.compression,
                      crash_point=self.crash_point, sync_dir=False)  # `flush` syncs the directory
        return SegmentRef(kind, mission, source, first, last, path)

    def close(self) -> None:
        """Stop the write threads (buffered rows stay buffered; flush first)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
