"""History over the bus, the client side: ask the recorders for stored events.

The server is `imrisk.consumers.services.history_server.HistoryServer`.

Keys (every one a plain zenoh ``get``: no ``_anyke``, no special options):

- ``imrisk/<mission>/history/<kind>``: **one reply** on exactly that key holding every
  stored event of that (mission, kind) — what the stock ``z_get -s …`` asks;
- ``imrisk/<mission>/history/<kind>/**``: **one reply per batch** of up to
  ``batch_rows`` (1000) events of one source, on
  ``imrisk/<mission>/history/<kind>/<source>/<first seq of the batch>`` (unique keys, so
  zenoh's default consolidation keeps them all);
- ``…/<kind>/<source>`` and ``…/<kind>/<source>/**``: the same, for one source.

Selector parameters:

- ``since=<seq>`` (default 0): only events with ``seq > since`` — pass the last seq you
  hold to get what you missed;
- ``source=<id>`` (optional): only that source's stream;
- ``format=json`` (default): UTF-8 newline-delimited JSON, one object per event with the
  kind's columns (schemas/README.md) in order, binary columns base64 — what a person or
  a stock tool prints; ``format=arrow``: the contract's Arrow IPC stream (what
  `fetch_history` asks).

``<mission>`` may be ``*``: every mission the server holds (a server of one mission
answers for that one), mission by mission; ``since`` must then be 0.

**The end.** Every answer ends explicitly: the last reply of a ``…/**`` query asked with
``end=1`` (`fetch_history` does; without it, for older clients, there is none) is on
``…/~end/<server>`` (`keys.history_end_key`) holding no events (an empty Arrow table, or
no JSON lines) with the attachment ``{"history_end": <events sent>}`` (UTF-8 JSON); a
plain query's single reply carries that attachment itself and is sent even when empty.
A client that gets no end has no answer, never an empty history: the query or its
replies were refused (an ACL drops them silently), no server is there, or it timed out.
`fetch_history` raises that as ``StoreError(reason="history_unanswered")`` naming the
key, and fewer events than the ends announce (replies dropped on the way) as
``reason="history_incomplete"``.

Order: **stream order** — by source (ascending), then seq (ascending); no global
interleaving across sources is promised. Events the recorder has accepted but not yet
written are included (it flushes that kind and mission before answering). A bad
parameter gets an error reply naming it; `fetch_history` raises it as
``StoreError(reason="history_error")``.
"""

from __future__ import annotations

import json
import time
from typing import Callable

import zenoh

from imrisk.schemas.codec import decode
from imrisk.schemas.errors import SchemaError, StoreError
from imrisk.schemas.events import Event
from imrisk.schemas.keys import EVENT_KINDS, check_id, history_key, history_tokens, is_history_end_key

__all__ = ["fetch_history", "history_servers", "wait_for_history_server", "end_attachment", "parse_end",
           "HISTORY_UNANSWERED", "HISTORY_INCOMPLETE"]

HISTORY_UNANSWERED = "history_unanswered"
HISTORY_INCOMPLETE = "history_incomplete"


def end_attachment(n: int) -> bytes:
    """The attachment of a history server's last reply: ``{"history_end": n}``, the number
    of events it sent for the query."""
    return json.dumps({"history_end": int(n)}).encode()


def parse_end(attachment: bytes | None) -> int | None:
    """A reply's attachment → the event count it announces as the end of history, None
    when the reply is not an end; SchemaError(reason="bad_end") naming it when malformed."""
    if attachment is None:
        return None
    try:
        doc = json.loads(attachment)
    except (ValueError, UnicodeDecodeError):
        raise SchemaError("not JSON", reason="bad_end", field="attachment", value=bytes(attachment[:32])) from None
    n = doc.get("history_end") if isinstance(doc, dict) else None
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise SchemaError('must be {"history_end": <count >= 0>}', reason="bad_end", field="attachment",
                          value=bytes(attachment[:64]))
    return n


def fetch_history(bus, mission_id: str | None, kind: str, since: int = 0, *, source: str | None = None,
                  timeout_s: float = 5.0) -> list[Event]:
    """Ask the recorder(s) for stored events of (mission, kind) with seq > since
    (``mission_id=None``: of every mission, ``since`` 0).

    Returns validated events in stream order (by mission, source, then seq), each identity
    once even if several recorders answer; [] only when a server ended its answer having
    sent nothing. Raises StoreError naming the key: ``history_unanswered`` when no server
    ends its answer within `timeout_s` (refused by an ACL, no server, too slow),
    ``history_incomplete`` when fewer events arrive than the ends announce,
    ``history_error`` on an error reply or an invalid payload or end."""
    if mission_id is not None:
        check_id("mission_id", mission_id)
    if kind not in EVENT_KINDS:
        raise StoreError(f"must be one of {', '.join(EVENT_KINDS)}", reason="bad_option", field="kind", value=kind)
    key = f"{history_key(mission_id, kind)}/**"
    sel = f"{key}?since={int(since)};format=arrow;end=1" + (f";source={check_id('source', source)}" if source else "")
    replies = bus.session.get(sel, consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s)
    seen: dict[tuple, Event] = {}
    ends: list[int] = []
    received = 0
    for reply in replies:
        if reply.ok is None:
            raise StoreError(f"history query failed: {reply.err.payload.to_string()}", reason="history_error",
                             field="selector", value=sel)
        sample = reply.ok
        try:
            end = parse_end(sample.attachment.to_bytes() if sample.attachment is not None else None)
            if end is not None and is_history_end_key(str(sample.key_expr)):
                ends.append(end)  # no events: the end of one server's answer
                continue
            events = decode(sample.payload.to_bytes(), expect_kind=kind)
        except SchemaError as err:
            raise StoreError(f"history reply is invalid: {err}", reason="history_error", field="key_expr",
                             value=str(sample.key_expr)) from None
        received += len(events)
        for e in events:
            seen.setdefault(e.identity, e)
    if not ends:
        bus.counters.add(HISTORY_UNANSWERED)
        raise StoreError(f"no history server ended its answer to {sel} within {timeout_s:g} s: the query or its "
                         "replies were refused (ACL), no recorder serves it, or it was too slow; this is not an "
                         "empty history", reason=HISTORY_UNANSWERED, field="key_expr", value=key)
    if received < sum(ends):
        bus.counters.add(HISTORY_INCOMPLETE)
        raise StoreError(f"history of {sel}: {received} events arrived of the {sum(ends)} the servers sent "
                         "(replies dropped on the way, e.g. refused by an ACL)", reason=HISTORY_INCOMPLETE,
                         field="key_expr", value=key)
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
