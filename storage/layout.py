"""Where things live in a store directory (one place for every path).

    <store>/events/<kind>/mission=<id>/part-<source>-<first_seq>-<last_seq>.parquet
    <store>/recordings/<mission>.mcap            first recorder incarnation of a mission
    <store>/recordings/<mission>+<n>.mcap        later parts (n = 1, 2, ...): a later recorder
                                                 incarnation (an MCAP file cannot be appended
                                                 to after a crash), or a part that reached the
                                                 recorder's ``mcap_part_bytes``
    <store>/.maintenance.lock                    flock of recovery/compaction (`segments.maintenance_lock`)

Parquet rows are exactly the wire schema of their kind (`imrisk.schemas.arrow_schema`);
the hive partition column `mission` repeats `mission_id` (always a string).
A segment's name states the seqs it holds: every seq in ``[first_seq, last_seq]`` of its
stream (mission, kind, source), each once — the writer splits non-contiguous runs.
Temporary files end in `.tmp` and start with `.`, so no glob below matches them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from imrisk.schemas.errors import StoreError
from imrisk.schemas.keys import EVENT_KINDS, check_id

__all__ = ["store_dir", "events_dir", "mission_dir", "segment_glob", "segment_name", "parse_segment_name", "SegmentRef",
           "list_segments", "Cover", "split_covered", "temp_path", "recordings_dir", "recording_path", "recording_paths",
           "next_recording_path", "parse_recording_name"]

_SEGMENT = re.compile(r"^part-(?P<source>[A-Za-z0-9._-]{1,64})-(?P<first>\d{12,})-(?P<last>\d{12,})\.parquet$")
_RECORDING = re.compile(r"^(?P<mission>[A-Za-z0-9._-]{1,64})(?:\+(?P<n>\d+))?\.mcap$")


def store_dir(store: str | Path, *, create: bool = False, field: str = "--store") -> Path:
    """`store` as a usable store directory, or StoreError naming it: ``no_store`` (absent and
    not `create`), ``not_a_directory`` (a file, or a path under a file), ``no_access``
    (no permission to list, or with `create` to write, it) or ``bad_store``."""
    import os

    p = Path(store)
    if create:
        try:
            p.mkdir(parents=True, exist_ok=True)
        except FileExistsError:
            raise StoreError("is a file, not a directory", reason="not_a_directory", field=field,
                             value=str(store)) from None
        except NotADirectoryError:
            raise StoreError("a parent of it is a file", reason="not_a_directory", field=field, value=str(store)) from None
        except PermissionError:
            raise StoreError("cannot be created here (permission denied)", reason="no_access", field=field,
                             value=str(store)) from None
        except OSError as exc:
            raise StoreError(f"cannot be created: {exc.strerror}", reason="bad_store", field=field,
                             value=str(store)) from None
    if not p.is_dir():
        if p.exists():
            raise StoreError("is a file, not a directory", reason="not_a_directory", field=field, value=str(store))
        if any(q.exists() and not q.is_dir() for q in p.parents):
            raise StoreError("a parent of it is a file", reason="not_a_directory", field=field, value=str(store))
        raise StoreError("no such store directory", reason="no_store", field=field, value=str(store))
    if not os.access(p, os.R_OK | os.X_OK | (os.W_OK if create else 0)):
        raise StoreError("permission denied", reason="no_access", field=field, value=str(store))
    return p


def events_dir(store: str | Path, kind: str) -> Path:
    return Path(store) / "events" / kind


def mission_dir(store: str | Path, kind: str, mission_id: str) -> Path:
    return events_dir(store, kind) / f"mission={check_id('mission_id', mission_id)}"


def segment_glob(store: str | Path, kind: str, mission_id: str | None = None) -> str:
    m = "*" if mission_id is None else check_id("mission_id", mission_id)
    return str(events_dir(store, kind) / f"mission={m}" / "part-*.parquet")


def segment_name(source: str, first_seq: int, last_seq: int) -> str:
    return f"part-{check_id('source', source)}-{first_seq:012d}-{last_seq:012d}.parquet"


@dataclass(frozen=True, slots=True, order=True)
class SegmentRef:
    """One segment file as its name describes it."""

    kind: str
    mission_id: str
    source: str
    first_seq: int
    last_seq: int
    path: Path

    @property
    def stream(self) -> str:
        """The stream key of `imrisk.schemas.intake.stream_of`: mission/kind/source."""
        return f"{self.mission_id}/{self.kind}/{self.source}"

    @property
    def rows(self) -> int:
        return self.last_seq - self.first_seq + 1


def parse_segment_name(name: str) -> tuple[str, int, int] | None:
    """`part-<source>-<first>-<last>.parquet` → (source, first, last); None if it is not one.

    Sources may contain ``-``: the two seqs are the last two dash-separated fields."""
    m = _SEGMENT.match(name)
    if not m:
        return None
    return m["source"], int(m["first"]), int(m["last"])


def list_segments(store: str | Path, kind: str | None = None, mission_id: str | None = None) -> list[SegmentRef]:
    """Every segment in the store (optionally of one kind / mission), sorted by
    (kind, mission, source, first_seq). Files whose names do not parse are ignored."""
    out: list[SegmentRef] = []
    for k in ([kind] if kind else EVENT_KINDS):
        d = events_dir(store, k)
        if not d.is_dir():
            continue
        mdirs = [mission_dir(store, k, mission_id)] if mission_id else sorted(d.glob("mission=*"))
        for md in mdirs:
            if not md.is_dir():
                continue
            mission = md.name.split("=", 1)[1]
            for f in md.iterdir():
                parsed = parse_segment_name(f.name)
                if parsed:
                    out.append(SegmentRef(k, mission, parsed[0], parsed[1], parsed[2], f))
    out.sort()
    return out


@dataclass(frozen=True)
class Cover:
    """Segments split by what their names say they hold (see `split_covered`)."""

    kept: list[SegmentRef]
    covered: list[tuple[SegmentRef, SegmentRef]]      # (segment, the kept segment that holds all its seqs)
    overlapping: list[tuple[SegmentRef, SegmentRef]]  # partial overlaps (never written by imrisk)


def split_covered(refs: list[SegmentRef]) -> Cover:
    """Which segments to read so each stored seq is read once, from names alone.

    Per stream, a segment whose seq range lies inside another's is *covered*: the small
    segments a compaction merged, between the merged segment's rename and their
    removal (or after a crash in between). `kept` holds every other segment, sorted
    like `list_segments`; reading only those reads each seq once unless `overlapping`
    is non-empty."""
    by_stream: dict[str, list[SegmentRef]] = {}
    for r in refs:
        by_stream.setdefault(r.stream, []).append(r)
    kept: list[SegmentRef] = []
    covered: list[tuple[SegmentRef, SegmentRef]] = []
    overlapping: list[tuple[SegmentRef, SegmentRef]] = []
    for rs in by_stream.values():
        rs.sort(key=lambda r: (r.first_seq, -r.last_seq))  # widest first among equal starts
        keeper: SegmentRef | None = None
        for r in rs:
            if keeper is not None and r.last_seq <= keeper.last_seq:
                covered.append((r, keeper))
                continue
            if keeper is not None and r.first_seq <= keeper.last_seq:
                overlapping.append((keeper, r))
            kept.append(r)
            keeper = r
    kept.sort()
    return Cover(kept, covered, overlapping)


def temp_path(final: Path) -> Path:
    """The temp name a file is written under before its atomic rename: `.<name>.tmp`."""
    return final.with_name(f".{final.name}.tmp")


def recordings_dir(store: str | Path) -> Path:
    return Path(store) / "recordings"


def recording_path(store: str | Path, mission_id: str) -> Path:
    """The first recording of a mission."""
    return recordings_dir(store) / f"{check_id('mission_id', mission_id)}.mcap"


def parse_recording_name(name: str) -> tuple[str, int] | None:
    """`<mission>.mcap` → (mission, 0), `<mission>+<n>.mcap` → (mission, n); None otherwise."""
    m = _RECORDING.match(name)
    return (m["mission"], int(m["n"] or 0)) if m else None


def recording_paths(store: str | Path, mission_id: str) -> list[Path]:
    """Every recording part of a mission, in the order they were written."""
    check_id("mission_id", mission_id)
    d = recordings_dir(store)
    if not d.is_dir():
        return []
    parts = []
    for f in d.iterdir():
        m = _RECORDING.match(f.name)
        if m and m["mission"] == mission_id:
            parts.append((int(m["n"] or 0), f))
    return [f for _, f in sorted(parts)]


def next_recording_path(store: str | Path, mission_id: str) -> Path:
    """Where the next recorder incarnation of a mission writes: `<mission>.mcap`, then
    `<mission>+1.mcap`, `<mission>+2.mcap`, ... (``+`` is not an id character)."""
    existing = recording_paths(store, mission_id)
    if not existing:
        return recording_path(store, mission_id)
    last = _RECORDING.match(existing[-1].name)
    return recordings_dir(store) / f"{mission_id}+{int(last['n'] or 0) + 1}.mcap"

