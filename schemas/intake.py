"""Intake: the boundary every received payload crosses (no zenoh, no files).

`Intake.feed(payload, key_expr)` decodes and validates a payload, checks that its
envelope matches its key, accepts each ``(source, seq)`` once, reports gaps, and turns
anything malformed into a counted `DeadLetter`. Used by bus subscribers and by replays
from recordings, so both apply exactly the same rules.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
from typing import Callable, Iterable

from .codec import decode
from .errors import SchemaError
from .events import DeadLetter, Event, Gap
from .keys import mission_of_key, parse_event_key

log = logging.getLogger("imrisk.intake")

__all__ = ["SeqTracker", "Counters", "Intake", "stream_of", "stream_of_key"]


def stream_of(ev: Event) -> str:
    """The stream an event's seq counts in: its key expression's (mission, kind, source).

    seq is gap-free per stream, so a subscriber to one kind sees no false gaps from a
    source that publishes several kinds.
    """
    return f"{ev.mission_id}/{ev.KIND}/{ev.source}"


def stream_of_key(key) -> str:
    """The stream of a parsed event key (`keys.EventKey`): the same string as `stream_of`."""
    return f"{key.mission_id}/{key.kind}/{key.source}"


class SeqTracker:
    """Per-stream identity bookkeeping: accept each ``(stream, seq)`` once, report gaps.

    ``expect_first`` is the seq a new source is expected to start at (1); a first event
    with a higher seq reports the missing prefix as a gap. Missing seqs are remembered
    (up to ``max_missing`` per source) so a late or replayed copy fills its gap once.
    """

    def __init__(self, expect_first: int = 1, max_missing: int = 100_000):
        self.expect_first = expect_first
        self.max_missing = max_missing
        self.next_seq: dict[str, int] = {}
        self.missing: dict[str, set[int]] = collections.defaultdict(set)

    def seed(self, stream: str, last_seq: int, missing: Iterable[int] = ()) -> None:
        """Resume from stored history: everything ≤ last_seq except `missing` was seen."""
        self.next_seq[stream] = max(self.next_seq.get(stream, 0), last_seq + 1)
        self.missing[stream].update(missing)

    def offer(self, source: str, seq: int) -> tuple[bool, tuple[int, int] | None]:
        """→ (accept, gap) where gap = (expected, received) if seq jumped ahead."""
        nxt = self.next_seq.get(source, self.expect_first)
        if seq == nxt:
            self.next_seq[source] = seq + 1
            return True, None
        if seq > nxt:
            miss = self.missing[source]
            if len(miss) + (seq - nxt) <= self.max_missing:
                miss.update(range(nxt, seq))
            self.next_seq[source] = seq + 1
            return True, (nxt, seq)
        miss = self.missing.get(source)
        if miss and seq in miss:
            miss.discard(seq)
            return True, None
        return False, None


class Counters:
    """Thread-safe named counters (events in/out, rejects by reason, duplicates, gaps)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._c: collections.Counter[str] = collections.Counter()

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._c[name] += n

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._c)

    def __getitem__(self, name: str) -> int:
        with self._lock:
            return self._c.get(name, 0)


class Intake:
    """Decode → validate → match key → dedupe → deliver; rejects become DeadLetters.

    ``handler(event, key_expr)`` receives accepted events (default: ``self.queue``).
    ``on_reject(DeadLetter)`` / ``on_gap(Gap)`` are optional. Counters: ``in.<kind>``,
    ``rejects``, ``rejects.<reason>``, ``duplicates``, ``gaps``, ``missing``.
    """

    def __init__(self, handler: Callable[[Event, str], None] | None = None, *, component: str = "imrisk",
                 on_reject: Callable[[DeadLetter], None] | None = None, on_gap: Callable[[Gap], None] | None = None,
                 tracker: SeqTracker | None = None, dedupe: bool = True, keep_dead_letters: int = 1000):
        self.component = component
        self.queue: queue.Queue = queue.Queue()
        self.handler = handler or (lambda ev, key: self.queue.put((ev, key)))
        self.on_reject, self.on_gap = on_reject, on_gap
        self.tracker = tracker or SeqTracker()
        self.dedupe = dedupe
        self.counters = Counters()
        self.dead_letters: collections.deque[DeadLetter] = collections.deque(maxlen=keep_dead_letters)
        self.gaps: list[Gap] = []
        self._lock = threading.Lock()

    def feed(self, payload: bytes, key: str) -> list[Event]:
        """Process one payload as if it arrived on `key`; returns the accepted events."""
        try:
            k = parse_event_key(key)
            events = decode(payload, expect_kind=k.kind)
            for e in events:
                if e.source != k.source or e.mission_id != k.mission_id:
                    raise SchemaError(f"envelope says {e.mission_id}/{e.source}, key says {k.mission_id}/{k.source}",
                                      reason="key_mismatch", field="source", value=e.source)
        except SchemaError as err:
            self._reject(payload, key, err)
            return []
        accepted: list[Event] = []
        with self._lock:
            for e in events:
                ok, gap = self.tracker.offer(stream_of(e), e.seq) if self.dedupe else (True, None)
                if gap is not None:
                    g = Gap(mission_id=e.mission_id, source=self.component, observed_source=e.source,
                            observed_kind=e.KIND, expected_seq=gap[0], received_seq=gap[1])
                    self.gaps.append(g)
                    self.counters.add("gaps")
                    self.counters.add("missing", gap[1] - gap[0])
                    if self.on_gap:
                        self.on_gap(g)
                if ok:
                    accepted.append(e)
                else:
                    self.counters.add("duplicates")
        for e in accepted:
            self.counters.add(f"in.{e.KIND}")
            self.handler(e, key)
        return accepted

    def wanted(self, stream: str, first: int, last: int) -> tuple[list[tuple[int, int]], int]:
        """What of ``first..last`` (a publisher's cache of `stream`) this intake has not accepted.

        → (ranges ``[(lo, hi), ...]`` to fetch, count of seqs still missing below ``first``
        that no cache holds any more). A stream never seen counts from ``expect_first``.
        """
        with self._lock:
            nxt = self.tracker.next_seq.get(stream, self.tracker.expect_first)
            miss = self.tracker.missing.get(stream) or set()
            seqs = sorted(s for s in miss if first <= s <= last)
            evicted = sum(1 for s in miss if s < first)
        ranges: list[tuple[int, int]] = []
        for s in seqs:
            if ranges and s == ranges[-1][1] + 1:
                ranges[-1] = (ranges[-1][0], s)
            else:
                ranges.append((s, s))
        lo = max(nxt, first)
        if lo <= last:
            if ranges and ranges[-1][1] + 1 >= lo:
                ranges[-1] = (ranges[-1][0], last)
            else:
                ranges.append((lo, last))
        if nxt < first:  # never seen nxt..first-1 and no cache has them
            evicted += first - nxt
        return ranges, evicted

    def _reject(self, payload: bytes, key: str, err: SchemaError) -> None:
        self.counters.add(f"rejects.{err.reason}")
        self.counters.add("rejects")
        mission = mission_of_key(key)
        dl = DeadLetter(mission_id=mission, source=self.component, key_expr=key[:1024], reason=err.reason,
                        field_name=str(err.field), value=repr(err.value)[:256], message=str(err)[:1024],
                        payload=bytes(payload))
        self.dead_letters.append(dl)
        log.info("rejected payload on %s: %s", key, err)
        if self.on_reject:
            self.on_reject(dl)
