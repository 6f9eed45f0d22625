"""`StreamPublisher`: what every publisher of one stream does, whatever carries it.

A stream is ``imrisk/<mission>/<kind>/<source>``. Its publisher stamps mission, source and
consecutive seqs on the events (`events.stamp_events`), encodes them as one payload and
hands it to the carrier; the seq counter moves only once the payload is encoded, so an
event that breaks the contract uses no seq. The zenoh `EventPublisher` and the
`MemoryPublisher` double differ only in the carrier: ``_send`` runs under the stream's
lock (in seq order), ``_delivered`` after it (where a synchronous carrier may call
subscribers that publish in turn)."""

from __future__ import annotations

import threading
from typing import Sequence

from .columnar import encode  # codec's bytes and errors, faster
from .events import Event, stamp_events
from .keys import event_key

__all__ = ["StreamPublisher"]


class StreamPublisher:
    def __init__(self, bus, mission_id: str, kind: str, source: str, first_seq: int = 1):
        self.bus, self.mission_id, self.kind, self.source = bus, mission_id, kind, source
        self.key = event_key(mission_id, kind, source)
        self.next_seq = first_seq
        self._lock = threading.Lock()

    def put(self, events: Event | Sequence[Event]) -> list[Event]:
        """Stamp source/seq/mission on the events, encode them as one payload, publish.

        Returns the stamped events. Raises SchemaError (nothing sent, no seq consumed)
        if an event violates the contract.
        """
        return self.put_payload(events)[0]

    def put_payload(self, events: Event | Sequence[Event]) -> tuple[list[Event], bytes]:
        """As `put`, and also return the payload as sent (to forward it without re-encoding)."""
        with self._lock:
            stamped = stamp_events(events, kind=self.kind, mission_id=self.mission_id, source=self.source,
                                   first_seq=self.next_seq)
            payload = encode(stamped)
            self._send(self.next_seq, len(stamped), payload)
            self.next_seq += len(stamped)
        self.bus.counters.add(f"out.{self.kind}", len(stamped))
        self._delivered(payload)
        return stamped, payload

    def _send(self, first_seq: int, n: int, payload: bytes) -> None:
        """Carry one payload of ``n`` events holding seqs ``first_seq``.. (under the lock)."""

    def _delivered(self, payload: bytes) -> None:
        """After the lock is released."""
