"""History over the bus: the recorder's queryable and the client that asks it.

Key: ``imrisk/<mission>/history/<kind>`` with selector parameters

- ``since=<seq>`` (default 0): only events with ``seq > since`` — pass the last seq you
  hold to get what you missed; ``since=0`` gives everything;
- ``source=<id>`` (optional): only that source's stream.

``<mission>`` may be ``*``: every mission the server holds (a server of one mission
answers for that one), mission by mission; ``since`` must then be 0.

Replies: the stored events of that (mission, kind) as normal wire payloads — one Arrow
IPC stream per reply of up to ``batch_rows`` (1000) rows — on the event key
``imrisk/<mission>/<kind>/<source>``, so they can be fed straight into an `Intake`.
Order: **stream order** — by source (ascending), then seq (ascending); no global
interleaving across sources is promised. Events the recorder has accepted but not yet
written are included (it flushes that kind and mission before answering).

The reply keys differ from the query key, so a querier must accept any reply key
(``accept_replies=ReplyKeyExpr.ANY``, or the ``_anyke`` selector parameter in other
bindings) and must not consolidate (``ConsolidationMode.NONE``): several replies share a
key. `fetch_history` does both. A bad parameter gets an error reply; `fetch_history`
raises it as ``StoreError(reason="history_error")``.
"""

from __future__ import annotations

import logging
import uuid
from pathlib import Path
from typing import Callable, Iterator

import pyarrow as pa
import pyarrow.compute as pc

from imrisk.schemas.bus import answer_query
from imrisk.schemas.codec import MEDIA_TYPE, arrow_schema, decode
from imrisk.schemas.errors import SchemaError, StoreError
from imrisk.schemas.events import Event
from imrisk.schemas.keys import EVENT_KINDS, check_id, event_key, history_key, history_token, history_tokens

from .layout import list_segments, split_covered
from .segments import read_segment

log = logging.getLogger("imrisk.storage.history")

__all__ = ["stored_events_tables", "stored_missions", "encode_table", "HistoryServer", "fetch_history",
           "parse_history_query", "history_servers", "wait_for_history_server"]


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


def parse_history_query(key_expr: str, params: dict[str, str]) -> tuple[str | None, str, int, str | None]:
    """``imrisk/<mission>/history/<kind>`` + parameters → (mission, kind, since, source).

    ``<mission>`` may be ``*``: every mission the server holds (mission None); then
    ``since`` must be 0 (seqs count per mission)."""
    parts = str(key_expr).split("/")
    if len(parts) != 4 or parts[0] != "imrisk" or parts[2] != "history":
        raise SchemaError("expected imrisk/<mission>/history/<kind>", reason="bad_key", field="key_expr", value=key_expr)
    mission = None if parts[1] == "*" else check_id("mission_id", parts[1])
    kind = parts[3]
    if kind not in EVENT_KINDS:
        raise SchemaError(f"must be one of {', '.join(EVENT_KINDS)} (no wildcards)", reason="bad_key", field="kind", value=kind)
    raw = params.get("since", "0") or "0"
    try:
        since = int(raw)
        if since < 0:
            raise ValueError
    except ValueError:
        raise SchemaError("must be an integer >= 0", reason="out_of_range", field="since", value=raw) from None
    source = params.get("source") or None
    if source is not None:
        check_id("source", source)
    if mission is None and since:
        raise SchemaError("since needs one mission (seqs count per mission)", reason="out_of_range", field="since",
                          value=raw)
    return mission, kind, since, source


def stored_missions(store: str | Path, kind: str) -> list[str]:
    """Missions with stored events of `kind`, sorted by id."""
    return sorted({ref.mission_id for ref in list_segments(store, kind)})


class HistoryServer:
    """Declares the history queryable (one mission, or every mission with None).

    `before_read(kind, mission)` runs before the store is read (the recorder flushes its
    buffers for that kind and mission there), so replies include everything accepted.
    """

    def __init__(self, bus, store: str | Path, *, mission_id: str | None = None,
                 before_read: Callable[[str, str], None] | None = None, batch_rows: int = 1000):
        self.bus, self.store, self.before_read, self.batch_rows = bus, Path(store), before_read, batch_rows
        self.key = history_key(mission_id, None)
        self.mission_id = mission_id
        self.queries = 0
        self._q = bus.declare(bus.session.declare_queryable(self.key, self._on_query, complete=True))
        self.token_key = history_token(mission_id, f"{bus.component}-{uuid.uuid4().hex[:6]}")
        self._token = bus.declare(bus.session.liveliness().declare_token(self.token_key))

    def _on_query(self, query) -> None:
        self.queries += 1
        answer_query(query, self._answer, "history")

    def _answer(self, query) -> None:
        params = {k: v for k in ("since", "source") if (v := query.parameters.get(k)) is not None}
        mission, kind, since, source = parse_history_query(str(query.key_expr), params)
        if mission is None:
            mission = self.mission_id  # `imrisk/*/history/...`: a one-mission server answers for its mission
        if self.before_read:
            self.before_read(kind, mission)
        n = 0
        for m in [mission] if mission is not None else stored_missions(self.store, kind):
            for src, table in stored_events_tables(self.store, kind, m, since=since, source=source):
                key = event_key(m, kind, src)
                for off in range(0, table.num_rows, self.batch_rows):
                    query.reply(key, encode_table(table.slice(off, self.batch_rows)), encoding=MEDIA_TYPE)
                n += table.num_rows
        log.debug("history %s since=%s: %d events", query.key_expr, since, n)

    def close(self) -> None:
        for thing in (self._token, self._q):
            try:
                thing.undeclare()
            except Exception:
                pass


def fetch_history(bus, mission_id: str | None, kind: str, since: int = 0, *, source: str | None = None,
                  timeout_s: float = 5.0) -> list[Event]:
    """Ask the recorder(s) for stored events of (mission, kind) with seq > since
    (``mission_id=None``: of every mission, ``since`` 0).

    Returns validated events in stream order (by mission, source, then seq), each identity
    once even if several recorders answer. Returns [] if nobody answers within `timeout_s`.
    Raises StoreError(reason="history_error") on an error reply or an invalid payload."""
    import zenoh

    if mission_id is not None:
        check_id("mission_id", mission_id)
    if kind not in EVENT_KINDS:
        raise StoreError(f"must be one of {', '.join(EVENT_KINDS)}", reason="bad_option", field="kind", value=kind)
    sel = f"{history_key(mission_id, kind)}?since={int(since)}" + (f";source={check_id('source', source)}" if source else "")
    replies = bus.session.get(sel, accept_replies=zenoh.ReplyKeyExpr.ANY,
                              consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s)
    seen: dict[tuple, Event] = {}
    for reply in replies:
        if reply.ok is None:
            raise StoreError(f"history query failed: {reply.err.payload.to_string()}", reason="history_error",
                             field="selector", value=sel)
        sample = reply.ok
        try:
            events = decode(sample.payload.to_bytes(), expect_kind=kind)
        except SchemaError as err:
            raise StoreError(f"history reply is invalid: {err}", reason="history_error", field="key_expr",
                             value=str(sample.key_expr)) from None
        for e in events:
            seen.setdefault(e.identity, e)
    return sorted(seen.values(), key=lambda e: (e.mission_id, e.source, e.seq))


def history_servers(bus, mission_id: str | None, timeout_s: float = 2.0) -> list[str]:
    """Liveliness tokens of the history servers that answer for `mission_id` (None: for
    every mission) right now."""
    found = []
    for pattern in history_tokens(mission_id):
        for r in bus.session.liveliness().get(pattern, timeout=timeout_s):
            if r.ok is not None:
                found.append(str(r.ok.key_expr))
    return sorted(set(found))


def wait_for_history_server(bus, mission_id: str | None, timeout_s: float | None = None, *,
                            on_wait: Callable[[float], None] | None = None) -> list[str]:
    """Block until a history server for `mission_id` is on the bus (None: forever).

    Raises StoreError(reason="no_history") when `timeout_s` passes first. `on_wait(elapsed)`
    is called about every 10 s while waiting (to tell a person why nothing happens)."""
    import time
    t0 = last_note = time.monotonic()
    while True:
        found = history_servers(bus, mission_id)
        if found:
            return found
        now = time.monotonic()
        if timeout_s is not None and now - t0 >= timeout_s:
            raise StoreError("no recorder serves this mission's history", reason="no_history",
                             field="mission_id", value=mission_id)
        if on_wait and now - last_note >= 10:
            on_wait(now - t0)
            last_note = now
        time.sleep(0.2)
