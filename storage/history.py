"""History from the store: the stored events of one (mission, kind), stream by stream.

What the bus's history queryable (`imrisk.consumers.services.history_server`) answers
with, and what a predictor rebuilds from. Pure reads of the segment files: no bus.
Order: **stream order** — by source (ascending), then seq (ascending).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import pyarrow as pa
import pyarrow.compute as pc

from imrisk.schemas.codec import arrow_schema
from imrisk.schemas.errors import StoreError

from .layout import list_segments, split_covered
from .segments import read_segment

__all__ = ["stored_events_tables", "stored_missions", "encode_table"]


def stored_events_tables(store: str | Path, kind: str, mission_id: str, *, since: int = 0,
                         source: str | None = None) -> Iterator[tuple[str, pa.Table]]:
    """Per source (ascending): that stream's stored events with seq > since, sorted by seq,
    each once, in the current schema of `kind`. Only segments whose name reaches past
    `since` are read, and of those only the ones no compacted segment covers
    (`layout.split_covered`). A segment removed by a compaction between listing and
    reading makes that stream be listed and read again (up to `RETRIES` times)."""
    by_source: dict[str, list] = {}
    for ref in list_segments(store, kind, mission_id):
        if (source is None or ref.source == source) and ref.last_seq > since:
            by_source.setdefault(ref.source, []).append(ref)
    for src in sorted(by_source):
        t = _read_stream(store, kind, mission_id, src, since, by_source[src])
        if since > 0:
            t = t.filter(pc.greater(t["seq"], pa.scalar(since, pa.uint64())))
        t = t.sort_by([("seq", "ascending")])
        if t.num_rows:
            yield src, t


RETRIES = 5


def _read_stream(store, kind: str, mission_id: str, source: str, since: int, refs: list) -> pa.Table:
    for attempt in range(RETRIES + 1):
        try:
            tables = [read_segment(r.path, kind) for r in split_covered(refs).kept]
            return pa.concat_tables(tables) if tables else arrow_schema(kind).empty_table()
        except StoreError:
            gone = [r for r in refs if not r.path.exists()]
            if not gone or attempt == RETRIES:
                raise
        refs = [r for r in list_segments(store, kind, mission_id) if r.source == source and r.last_seq > since]
    raise AssertionError("unreachable")


def encode_table(table: pa.Table) -> bytes:
    """A table with a contract schema → one wire payload (Arrow IPC stream)."""
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as w:
        w.write_table(table)
    return sink.getvalue().to_pybytes()


def stored_missions(store: str | Path, kind: str) -> list[str]:
    """Missions with stored events of `kind`, sorted by id."""
    return sorted({ref.mission_id for ref in list_segments(store, kind)})
