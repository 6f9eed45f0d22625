"""`MemoryBus`: the bus port in one process, with no zenoh (a test double, and a way to run
pure services in a notebook).

It offers what services use of `imrisk.schemas.transport.bus.Bus` for events:
``publisher(mission, kind, source, first_seq)`` whose ``put(events)`` stamps source, seq
and mission and sends one wire payload; ``subscribe(key_expr, handler)`` whose
subscriber is an `Intake` (decode, validate, dedupe, gaps, dead letters — the very code
the zenoh subscriber runs; with ``inbox=`` it hands admitted payloads over instead); ``counters``, ``component``, ``close()`` and ``with``.

Delivery: synchronous, on the publishing thread, to every subscriber whose key
expression matches (`keys.key_matches`), in publication order, each payload once.
Queryables: ``answer(key_expr, respond)`` and ``ask(key, payload)``, as the predictor's
rank queryable uses them. There are no publisher caches (``recover=`` is accepted and
has nothing to do) and no liveliness tokens: services that need those are tested on
real zenoh (the `integration` tests). `tests/test_bus_contract.py` runs one suite
over this double and the real bus.
"""

from __future__ import annotations

import threading
from typing import Callable

from .events import Event
from .intake import Counters, Intake
from .publishing import StreamPublisher
from .keys import check_id, event_key, key_matches

__all__ = ["MemoryBus", "MemoryPublisher", "MemorySubscriber"]


class MemoryPublisher(StreamPublisher):
    """One stream's publisher: ``imrisk/<mission>/<kind>/<source>``, seqs from `first_seq`;
    each payload is delivered on the publishing thread once its seq is taken."""

    def _delivered(self, payload: bytes) -> None:
        self.bus.deliver(self.key, payload)

    def close(self) -> None:
        pass


class MemorySubscriber(Intake):
    """An `Intake` fed by the MemoryBus for every payload on a matching key."""

    def __init__(self, bus: "MemoryBus", key_expr: str, handler: Callable[[Event, str], None] | None = None, *,
                 recover: bool = False, recover_interval_s: float = 1.0,
                 inbox: Callable[[Intake, bytes, str], None] | None = None,
                 backlog: Callable[[], bool] | None = None, **kw):
        super().__init__(handler, component=bus.component, **kw)
        self.bus, self.key_expr, self.inbox = bus, key_expr, inbox
        self.recovery = None  # delivery never loses a payload: there is nothing to recover (nor a backlog to mind)

    def receive(self, payload: bytes, key: str) -> None:
        """A payload on a matching key: ingested, or admitted and handed to ``inbox`` (as
        the zenoh `EventSubscriber` does)."""
        if self.inbox is None:
            self.feed(payload, key)
        elif self.admit(key, len(payload)) != "over_rate":
            self.inbox(self, payload, key)

    def close(self) -> None:
        self.bus.unsubscribe(self)


class MemoryBus:
    """An in-process bus: publishers, subscribers, nothing else (see the module doc)."""

    def __init__(self, component: str = "imrisk"):
        self.component = check_id("component", component)
        self.counters = Counters()
        self._publishers: dict[str, MemoryPublisher] = {}
        self._subscribers: list[MemorySubscriber] = []
        self._answerers: list[tuple[str, Callable[[bytes], bytes]]] = []
        self._lock = threading.Lock()
        self._closed = False

    def publisher(self, mission_id: str, kind: str, source: str, first_seq: int = 1) -> MemoryPublisher:
        """The one publisher of this bus for the stream (asking again returns it, seq going on)."""
        key = event_key(mission_id, kind, source)
        with self._lock:
            p = self._publishers.get(key)
            if p is None:
                p = self._publishers[key] = MemoryPublisher(self, mission_id, kind, source, first_seq)
            return p

    def cache_bytes(self) -> int:
        """Its publishers keep no cache (`Bus.cache_bytes` counts a zenoh bus's)."""
        return 0

    def subscribe(self, key_expr: str, handler: Callable[[Event, str], None] | None = None, **kw) -> MemorySubscriber:
        s = MemorySubscriber(self, key_expr, handler, **kw)
        with self._lock:
            self._subscribers.append(s)
        return s

    def unsubscribe(self, sub: MemorySubscriber) -> None:
        with self._lock:
            if sub in self._subscribers:
                self._subscribers.remove(sub)

    def deliver(self, key: str, payload: bytes) -> None:
        """Hand one payload to every matching subscriber (also for raw payloads in tests)."""
        if self._closed:
            return
        with self._lock:
            subs = [s for s in self._subscribers if key_matches(s.key_expr, key)]
        for s in subs:
            s.receive(payload, key)

    def answer(self, key_expr: str, respond: Callable[[bytes], bytes], what: str) -> None:
        """Serve `ask` on ``key_expr`` with ``respond(payload) -> reply payload``."""
        with self._lock:
            self._answerers.append((key_expr, respond))

    def ask(self, key: str, payload: bytes = b"") -> list[bytes]:
        """The replies of every queryable matching ``key``, on this thread. What a responder
        raises reaches the asker as is (on zenoh, an `ImriskError` is an error reply)."""
        with self._lock:
            # zenoh answers when the two expressions intersect; here one side is a plain key
            found = [r for k, r in self._answerers if key_matches(k, key) or key_matches(key, k)]
        return [r(payload) for r in found]

    def close(self) -> None:
        self._closed = True
        with self._lock:
            self._subscribers.clear()
            self._answerers.clear()

    def __enter__(self) -> "MemoryBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
