"""The event-log port: what a service needs of "the log", and two implementations.

An event log holds events by identity ``(mission, kind, source, seq)``, each at most once:

- ``append(events)``: store a batch (any kinds, missions, sources). Atomic per call for
  the duplicate check: if any identity is already held, or appears twice in the batch,
  StoreError(reason="duplicate") is raised and nothing of the batch is stored.
- ``read(mission_id, kind, since=0, source=None)``: that mission's events of `kind` with
  ``seq > since`` (and of one source), in stream order: by source, then seq.
- ``streams(mission_id=None)``: every stream held, ``"<mission>/<kind>/<source>"`` →
  the highest seq stored.

`ParquetEventLog` is the store on disk (segments written atomically by
`segments.write_segment`, read back through the same path the history server uses);
`MemoryEventLog` is the in-memory double. `tests/test_eventlog_contract.py` runs one
suite over both.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Protocol

from imrisk.schemas.codec import from_table
from imrisk.schemas.errors import StoreError
from imrisk.schemas.events import Event
from imrisk.schemas.keys import check_id

from .history import stored_events_tables
from .segments import SegmentWriter, stored_streams

__all__ = ["EventLog", "ParquetEventLog", "MemoryEventLog"]


def _stream(e: Event) -> str:
    return f"{e.mission_id}/{e.KIND}/{e.source}"


def _check_batch(events: list[Event], held) -> None:
    seen: set[tuple] = set()
    for e in events:
        ident = (e.mission_id, e.KIND, e.source, e.seq)
        if ident in seen or held(e):
            raise StoreError("this event is stored already", reason="duplicate", field="seq",
                             value=f"{_stream(e)}#{e.seq}")
        seen.add(ident)


class EventLog(Protocol):
    def append(self, events: Iterable[Event]) -> int: ...

    def read(self, mission_id: str, kind: str, *, since: int = 0, source: str | None = None) -> list[Event]: ...

    def streams(self, mission_id: str | None = None) -> dict[str, int]: ...


class ParquetEventLog:
    """The Parquet store as an event log (see the module doc for the contract)."""

    def __init__(self, store: str | Path):
        self.store = Path(store)

    def append(self, events: Iterable[Event]) -> int:
        evs = list(events)
        cover = stored_streams(self.store) if evs else {}
        _check_batch(evs, lambda e: (c := cover.get(_stream(e))) is not None and c.holds(e.seq))
        writer = SegmentWriter(self.store, flush_events=max(1, len(evs)))
        for e in evs:
            writer.add(e)
        writer.flush()
        return len(evs)

    def read(self, mission_id: str, kind: str, *, since: int = 0, source: str | None = None) -> list[Event]:
        check_id("mission_id", mission_id)
        out: list[Event] = []
        for _, table in stored_events_tables(self.store, kind, mission_id, since=since, source=source):
            out.extend(from_table(table, kind))
        return out

    def streams(self, mission_id: str | None = None) -> dict[str, int]:
        return {name: c.last_seq for name, c in stored_streams(self.store, mission_id).items()}


class MemoryEventLog:
    """An event log in a dict (see the module doc for the contract)."""

    def __init__(self) -> None:
        self._streams: dict[str, dict[int, Event]] = {}

    def append(self, events: Iterable[Event]) -> int:
        evs = list(events)
        _check_batch(evs, lambda e: e.seq in self._streams.get(_stream(e), {}))
        for e in evs:
            self._streams.setdefault(_stream(e), {})[e.seq] = e
        return len(evs)

    def read(self, mission_id: str, kind: str, *, since: int = 0, source: str | None = None) -> list[Event]:
        check_id("mission_id", mission_id)
        out: list[Event] = []
        for name in sorted(self._streams):
            m, k, src = name.split("/")
            if m == mission_id and k == kind and (source is None or src == source):
                out.extend(e for seq, e in sorted(self._streams[name].items()) if seq > since)
        return out

    def streams(self, mission_id: str | None = None) -> dict[str, int]:
        return {name: max(evs) for name, evs in self._streams.items()
                if evs and (mission_id is None or name.split("/")[0] == mission_id)}
