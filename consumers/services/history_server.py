"""The history queryable: the recorder serves its store on ``imrisk/<mission>/history/<kind>``.

The protocol (key, parameters, replies, order) is in `imrisk.schemas.transport.history`;
the store reads are `imrisk.storage.history`.
"""

from __future__ import annotations

import logging
import uuid
from pathlib import Path
from typing import Callable

from imrisk.schemas.codec import MEDIA_TYPE
from imrisk.schemas.keys import event_key, history_key, history_token, parse_history_query
from imrisk.schemas.transport.bus import answer_query
from imrisk.storage.history import encode_table, stored_events_tables, stored_missions

log = logging.getLogger("imrisk.history")

__all__ = ["HistoryServer"]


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
