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
   `codec.decode` gives it alone (same rows, same `SchemaError`); each kind's table is
   read into Python columns once (`to_pylist`), and with ``events=True`` (the default)
   its rows become events from those columns (`onerow.events_of_columns`).
3. **Bookkeeping** runs payload by payload, in order, through the intake's own code:
   a door refusal, a bad key, a decode error or a ``key_mismatch`` is rejected as
   `ingest` rejects it, and every other payload's rows go through `Intake._book`, the
   very method `ingest` ends in (dedupe, gaps, seq window, conflicts, one detection per
   interaction, plan holds; Plans learned, releases handed to ``intake.handler``).
   `_book` reads a payload's rows (`intake.Rows`): seqs, interaction ids and digests
   (`onerow.digest`: the hash of a row's values in column order, the same whether read
   from columns or from the event a one-by-one path made), so a row decoded columnar
   is booked without being made an event; one is made only when it is held for a plan,
   is a Plan, or is handed to a handler.

What differs is the output. With ``deliver=False`` (the default) the accepted events are
not handed to ``intake.handler``: they come back as `Fed` — as events (``Fed.events``),
and the rows decoded columnar also as one Arrow table per kind (arrival order, the
contract schema), for a consumer that appends record batches (the recorder); the
accepted events not in those tables are ``Fed.loose``. With ``events=False`` (the
recorder) the rows in the tables are never made events: ``Fed.events`` holds only the
loose ones, and a one-event payload read without Arrow keeps its row's values
(``Fed.rows``, per kind) instead of an event. Events released from the plan hold still go
to the handler, as in `feed`.
With ``deliver=True`` the handler gets every accepted event in the order `feed` would
have called it.

`tests/test_batch_intake.py` checks every path (events or not, delivered or not) field by
field on mixed corpora.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pyarrow as pa

from .codec import decode
from .columnar import decode_many, events_of
from .errors import SchemaError
from .events import Event
from .intake import Intake, Rows, envelope_error, envelope_error_rows
from .keys import EventKey, parse_event_key
from .onerow import (ENVELOPE, columns_of, decode_trusted, digests_of_columns, event_of_row, event_of_values,
                     events_of_columns, supports, trusted_row)
from .plans import INTERACTION_KINDS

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
    # ``events=False``: kind → the accepted rows' values (column order) of one-event payloads
    # read without Arrow (`onerow.trusted_row`), arrival order; in neither `tables` nor `loose`
    rows: dict[str, list[list]] = field(default_factory=dict)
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


# where a row's values hold its envelope (the first columns of every kind `onerow` covers)
_SOURCE, _SEQ, _MISSION, _IID, _T_NS = (ENVELOPE.index(c) for c in ("source", "seq", "mission_id", "interaction_id", "t_ns"))


class _Columns:
    """A kind's accepted-by-decode rows as Python columns (`onerow.columns_of`: the
    contract's order), for `Intake._book` to read without making them events: the digests,
    and the envelope's columns."""

    __slots__ = ("kind", "cols", "digests", "source", "seq", "mission_id", "iid", "t_ns", "events")

    def __init__(self, kind: str, cols: list[list], events: list[Event] | None):
        self.kind, self.cols, self.events = kind, cols, events
        self.digests = digests_of_columns(kind, cols)
        self.source, self.seq, self.mission_id, self.iid, self.t_ns = (cols[i] for i in (_SOURCE, _SEQ, _MISSION, _IID, _T_NS))

    def rows(self, key: EventKey, lo: int, n: int) -> Rows:
        hi = lo + n
        evs = self.events
        if evs is not None:
            event_at = lambda j: evs[lo + j]  # noqa: E731
        else:
            kind, cols = self.kind, self.cols
            event_at = lambda j: event_of_row(kind, cols, lo + j)  # noqa: E731
        return Rows(self.kind, key.mission_id, key.source, self.seq[lo:hi],
                    self.iid[lo:hi] if self.kind in INTERACTION_KINDS else None, self.digests[lo:hi], event_at)


def _one_row(key: EventKey, vals: list, ev: Event | None = None) -> Rows:
    """`Rows` of a one-event payload read as its row's values (`onerow.trusted_row`);
    ``ev``: its event, if the caller made it already."""
    kind = key.kind
    return Rows(kind, key.mission_id, key.source, [vals[_SEQ]], [vals[_IID]] if kind in INTERACTION_KINDS else None,
                [hash(tuple(vals))], (lambda j: ev) if ev is not None else (lambda j: event_of_values(kind, vals)))


def _columns(t: pa.Table, kind: str, events: bool) -> "_Columns | list[Event]":
    """A kind's table read once: its `_Columns` (with the events too if ``events``), or,
    for a kind `onerow` does not cover (or a covariance with a null inside), its events."""
    names = t.schema.names
    if kind != "plan" and supports(kind):  # plans are few and are learned as events
        cols = columns_of(kind, names, [c.to_pylist() for c in t.columns])
        if cols is not None:
            return _Columns(kind, cols, events_of_columns(kind, cols) if events else None)  # checked once
    return events_of(t, kind)


def feed_many(intake: Intake, items: Sequence[tuple[bytes, str]], *, admitted: bool = False,
              deliver: bool = False, columnar_from: int = COLUMNAR_FROM, events: bool = True) -> Fed:
    """Feed ``items`` through `intake` as `Intake.ingest` would one by one (see the module
    docstring). ``admitted``: every item already passed `Intake.admit` (a receive callback
    called it), so only the size limit is applied here. Fewer than ``columnar_from``
    payloads to decode are decoded one by one by `codec` (a columnar pass has a fixed cost
    per batch); then ``Fed.columnar`` is False and ``Fed.tables`` empty: the rows are in
    ``Fed.events`` only. ``events=False`` (a consumer of tables: the recorder): the rows
    decoded columnar are not made events (``Fed.events`` holds the loose ones only)."""
    fed = Fed()
    doors = [intake._door(key, len(p), admitted) for p, key in items]
    parsed: list[EventKey | SchemaError | None] = [None] * len(items)
    idx = []
    for i, (_, key) in enumerate(items):
        if doors[i] is None:
            parsed[i] = k = _key(key)
            if isinstance(k, EventKey):
                idx.append(i)
    trusted: dict[int, Event] = {}  # one-event plans whose metadata Arrow already judged
    trusted_rows: dict[int, list] = {}  # the other such payloads, read as their row's values
    for i in idx:
        kind = parsed[i].kind
        if kind != "plan":  # booked from its values (no event flattened back for its digest)
            vals = trusted_row(items[i][0], kind)
            if vals is not None:
                trusted_rows[i] = vals
            continue
        ev = decode_trusted(items[i][0], kind)
        if ev is not None:
            trusted[i] = ev
    if trusted or trusted_rows:
        idx = [i for i in idx if i not in trusted and i not in trusted_rows]
    fed.columnar = len(idx) >= columnar_from
    if fed.columnar:
        dec = decode_many([items[i][0] for i in idx], [parsed[i].kind for i in idx])
        verdicts = dict(zip(idx, dec.verdicts))
        made = {kind: _columns(t, kind, events or deliver) for kind, t in dec.tables.items()}
        keep = {kind: np.zeros(t.num_rows, dtype=bool) for kind, t in dec.tables.items()}
    for i, (payload, key) in enumerate(items):
        if doors[i] is not None:
            intake._refused(payload, key, doors[i])
            fed._none()
            continue
        k = parsed[i]
        evs = v = cols = None
        if isinstance(k, SchemaError):
            err = k
        elif i in trusted:
            evs, err = [trusted[i]], None
        elif i in trusted_rows:  # one row read without Arrow: an event only if asked for
            vals = trusted_rows[i]
            mission, source = vals[_MISSION], vals[_SOURCE]  # the envelope against the key, one row
            err = None if source == k.source and mission == k.mission_id else envelope_error_rows([mission], [source], k)
            if err is None:
                ev = event_of_values(k.kind, vals) if events else None
                took, problems = intake._book(_one_row(k, vals, ev), payload, key, deliver)
                if took and ev is not None:
                    fed.loose.append(ev)
                    fed.events.append((ev, key))
                elif took:
                    fed.rows.setdefault(k.kind, []).append(vals)
                fed.accepted.append(len(took))
                fed.rejected.append(problems)
                fed.first_t_ns.append(vals[_T_NS] if took else None)
                continue
        elif fed.columnar:
            v = verdicts[i]
            err = v.error
            if err is None:
                got = made[v.kind]
                if isinstance(got, _Columns):
                    cols = got
                    hi = v.offset + v.rows
                    err = envelope_error_rows(cols.mission_id[v.offset:hi], cols.source[v.offset:hi], k)
                else:
                    evs = got[v.offset:v.offset + v.rows]
        else:  # a few payloads: codec alone is cheaper than a columnar pass (same verdicts)
            try:
                evs, err = decode(payload, expect_kind=k.kind), None
            except SchemaError as e:
                err = e
        if err is None and cols is None:
            err = envelope_error(evs, k)
        if err is not None:
            intake._reject(payload, key, err)
            fed._none()
            continue
        if cols is not None:  # rows read from columns: events only if asked for
            took, problems = intake._book(cols.rows(k, v.offset, v.rows), payload, key, deliver)
            mask = keep[v.kind]
            for j in took:
                mask[v.offset + j] = True
            if cols.events is not None and events:
                fed.events.extend((cols.events[v.offset + j], key) for j in took)
            fed.accepted.append(len(took))
            fed.rejected.append(problems)
            fed.first_t_ns.append(cols.t_ns[v.offset + took[0]] if took else None)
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
