"""End-to-end acknowledgements over zenoh (issue #18): the recorder says what it holds,
the publisher compares. The payload and the bookkeeping are `imrisk.schemas.acks`.

- `Acknowledger` (in the recorder): once a flush has made a stream's events durable, it
  puts an ack on ``imrisk/@ack/<mission>/<kind>/<source>`` (`keys.ack_key`): the highest
  seq stored and the ranges below it not received. It repeats the ack of every stream
  updated in the last ``repeat_s`` (30 s) every ``every_s`` (1 s), so a publisher that
  subscribed late, or an ack lost on the way, is caught up (acks are idempotent, put
  with congestion control DROP: never blocking the recorder). A restarted recorder
  repeats the streams of its store (from the segment names) for ``repeat_s``.
- `AckWatch` (in a publisher: the mission driver): follows the acks of the streams it
  watches and raises, once per stream until it is acknowledged again, an `Alert` with
  ``alert_kind`` ``unacknowledged`` naming the key and the seq range put more than
  ``deadline_s`` ago that no recorder acknowledged: a put the router dropped (an ACL
  refusal, silent to zenoh's publisher as long as any subscriber matches), no recorder
  on the bus, or a recorder that is down or behind. `status()` names them too.

Limits: an ack says a recorder received the events, not which recorder (several
recorders: any one's ack counts); on a bus without an ACL anyone may put acks.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Iterable

import zenoh

from imrisk.schemas.acks import UNACKNOWLEDGED, AckLedger, encode_ack, parse_ack
from imrisk.schemas.errors import ConfigError, SchemaError
from imrisk.schemas.events import Alert
from imrisk.schemas.intake import Counters, _Lru
from imrisk.schemas.keys import ROOT, ack_key

log = logging.getLogger("imrisk.acks")

__all__ = ["Acknowledger", "AckWatch", "ACK_DEADLINE_S"]

ACK_DEADLINE_S = 30.0
_JSON = "application/json"


class Acknowledger:
    """A recorder's acks. `stored(refs)` after each flush, `tick()` from its flush loop.

    ``missing_of(stream)`` → the stream's missing seq ranges (the intake's bookkeeping);
    streams of ``skip_source`` (the recorder's own dead letters, gaps, alerts) are not
    acknowledged."""

    def __init__(self, session, missing_of: Callable[[str], Iterable[tuple[int, int]]], *, skip_source: str,
                 every_s: float = 1.0, repeat_s: float = 30.0, max_streams: int = 10_000, max_per_tick: int = 1000,
                 counters: Counters | None = None, clock: Callable[[], float] = time.monotonic):
        self.session, self.missing_of, self.skip_source = session, missing_of, skip_source
        self.every_s, self.repeat_s, self.max_per_tick, self.clock = every_s, repeat_s, max_per_tick, clock
        self.counters = counters or Counters()
        self._last: _Lru = _Lru(max_streams)  # stream -> (highest seq stored, when it last moved)
        self._lock = threading.Lock()
        self._next_tick = 0.0

    def seed(self, stream: str, last_seq: int) -> None:
        """A stream the store holds up to `last_seq` (at start): repeated for ``repeat_s``."""
        if not stream.endswith("/" + self.skip_source):
            with self._lock:
                self._last.put(stream, (last_seq, self.clock()))

    def stored(self, refs) -> None:
        """Segments just made durable (`storage.layout.SegmentRef`): ack their streams now."""
        moved = set()
        with self._lock:
            now = self.clock()
            for r in refs:
                if r.source == self.skip_source:
                    continue
                stream = f"{r.mission_id}/{r.kind}/{r.source}"
                prev = self._last.get(stream, (0, now))[0]
                self._last.put(stream, (max(prev, r.last_seq), now))
                moved.add(stream)
        for stream in moved:
            self._send(stream)

    def tick(self) -> None:
        """Every ``every_s``: repeat the acks of the streams updated in the last ``repeat_s``."""
        now = self.clock()
        if now < self._next_tick:
            return
        self._next_tick = now + self.every_s
        with self._lock:
            recent = [s for s, (_, t) in self._last.items() if now - t < self.repeat_s][-self.max_per_tick:]
        for stream in recent:
            self._send(stream)

    def _send(self, stream: str) -> None:
        with self._lock:
            entry = self._last.get(stream)
        if entry is None:
            return
        last = entry[0]
        try:
            payload = encode_ack(last, sorted(self.missing_of(stream)))
            self.session.put(ack_key(f"{ROOT}/{stream}"), payload, encoding=_JSON,
                             congestion_control=zenoh.CongestionControl.DROP)
            self.counters.add("acks.sent")
        except Exception:  # an ack is advisory and repeated: never stop the recorder
            log.exception("ack of %s not sent", stream)
            self.counters.add("acks.errors")


class AckWatch:
    """Compares what watched publishers put with the recorders' acks (module docstring).

    ``on_alert(Alert)`` is called from the watch thread, once per stream each time it
    becomes overdue (again only after it was fully acknowledged). ``deadline_s`` must be
    > 0. Counters: ``acks.received``, ``acks.rejects`` (bad ack payloads, typed errors
    logged), ``acks.unacknowledged`` (alerts raised)."""

    def __init__(self, bus, *, deadline_s: float = ACK_DEADLINE_S, on_alert: Callable[[Alert], None] | None = None,
                 check_s: float | None = None, clock: Callable[[], float] = time.monotonic):
        if not deadline_s > 0:
            raise ConfigError("must be a number of seconds > 0", field="ack_deadline_s", value=deadline_s)
        self.bus, self.deadline_s, self.on_alert, self.clock = bus, deadline_s, on_alert, clock
        self.check_s = check_s if check_s is not None else min(1.0, deadline_s / 4)
        self.counters = bus.counters
        self.ledger = AckLedger()
        self.alerts: list[Alert] = []
        self._alerted: set[str] = set()
        self._streams: dict[str, str] = {}  # stream -> event key
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="ack-watch", daemon=True)
        self._thread.start()

    def watch(self, pub):
        """Follow the acks of an `EventPublisher`'s stream (before its first put); → `pub`."""
        stream = self._follow(pub.key)
        pub.on_sent = lambda lo, hi: self._sent(stream, lo, hi)
        return pub

    def expect(self, key: str, seq: int) -> None:
        """Expect a recorder to acknowledge `seq` of another publisher's stream `key` (an
        Outcome a worker returned to the driver and published itself)."""
        self._sent(self._follow(key), seq, seq)

    def acked(self, key: str, seq: int) -> bool:
        """False while `seq` of `key` was put or expected and is not acknowledged."""
        with self._lock:
            return not self.ledger.is_pending(key.split("/", 1)[1], seq)

    def forget(self, key: str, seq: int) -> None:
        """Stop expecting `seq` of `key` (its task ran again: the new outcome is expected)."""
        stream = key.split("/", 1)[1]
        with self._lock:
            self.ledger.forget(stream, seq)
            if not self.ledger.pending(stream):
                self._alerted.discard(stream)

    def _follow(self, key: str) -> str:
        stream = key.split("/", 1)[1]
        with self._lock:
            if stream in self._streams:
                return stream
            self._streams[stream] = key
        self.bus.declare(self.bus.session.declare_subscriber(ack_key(key), lambda s: self._on_ack(stream, s)))
        return stream

    def _sent(self, stream: str, lo: int, hi: int) -> None:
        with self._lock:
            self.ledger.sent(stream, lo, hi, self.clock())

    def _on_ack(self, stream: str, sample) -> None:
        try:
            ack = parse_ack(sample.payload.to_bytes())
        except SchemaError as err:
            self.counters.add("acks.rejects")
            log.warning("bad ack on %s: %s", sample.key_expr, err)
            return
        self.counters.add("acks.received")
        with self._lock:
            self.ledger.ack(stream, ack)
            if not self.ledger.pending(stream):
                self._alerted.discard(stream)

    def check(self) -> list[Alert]:
        """Raise the alerts due now (the watch thread calls this every ``check_s``)."""
        with self._lock:
            due = {s: v for s, v in self.ledger.overdue(self.clock(), self.deadline_s).items() if s not in self._alerted}
            self._alerted.update(due)
        out = []
        for stream, (lo, hi, age) in sorted(due.items()):
            key = self._streams[stream]
            a = Alert(mission_id=stream.split("/", 1)[0], source=self.bus.component, model_key="",
                      alert_kind=UNACKNOWLEDGED, value=float(lo),
                      message=(f"{key}: seqs {lo}..{hi} put up to {age:.0f} s ago were not acknowledged by any "
                               f"recorder within {self.deadline_s:g} s: dropped at the router (e.g. an ACL refusal), "
                               "no recorder on the bus, or the recorder is down or behind")[:1024])
            self.counters.add("acks.unacknowledged")
            log.warning("%s", a.message)
            self.alerts.append(a)
            out.append(a)
            if self.on_alert:
                try:
                    self.on_alert(a)
                except Exception:
                    log.exception("on_alert failed")
        return out

    def status(self, older_than_s: float | None = None) -> dict[str, str]:
        """key → what of it was put more than `older_than_s` (default: the deadline) ago and
        is not acknowledged (e.g. ``"seqs 1..5 unacknowledged for 31 s"``)."""
        with self._lock:
            due = self.ledger.overdue(self.clock(), self.deadline_s if older_than_s is None else older_than_s)
        return {self._streams[s]: f"seqs {lo}..{hi} unacknowledged for {age:.0f} s" for s, (lo, hi, age) in due.items()}

    def pending(self) -> int:
        with self._lock:
            return self.ledger.pending()

    def wait(self, timeout_s: float) -> bool:
        """Block until every watched put is acknowledged (True) or `timeout_s` passes."""
        end = time.monotonic() + timeout_s
        while self.pending():
            if time.monotonic() >= end:
                return False
            time.sleep(0.05)
        return True

    def _loop(self) -> None:
        while not self._stop.wait(self.check_s):
            try:
                self.check()
            except Exception:
                log.exception("ack check failed")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
