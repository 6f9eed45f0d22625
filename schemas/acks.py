"""End-to-end acknowledgements, the pure part (issue #18): what a recorder says it holds
of a stream, and what a publisher compares it with. No zenoh, no clock of its own.

Why: an ACL drops a forbidden put **at the router** and tells nobody; the publisher's
matching status stays true as long as any subscriber matches the key, so a refused put
looks exactly like a delivered one. Only the far end can say what arrived. A recorder
(`transport.acks.Acknowledger`) therefore publishes, per stream, an `Ack` on
``imrisk/@ack/<mission>/<kind>/<source>`` (`keys.ack_key`) once the stream's events are
durable, and a publisher (`transport.acks.AckWatch`) keeps an `AckLedger` of what it put
and raises ``unacknowledged`` when a put has no ack after a deadline.

The ack payload is UTF-8 JSON ``{"last": H, "missing": [[a, b], ...]}``: every seq ≤ H of
the stream was received by the recorder (stored durably, or rejected with a DeadLetter
the publisher can read after its seq was read; a payload rejected before its seq could be
read stays missing) except the inclusive ranges in ``missing``
(at most `MAX_ACK_RANGES`; a recorder missing more ranges acknowledges only up to below
the first range it could not list).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from .errors import SchemaError, json_object

__all__ = ["Ack", "encode_ack", "parse_ack", "AckLedger", "MAX_ACK_RANGES", "MAX_PENDING_RANGES", "UNACKNOWLEDGED"]

MAX_ACK_RANGES = 64
#: Put ranges a ledger remembers per stream; beyond it the two oldest merge (the earlier time kept).
MAX_PENDING_RANGES = 1024
UNACKNOWLEDGED = "unacknowledged"
_MAX_SEQ = 2**64 - 1


@dataclass(frozen=True, slots=True)
class Ack:
    """A recorder's word on one stream: every seq ≤ ``last`` except ``missing`` arrived."""

    last: int
    missing: tuple[tuple[int, int], ...] = ()

    def covers(self, seq: int) -> bool:
        return seq <= self.last and not any(a <= seq <= b for a, b in self.missing)


def encode_ack(last: int, missing=()) -> bytes:
    """The ack payload for `last` and the missing ranges (sorted, inclusive) below it.
    More than `MAX_ACK_RANGES` ranges: `last` drops to below the first one not listed."""
    ranges = [(int(a), int(min(b, last))) for a, b in missing if a <= last]
    if len(ranges) > MAX_ACK_RANGES:
        last = ranges[MAX_ACK_RANGES][0] - 1
        ranges = ranges[:MAX_ACK_RANGES]
    return json.dumps({"last": int(last), "missing": [list(r) for r in ranges]}, separators=(",", ":")).encode()


def _seq(v, field: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= _MAX_SEQ:
        raise SchemaError("must be an integer seq >= 0", reason="bad_ack", field=field, value=v)
    return v


def parse_ack(raw: bytes) -> Ack:
    """An ack payload → `Ack`, or SchemaError(reason="bad_ack") naming the field and value."""
    doc = json_object(raw, reason="bad_ack", field="ack")
    last = _seq(doc.get("last"), "last")
    missing = doc.get("missing", [])
    if not isinstance(missing, list) or len(missing) > MAX_ACK_RANGES:
        raise SchemaError(f"must be a list of at most {MAX_ACK_RANGES} [lo, hi] ranges", reason="bad_ack",
                          field="missing", value=repr(missing)[:64])
    ranges = []
    for r in missing:
        if not isinstance(r, list) or len(r) != 2:
            raise SchemaError("a range is [lo, hi]", reason="bad_ack", field="missing", value=repr(r)[:64])
        a, b = _seq(r[0], "missing"), _seq(r[1], "missing")
        if b < a or b > last:
            raise SchemaError("a range is lo <= hi <= last", reason="bad_ack", field="missing", value=r)
        ranges.append((a, b))
    return Ack(last, tuple(ranges))


class AckLedger:
    """What one publisher put and no recorder has acknowledged yet, per stream.

    ``sent(stream, lo, hi, t)`` records seqs lo..hi put at time `t` (any monotonic clock,
    seconds); ``ack(stream, Ack)`` forgets what the ack covers; ``overdue(t, deadline_s)``
    lists, per stream, the range of the seqs put more than `deadline_s` ago and still not
    acknowledged. Memory: at most `MAX_PENDING_RANGES` ranges per stream: consecutive puts
    within `merge_s` of a range's first put join it (so a put's time is known to within
    `merge_s`, early rather than late); beyond the cap the two oldest ranges merge."""

    def __init__(self, max_ranges: int = MAX_PENDING_RANGES, merge_s: float = 1.0):
        self.max_ranges, self.merge_s = max_ranges, merge_s
        self._pending: dict[str, list[list]] = {}  # stream -> [[lo, hi, t_first_put], ...] by lo

    def sent(self, stream: str, lo: int, hi: int, t: float) -> None:
        p = self._pending.setdefault(stream, [])
        if p and p[-1][1] + 1 == lo and t - p[-1][2] < self.merge_s:
            p[-1][1] = hi  # consecutive and close in time: one range, the time of its first put
        else:
            p.append([lo, hi, t])
        while len(p) > self.max_ranges:
            a, b = p.pop(0), p[0]
            b[0], b[2] = a[0], min(a[2], b[2])

    def ack(self, stream: str, ack: Ack) -> None:
        p = self._pending.get(stream)
        if not p:
            return
        holes = list(ack.missing) + [(ack.last + 1, _MAX_SEQ)]
        out = []
        for lo, hi, t in p:
            for a, b in holes:  # what is still unacknowledged of lo..hi: its overlap with the holes
                x, y = max(lo, a), min(hi, b)
                if x <= y:
                    out.append([x, y, t])
        if out:
            self._pending[stream] = out
        else:
            del self._pending[stream]

    def forget(self, stream: str, seq: int) -> None:
        """Stop waiting for `seq` of `stream` (superseded: the driver ran its task again)."""
        out = []
        for lo, hi, t in self._pending.get(stream, ()):
            parts = ((lo, seq - 1), (seq + 1, hi)) if lo <= seq <= hi else ((lo, hi),)
            out += [[a, b, t] for a, b in parts if a <= b]
        if out:
            self._pending[stream] = out
        else:
            self._pending.pop(stream, None)

    def is_pending(self, stream: str, seq: int) -> bool:
        """True if `seq` of `stream` was put (`sent`) and is not acknowledged yet."""
        return any(lo <= seq <= hi for lo, hi, _ in self._pending.get(stream, ()))

    def pending(self, stream: str | None = None) -> int:
        """Seqs not acknowledged (of one stream, or of all)."""
        streams = [stream] if stream is not None else list(self._pending)
        return sum(hi - lo + 1 for s in streams for lo, hi, _ in self._pending.get(s, ()))

    def overdue(self, t: float, deadline_s: float) -> dict[str, tuple[int, int, float]]:
        """stream → (first, last seq, seconds since the oldest put) of its puts older than
        `deadline_s` and unacknowledged (the range may enclose acknowledged seqs)."""
        out = {}
        for stream, p in self._pending.items():
            old = [(lo, hi, ts) for lo, hi, ts in p if t - ts >= deadline_s]
            if old:
                out[stream] = (old[0][0], old[-1][1], t - min(ts for _, _, ts in old))
        return out
