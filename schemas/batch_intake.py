"""Batch intake: many received payloads through an `Intake` at once, rows kept as Arrow.

``feed_many(intake, items)`` with ``items = [(payload, key_expr), ...]`` leaves `intake`
in exactly the state ``intake.feed(payload, key)`` one by one leaves it in — counters,
gaps, seq windows (``seq_jump``), conflict digests, claims, admission budgets, plan
holds, releases and evictions, dead letters and their order, alerts — and accepts the
same events. How, by construction rather than by imitation:

1. **The door** (`Intake.admit`: size, per-source byte rate) runs per payload in order,
   before anything is read, exactly as `Intake.ingest` does it.
2. **Decode and validate.** A one-event payload whose batch metadata Arrow has already
   judged is read by `onerow.decode_trusted` (measured: faster than Arrow's own read,
   `bench codec`); the others together: `columnar.decode_many` gives each the verdict
   `codec.decode` gives it alone (same rows, same `SchemaError`); the rows become events
   column by column (`columnar.events_of`), once per kind.
3. **Bookkeeping** runs payload by payload, in order, through the intake's own code:
   a door refusal, a bad key, a decode error or a ``key_mismatch`` is rejected as
   `ingest` rejects it, and every other payload's events go through `Intake._take`, the
   very method `ingest` ends in (dedupe, gaps, seq window, conflicts, one detection per
   interaction, plan holds; Plans learned, releases handed to ``intake.handler``).

What differs is the output. With ``deliver=False`` (the default) the accepted events are
not handed to ``intake.handler``: they come back as `Fed` — as events (``Fed.events``),
and the rows decoded columnar also as one Arrow table per kind (arrival order, the
contract schema), for a consumer that appends record batches (the recorder); the
accepted events not in those tables are ``Fed.loose``. Events released from the
plan hold still go to the handler, as in `feed`. With ``deliver=True`` the handler gets
every accepted event in the order `feed` would have called it.

`tests/test_batch_intake.py` checks both paths field by field on mixed corpora.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pyarrow as pa

from .codec import decode
from .columnar import decode_many, events_of
from .onerow import decode_trusted
from .errors import SchemaError
from .events import Event
from .intake import Intake, envelope_error
from .keys import EventKey, parse_event_key

__all__ = ["Fed", "feed_many", "COLUMNAR_FROM"]

#: Payloads in a batch from which the columnar decode is cheaper than `codec` one by one
#: (measured: 1 payload 400 µs columnar vs 180 µs codec; 4 payloads 114 µs each; 64 62 µs).
COLUMNAR_FROM = 3


@dataclass
class Fed:
    """The outcome of one `feed_many` call; the lists have one entry per item."""

    columnar: bool = True  # some payloads were decoded columnar: their accepted rows are in `tables`
    tables: dict[str, pa.Table] = field(default_factory=dict)  # kind → accepted rows decoded columnar, arrival order
    events: list[tuple[Event, str]] = field(default_factory=list)  # (event, key) accepted, arrival order
    loose: list[Event] = field(default_factory=list)  # accepted events not in `tables`, arrival order
    accepted: list[int] = field(default_factory=list)  # rows accepted of each item
    rejected: list[bool] = field(default_factory=list)  # as `Intake.ingest`'s second value
    first_t_ns: list[int | None] = field(default_factory=list)  # t_ns of an item's first accepted row

    def _none(self, rejected: bool = True) -> None:
        self.accepted.append(0)
        self.rejected.append(rejected)
        self.first_t_ns.append(None)


_KEYS: dict[str, EventKey] = {}


def _key(key: str) -> EventKey | SchemaError:
    """`parse_event_key`, remembered for keys that parse (a bus has few); the error itself otherwise."""
    k = _KEYS.get(key)
    if k is None:
        try:
            k = parse_event_key(key)
        except SchemaError as err:
            return err  # not remembered: anyone can send bad keys
        if len(_KEYS) < 65536:
            _KEYS[key] = k
    return k


def feed_many(intake: Intake, items: Sequence[tuple[bytes, str]], *, admitted: bool = False,
              deliver: bool = False, columnar_from: int = COLUMNAR_FROM) -> Fed:
    """Feed ``items`` through `intake` as `Intake.ingest` would one by one (see the module
    docstring). ``admitted``: every item already passed `Intake.admit` (a receive callback
    called it), so only the size limit is applied here. Fewer than ``columnar_from``
    payloads to decode are decoded one by one by `codec` (a columnar pass has a fixed cost
    per batch); then ``Fed.columnar`` is False and ``Fed.tables`` empty: the rows are in
    ``Fed.events`` only."""
    fed = Fed()
    doors = [intake._door(key, len(p), admitted) for p, key in items]
    parsed: list[EventKey | SchemaError | None] = [None] * len(items)
    idx = []
    for i, (_, key) in enumerate(items):
        if doors[i] is None:
            parsed[i] = k = _key(key)
            if isinstance(k, EventKey):
                idx.append(i)
    trusted: dict[int, Event] = {}  # one-event payloads whose metadata Arrow already judged
    for i in idx:
        ev = decode_trusted(items[i][0], parsed[i].kind)
        if ev is not None:
            trusted[i] = ev
    if trusted:
        idx = [i for i in idx if i not in trusted]
    fed.columnar = len(idx) >= columnar_from
    if fed.columnar:
        dec = decode_many([items[i][0] for i in idx], [parsed[i].kind for i in idx])
        verdicts = dict(zip(idx, dec.verdicts))
        made = {kind: events_of(t, kind) for kind, t in dec.tables.items()}
        keep = {kind: np.zeros(t.num_rows, dtype=bool) for kind, t in dec.tables.items()}
    for i, (payload, key) in enumerate(items):
        if doors[i] is not None:
            intake._refused(payload, key, doors[i])
            fed._none()
            continue
        k = parsed[i]
        evs = v = None
        if isinstance(k, SchemaError):
            err = k
        elif i in trusted:
            evs, err = [trusted[i]], None
        elif fed.columnar:
            v = verdicts[i]
            err = v.error
            if err is None:
                evs = made[v.kind][v.offset:v.offset + v.rows]
        else:  # a few payloads: codec alone is cheaper than a columnar pass (same verdicts)
            try:
                evs, err = decode(payload, expect_kind=k.kind), None
            except SchemaError as e:
                err = e
        if err is None:
            err = envelope_error(evs, k)
        if err is not None:
            intake._reject(payload, key, err)
            fed._none()
            continue
        acc, problems = intake._take(evs, payload, key, deliver)
        if v is not None:
            mask, j = keep[v.kind], 0
            for e in acc:  # acc is a subsequence of evs (the same objects)
                while evs[j] is not e:
                    j += 1
                mask[v.offset + j] = True
                j += 1
        else:
            fed.loose.extend(acc)
        fed.events.extend((e, key) for e in acc)
        fed.accepted.append(len(acc))
        fed.rejected.append(problems)
        fed.first_t_ns.append(acc[0].t_ns if acc else None)
    if fed.columnar:
        for kind, t in dec.tables.items():
            m = keep[kind]
            if m.any():
                fed.tables[kind] = t if m.all() else t.filter(pa.array(m))
    return fed
