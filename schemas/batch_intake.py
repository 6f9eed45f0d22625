"""Batch intake: many received payloads through an `Intake` at once, rows kept as Arrow.

`feed_many(intake, items)` applies to ``items = [(payload, key_expr), ...]`` exactly
what ``intake.feed(payload, key)`` does to each in turn:

- the same key checks, decode and validation (`columnar.decode_many`: same verdicts
  and errors as `codec.decode`), the same envelope-against-key check;
- the same dedupe and gap reports, payload by payload and row by row in order: the
  intake's `SeqTracker`, ``gaps``, ``on_gap`` and counters move exactly as they would;
- the same rejects: ``intake._reject`` (counted by reason, a `DeadLetter`,
  ``on_reject``), in the same order relative to each other and to the gaps.

What differs is the output: the accepted rows come back as one Arrow table per kind (in
arrival order, the contract schema), not as events through ``intake.handler``, which
is not called. `Fed.events()` builds the events (column by column, once per table)
for a consumer that wants Python objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Sequence

import numpy as np
import pyarrow as pa

from . import codec
from .columnar import decode_many
from .errors import SchemaError
from .events import Event, Gap
from .intake import Intake
from .keys import EventKey, parse_event_key

__all__ = ["Fed", "feed_many", "events_of"]


@dataclass
class Fed:
    """The outcome of one `feed_many` call."""

    tables: dict[str, pa.Table] = field(default_factory=dict)  # kind → accepted rows, arrival order
    accepted: list[int] = field(default_factory=list)  # per item: rows accepted
    first_t_ns: list[int | None] = field(default_factory=list)  # per item: t_ns of its first accepted row
    keys: list[str] = field(default_factory=list)
    kinds: list[str | None] = field(default_factory=list)  # per item: the kind its rows went to

    def events(self) -> Iterator[tuple[Event, str]]:
        """(event, key_expr) of every accepted row, in arrival order."""
        made = {kind: events_of(t, kind) for kind, t in self.tables.items()}
        pos = {kind: 0 for kind in made}
        for key, kind, n in zip(self.keys, self.kinds, self.accepted):
            if n:
                i = pos[kind]
                for e in made[kind][i:i + n]:
                    yield e, key
                pos[kind] = i + n


def events_of(table: pa.Table, kind: str) -> list[Event]:
    """Rows of the contract schema of `kind` → events, converting column by column."""
    if table.num_rows == 0:
        return []
    names = table.schema.names
    cols = [c.to_pylist() for c in table.columns]
    parts = codec._PARTS[kind]
    return [codec._event(kind, parts, dict(zip(names, vals))) for vals in zip(*cols)]


_KEYS: dict[str, EventKey | SchemaError] = {}


def _key(key: str) -> EventKey | SchemaError:
    """parse_event_key, remembered (a bus has few keys); the error itself when it fails."""
    k = _KEYS.get(key)
    if k is None:
        try:
            k = parse_event_key(key)
        except SchemaError as err:
            return err  # not remembered: anyone can send bad keys
        if len(_KEYS) < 65536:
            _KEYS[key] = k
    return k


def feed_many(intake: Intake, items: Sequence[tuple[bytes, str]]) -> Fed:
    """Feed ``items`` through `intake` as `Intake.feed` would one by one (see the module
    docstring); returns the accepted rows as tables."""
    fed = Fed()
    parsed = [_key(key) for _, key in items]
    idx = [i for i, k in enumerate(parsed) if isinstance(k, EventKey)]
    dec = decode_many([items[i][0] for i in idx], [parsed[i].kind for i in idx])
    verdict = dict(zip(idx, dec.verdicts))
    cols = {kind: (t.column("mission_id").to_pylist(), t.column("source").to_pylist(), t.column("seq").to_pylist(),
                   t.column("t_ns").to_pylist()) for kind, t in dec.tables.items()}
    keep = {kind: np.ones(t.num_rows, dtype=bool) for kind, t in dec.tables.items()}
    counts: dict[str, int] = {}
    for i, (payload, key) in enumerate(items):
        k = parsed[i]
        fed.keys.append(key)
        if isinstance(k, SchemaError):
            intake._reject(payload, key, k)
            fed.accepted.append(0), fed.first_t_ns.append(None), fed.kinds.append(None)
            continue
        v = verdict[i]
        if v.error is not None:
            intake._reject(payload, key, v.error)
            fed.accepted.append(0), fed.first_t_ns.append(None), fed.kinds.append(None)
            continue
        missions, sources, seqs, t_ns = cols[v.kind]
        rows = range(v.offset, v.offset + v.rows)
        if v.rows == 1:
            o = v.offset
            bad = o if sources[o] != k.source or missions[o] != k.mission_id else None
        else:
            bad = next((r for r in rows if sources[r] != k.source or missions[r] != k.mission_id), None)
        if bad is not None:
            err = SchemaError(f"envelope says {missions[bad]}/{sources[bad]}, key says {k.mission_id}/{k.source}",
                              reason="key_mismatch", field="source", value=sources[bad])
            intake._reject(payload, key, err)
            keep[v.kind][v.offset:v.offset + v.rows] = False
            fed.accepted.append(0), fed.first_t_ns.append(None), fed.kinds.append(None)
            continue
        stream = f"{k.mission_id}/{v.kind}/{k.source}"
        n = 0
        first_t = None
        with intake._lock:
            for r in rows:
                ok, gap = intake.tracker.offer(stream, seqs[r]) if intake.dedupe else (True, None)
                if gap is not None:
                    g = Gap(mission_id=k.mission_id, source=intake.component, observed_source=k.source,
                            observed_kind=v.kind, expected_seq=gap[0], received_seq=gap[1])
                    intake.gaps.append(g)
                    intake.counters.add("gaps")
                    intake.counters.add("missing", gap[1] - gap[0])
                    if intake.on_gap:
                        intake.on_gap(g)
                if ok:
                    n += 1
                    if first_t is None:
                        first_t = t_ns[r]
                else:
                    keep[v.kind][r] = False
                    intake.counters.add("duplicates")
        if n:
            counts[v.kind] = counts.get(v.kind, 0) + n
        fed.accepted.append(n), fed.first_t_ns.append(first_t), fed.kinds.append(v.kind)
    for kind, n in counts.items():
        intake.counters.add(f"in.{kind}", n)
    for kind, t in dec.tables.items():
        m = keep[kind]
        t = t if m.all() else t.filter(pa.array(m))
        if t.num_rows:
            fed.tables[kind] = t
    return fed
