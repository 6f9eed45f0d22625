"""The history queryable: the recorder serves its store on ``imrisk/<mission>/history/**``.

The protocol (keys, parameters, replies, order, formats) is in
`imrisk.schemas.transport.history`; the store reads are `imrisk.storage.history`.

Every well-formed query gets its data, or an error reply naming the parameter at fault:
replies are only ever sent on keys that intersect the query (a plain
``imrisk/<m>/history/<kind>`` gets one reply on exactly that key), so no reply is refused
by zenoh and no query logs a traceback.

Every answer **ends explicitly** (issue #18): a ``…/**`` query with ``end=1`` (what
`fetch_history` asks; older clients do not, and get no end reply) gets as its last reply one
on `keys.history_end_key` (``…/~end/<server>``) with no events (an empty Arrow table, or
no JSON lines) and the attachment ``{"history_end": <events sent>}``; a plain query's one
reply is sent even when nothing is stored and carries the same attachment. So "nothing
stored" (an end, 0 events) and "no answer" (a refused query or reply, no server, a
timeout: no end) are told apart by the client (`history.fetch_history`).
"""

from __future__ import annotations

import base64
import json
import logging
import uuid
from pathlib import Path
from typing import Callable

import pyarrow as pa
import zenoh

from imrisk.schemas.codec import MEDIA_TYPE, arrow_schema
from imrisk.schemas.keys import history_end_key, history_pattern, history_reply_key, history_token, parse_history_query
from imrisk.schemas.transport.bus import answer_query
from imrisk.schemas.transport.history import end_attachment
from imrisk.storage.history import encode_table, stored_events_tables, stored_missions

log = logging.getLogger("imrisk.history")

__all__ = ["HistoryServer", "json_lines"]

JSON_TYPE = "application/x-ndjson"


def _jsonable(v):
    if isinstance(v, bytes):
        return base64.b64encode(v).decode("ascii")
    raise TypeError(type(v).__name__)


def json_lines(table: pa.Table) -> bytes:
    """Rows → newline-delimited JSON, one object per event, columns in schema order
    (binary columns base64, nulls null)."""
    return "".join(json.dumps(r, separators=(",", ":"), default=_jsonable, allow_nan=False) + "\n"
                   for r in table.to_pylist()).encode()


class HistoryServer:
    """Declares the history queryable (one mission, or every mission with None).

    `before_read(kind, mission)` runs before the store is read (the recorder flushes its
    buffers for that kind and mission there), so replies include everything accepted.
    """

    def __init__(self, bus, store: str | Path, *, mission_id: str | None = None,
                 before_read: Callable[[str, str], None] | None = None, batch_rows: int = 1000):
        self.bus, self.store, self.before_read, self.batch_rows = bus, Path(store), before_read, batch_rows
        self.key = history_pattern(mission_id)
        self.mission_id = mission_id
        self.queries = 0
        self._q = bus.declare(bus.session.declare_queryable(self.key, self._on_query, complete=True))
        self.server_id = f"{bus.component[:57]}-{uuid.uuid4().hex[:6]}"
        self.token_key = history_token(mission_id, self.server_id)
        self._token = bus.declare(bus.session.liveliness().declare_token(self.token_key))

    def _on_query(self, query) -> None:
        self.queries += 1
        answer_query(query, self._answer, "history")

    def _answer(self, query) -> None:
        params = {k: v for k in ("since", "source", "format", "end") if (v := query.parameters.get(k)) is not None}
        q = parse_history_query(str(query.key_expr), params)
        mission = q.mission_id if q.mission_id is not None else self.mission_id
        qkey = zenoh.KeyExpr(str(query.key_expr))
        render = encode_table if q.fmt == "arrow" else json_lines
        encoding = MEDIA_TYPE if q.fmt == "arrow" else JSON_TYPE
        combined: list[pa.Table] = []  # batches whose own key the query does not cover
        if self.before_read:
            self.before_read(q.kind, mission)  # None: every mission
        n = 0
        for m in [mission] if mission is not None else stored_missions(self.store, q.kind):
            for src, table in stored_events_tables(self.store, q.kind, m, since=q.since, source=q.source):
                for off in range(0, table.num_rows, self.batch_rows):
                    batch = table.slice(off, self.batch_rows)
                    key = history_reply_key(m, q.kind, src, int(batch["seq"][0].as_py()))
                    if qkey.intersects(zenoh.KeyExpr(key)):
                        query.reply(key, render(batch), encoding=encoding)
                    else:
                        combined.append(batch)
                n += table.num_rows
        end = history_end_key(str(query.key_expr), self.server_id)
        if combined or end is None:  # a plain `…/history/<kind>`: one reply on the query's own key, in
            # stream order, sent even when empty (then it is the end: the attachment says so)
            table = pa.concat_tables(combined) if combined else arrow_schema(q.kind).empty_table()
            query.reply(str(query.key_expr), render(table), encoding=encoding,
                        attachment=end_attachment(n) if end is None else None)
        if end is not None and q.end:  # the explicit end: no events, the count sent
            query.reply(end, render(arrow_schema(q.kind).empty_table()), encoding=encoding, attachment=end_attachment(n))
        log.debug("history %s since=%s: %d events", query.key_expr, q.since, n)

    def close(self) -> None:
        for thing in (self._token, self._q):
            try:
                thing.undeclare()
            except Exception:
                pass
