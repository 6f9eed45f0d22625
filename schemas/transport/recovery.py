"""Recovery: fetch from the publishers' caches what a subscriber has not seen.

zenoh's RELIABLE is per hop: what is published while a subscriber is down, or while
its router restarts, never reaches it. Every `EventPublisher` keeps its recent
payloads behind ``imrisk/@cache/<mission>/<kind>/<source>`` (see `bus`), and a
`Recovery` beside an `Intake`:

1. asks ``<cache pattern>?head`` every ``interval_s`` (and at once after a gap): each
   live publisher of a matching stream answers the first and last seq it holds;
2. compares that with the intake's seq bookkeeping (`Intake.wanted`): seqs reported
   missing, and everything after the last one accepted that the publisher already held
   at the previous sweep (the tail no later event would reveal as a gap; waiting one
   sweep keeps it from racing events still on their way);
3. fetches exactly those ranges (``?from=A;to=B``) and feeds the payloads through the
   same path as live samples, so dedupe makes every event count once.

**A consumer with a backlog** (``backlog()`` true: it holds received payloads it has not
yet put through the intake) has the tail of every busy stream in hand already: fetching
it again would double its work exactly when it is behind (measured: a predictor 1-5 s
behind at 2 000 interactions/s spent 16 % of its CPU fetching and deduplicating its own
backlog). Such a sweep fetches only the ranges the intake reports missing (gaps a later
event revealed) and leaves the tail for a sweep without a backlog (``recovery.deferred``).

What it cannot repair: events of a publisher that is gone, or that its cache has
dropped (counted as ``recovery.unrecoverable``).

**A cache that never answers** is said out loud: a stream whose events keep arriving live
(its seq advanced in ``unanswered_sweeps`` sweeps, 3 by default) while no head query was
ever answered for it has no repair: its publisher serves no cache (a third-party client,
`receive`-only tools), or an ACL refuses the recorder's query or the publisher's reply
(zenoh tells neither side). That is counted (``recovery.unanswered``) and raised once per
stream as an `Alert` with ``alert_kind`` ``cache_unanswered`` through the intake's
``on_alert`` (rate-limited per mission), naming the cache key and the publishing source.
"""

from __future__ import annotations

import logging
import threading
from typing import Callable

import zenoh

from imrisk.schemas.errors import SchemaError, json_object
from imrisk.schemas.intake import Counters, Intake, _Lru, stream_of_key
from imrisk.schemas.keys import cache_key, event_key_of_cache, parse_event_key

log = logging.getLogger("imrisk.recovery")

__all__ = ["Recovery"]


MAX_SEQ = 2**63 - 1
UNANSWERED_SWEEPS = 3
CACHE_UNANSWERED = "cache_unanswered"


def _parse_head(raw: bytes) -> tuple[int, int]:
    """A cache head ``{"first": a, "last": b}`` with ``1 <= a <= b`` → (a, b), else SchemaError."""
    h = json_object(raw, reason="bad_head", field="head")
    for name in ("first", "last"):
        v = h.get(name)
        if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= MAX_SEQ:
            raise SchemaError(f"must be an integer 1..{MAX_SEQ}", reason="bad_head", field=name, value=v)
    if h["first"] > h["last"]:
        raise SchemaError("first > last", reason="bad_head", field="first", value=h["first"])
    return h["first"], h["last"]


class Recovery:
    """Repairs `intake`'s view of the streams matching `key_expr` from the publishers' caches.

    ``feed(payload, event_key)`` must be the consumer's own receive path (by default
    ``intake.feed``) so recovered payloads are recorded and counted like live ones.
    """

    def __init__(self, session: zenoh.Session, intake: Intake, key_expr: str,
                 feed: Callable[[bytes, str], list] | None = None, *, interval_s: float = 1.0,
                 timeout_s: float = 2.0, counters: Counters | None = None,
                 unanswered_sweeps: int = UNANSWERED_SWEEPS, backlog: Callable[[], bool] | None = None):
        self.session, self.intake = session, intake
        self.backlog = backlog
        self.unanswered_sweeps = unanswered_sweeps
        self._answered = _Lru(100_000)  # streams whose cache answered a head query (bounded)
        self._silent = _Lru(100_000)  # stream -> sweeps it advanced live with no cache answer
        self._last_next: dict[str, int] = {}
        self.pattern = cache_key(key_expr)
        self.feed = feed or intake.feed
        self.interval_s, self.timeout_s = interval_s, timeout_s
        self.counters = counters or intake.counters
        self.unrecoverable: dict[str, int] = {}
        self._prev_last: dict[str, int] = {}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        prev = intake.on_gap

        def on_gap(gap, _prev=prev):
            if _prev:
                _prev(gap)
            self._wake.set()
        intake.on_gap = on_gap

    def start(self) -> "Recovery":
        self._thread = threading.Thread(target=self._loop, name="recovery", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=self.timeout_s * 3 + 1)

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self.interval_s)
            self._wake.clear()
            if self._stop.is_set():
                break
            try:
                self.sweep()
            except Exception:  # the session may be closing; try again next time
                log.debug("recovery sweep failed", exc_info=True)
                self.counters.add("recovery.errors")

    def heads(self) -> dict[str, tuple[int, int]]:
        """event key → (first, last) seq held by its publisher's cache."""
        out: dict[str, tuple[int, int]] = {}
        for r in self.session.get(f"{self.pattern}?head", consolidation=zenoh.ConsolidationMode.NONE,
                                  timeout=self.timeout_s):
            if r.ok is None:
                self.counters.add("recovery.errors")
                continue
            try:
                key = event_key_of_cache(str(r.ok.key_expr))
                first, last = _parse_head(r.ok.payload.to_bytes())
            except (SchemaError, ValueError) as exc:  # a head we cannot trust: ignore the stream, count it
                log.info("bad cache head from %s: %s", r.ok.key_expr, exc)
                self.counters.add("recovery.bad_replies")
                continue
            out[key] = (first, last)
        return out

    def sweep(self) -> int:
        """One pass: heads, then fetch what is wanted. Returns the events accepted."""
        accepted = 0
        heads = self.heads()
        behind = self.backlog is not None and self.backlog()
        for key, (first, last) in sorted(heads.items()):
            stream = stream_of_key(parse_event_key(key))
            settled = min(last, self._prev_last.get(key, first - 1))
            ranges, lost = self.intake.wanted(stream, first, last)
            if behind and ranges:  # the tail (from the intake's next seq on) is in the consumer's backlog
                with self.intake._lock:
                    nxt = self.intake.tracker.next_seq.get(stream, self.intake.tracker.expect_first)
                cut = [(lo, min(hi, nxt - 1)) for lo, hi in ranges if lo <= nxt - 1]
                if cut != ranges:
                    self.counters.add("recovery.deferred")
                ranges = cut
            ranges = [(lo, min(hi, settled)) if hi == last else (lo, hi) for lo, hi in ranges]
            ranges = [(lo, hi) for lo, hi in ranges if lo <= hi]
            if lost:
                self.unrecoverable[stream] = lost
            else:
                self.unrecoverable.pop(stream, None)
            for lo, hi in ranges:
                accepted += self._fetch(key, lo, hi)
        self._prev_last = {key: last for key, (_, last) in heads.items()}
        self._watch_unanswered(heads)
        if accepted:
            self.counters.add("recovered", accepted)
            log.info("recovered %d events from publishers' caches", accepted)
        return accepted

    def _watch_unanswered(self, heads: dict[str, tuple[int, int]]) -> None:
        """Streams that advance live while their cache never answers (see the module docstring)."""
        for key in heads:
            self._answered.put(stream_of_key(parse_event_key(key)), True)
        with self.intake._lock:
            now = dict(self.intake.tracker.next_seq)
        for stream, nxt in now.items():
            prev = self._last_next.get(stream)
            if prev is None or nxt <= prev or stream in self._answered:
                continue
            n = self._silent.get(stream, 0) + 1
            self._silent.put(stream, n)
            if n == self.unanswered_sweeps:
                self._report_unanswered(stream)
        self._last_next = now

    def _report_unanswered(self, stream: str) -> None:
        mission, kind, source = stream.split("/")
        ck = cache_key(f"imrisk/{stream}")
        self.counters.add("recovery.unanswered")
        err = SchemaError(f"events of source {source} arrive but its cache {ck} answered no head query in "
                          f"{self.unanswered_sweeps} sweeps: what is lost in transit cannot be repaired (a publisher "
                          "without a cache, or an ACL refusing the query or its reply)",
                          reason=CACHE_UNANSWERED, field="key_expr", value=ck)
        log.warning("%s", err)
        self.intake._alert(mission, stream, err, rate_key=mission)

    def _fetch(self, key: str, lo: int, hi: int) -> int:
        n = 0
        for r in self.session.get(f"{cache_key(key)}?from={lo};to={hi}", consolidation=zenoh.ConsolidationMode.NONE,
                                  timeout=self.timeout_s):
            if r.ok is None:
                self.counters.add("recovery.errors")
                continue
            n += len(self.feed(r.ok.payload.to_bytes(), key))
        return n

    def stats(self) -> dict[str, int]:
        return {"recovery.unrecoverable": sum(self.unrecoverable.values())}
