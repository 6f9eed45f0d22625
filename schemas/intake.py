"""Intake: the boundary every received payload crosses (no zenoh, no files).

`Intake.feed(payload, key_expr)` decodes and validates a payload, checks that its
envelope matches its key, accepts each ``(source, seq)`` once, reports gaps, and turns
anything malformed into a counted `DeadLetter`. Used by bus subscribers and by replays
from recordings, so both apply exactly the same rules.
"""

from __future__ import annotations

import bisect
import collections
import hashlib
import logging
import queue
import sys
import threading
import time
from dataclasses import replace
from typing import Callable, Iterable

from .codec import decode
from .errors import SchemaError
from .events import Alert, DeadLetter, Detection, Event, Gap, Plan
from .keys import mission_of_key, parse_event_key
from .onerow import digest
from .plans import INTERACTION_KINDS, UNANNOUNCED, Plans

log = logging.getLogger("imrisk.intake")

__all__ = ["SeqTracker", "SeqRanges", "Counters", "Intake", "Admission", "stream_of", "stream_of_key",
           "MAX_SEQ_JUMP", "MAX_MISSING_RANGES", "DEAD_LETTER_PREFIX_BYTES", "dead_letter", "HOLD_UNANNOUNCED_S",
           "MAX_HELD_UNANNOUNCED", "envelope_error", "envelope_error_rows", "Rows"]


def stream_of(ev: Event) -> str:
    """The stream an event's seq counts in: its key expression's (mission, kind, source).

    seq is gap-free per stream, so a subscriber to one kind sees no false gaps from a
    source that publishes several kinds.
    """
    return f"{ev.mission_id}/{ev.KIND}/{ev.source}"


def stream_of_key(key) -> str:
    """The stream of a parsed event key (`keys.EventKey`): the same string as `stream_of`."""
    return f"{key.mission_id}/{key.kind}/{key.source}"


#: The largest forward step of a stream's seq that is taken as a gap (default). An honest
#: gap is what a publisher sent while a subscriber was away: 2**24 seqs is 4.6 hours of a
#: 1 kHz stream. A bigger step is a `seq_jump`: rejected, the stream's bookkeeping untouched.
MAX_SEQ_JUMP = 2**24
#: Missing-seq ranges remembered per stream (a range is two ints whatever its length).
MAX_MISSING_RANGES = 4096
#: Payload bytes a DeadLetter keeps (with the full length and SHA-256 of the payload).
DEAD_LETTER_PREFIX_BYTES = 256
#: How long an unannounced event is held for a plan that would announce it, and how many
#: (per intake) are held at most; beyond either it is dead-lettered ``unannounced``.
HOLD_UNANNOUNCED_S = 10.0
MAX_HELD_UNANNOUNCED = 1000


class SeqRanges:
    """A set of ints kept as sorted, disjoint, inclusive ranges ``[(lo, hi), ...]``.

    Memory is per range, not per int: the range ``[1, 2**62)`` costs what ``[4, 4]`` does.
    At most ``max_ranges`` ranges are kept; adding more forgets the lowest ones (the oldest
    gaps of a stream) and returns how many ints were forgotten.
    """

    __slots__ = ("_lo", "_hi", "max_ranges")

    def __init__(self, ranges: Iterable[tuple[int, int]] = (), max_ranges: int = MAX_MISSING_RANGES):
        self._lo: list[int] = []
        self._hi: list[int] = []
        self.max_ranges = max_ranges
        for lo, hi in ranges:
            self.add(lo, hi)

    def add(self, lo: int, hi: int) -> int:
        """Add ``lo..hi`` (inclusive); → ints forgotten to stay within ``max_ranges``."""
        if hi < lo:
            return 0
        i = bisect.bisect_left(self._hi, lo - 1)  # first range that may touch or follow lo
        j = i
        while j < len(self._lo) and self._lo[j] <= hi + 1:
            lo, hi = min(lo, self._lo[j]), max(hi, self._hi[j])
            j += 1
        self._lo[i:j] = [lo]
        self._hi[i:j] = [hi]
        forgotten = 0
        while len(self._lo) > self.max_ranges:
            forgotten += self._hi.pop(0) - self._lo.pop(0) + 1
        return forgotten

    def discard(self, x: int) -> bool:
        """Remove one int; True if it was in the set."""
        i = bisect.bisect_left(self._hi, x)
        if i == len(self._lo) or self._lo[i] > x:
            return False
        lo, hi = self._lo[i], self._hi[i]
        parts = [(a, b) for a, b in ((lo, x - 1), (x + 1, hi)) if a <= b]
        self._lo[i:i + 1] = [a for a, _ in parts]
        self._hi[i:i + 1] = [b for _, b in parts]
        return True

    def __contains__(self, x: int) -> bool:
        i = bisect.bisect_left(self._hi, x)
        return i < len(self._lo) and self._lo[i] <= x

    def __len__(self) -> int:
        """Number of ranges (not of ints: see `count`)."""
        return len(self._lo)

    def __bool__(self) -> bool:
        return bool(self._lo)

    def __iter__(self):
        return iter(zip(self._lo, self._hi))

    def __eq__(self, other) -> bool:
        if isinstance(other, SeqRanges):
            return self._lo == other._lo and self._hi == other._hi
        return NotImplemented

    def __repr__(self) -> str:
        return f"SeqRanges({list(self)!r})"

    @property
    def count(self) -> int:
        """How many ints the ranges hold."""
        return sum(b - a + 1 for a, b in self)

    def clip(self, first: int, last: int) -> list[tuple[int, int]]:
        """The ranges intersected with ``first..last``."""
        return [(max(a, first), min(b, last)) for a, b in self if b >= first and a <= last]

    def count_below(self, first: int) -> int:
        return sum(min(b, first - 1) - a + 1 for a, b in self if a < first)


class SeqTracker:
    """Per-stream identity bookkeeping: accept each ``(stream, seq)`` once, report gaps.

    ``expect_first`` is the seq a new source is expected to start at (1); a first event
    with a higher seq reports the missing prefix as a gap. Missing seqs are remembered as
    ranges (`SeqRanges`, up to ``max_missing_ranges`` per stream) so a late or replayed
    copy fills its gap once.

    A seq more than ``max_jump`` ahead of what a stream has reached (`MAX_SEQ_JUMP`) is a
    ``seq_jump``: rejected, and nothing about the stream changes, so one forged seq (2**62)
    can neither make later real events look like duplicates nor record a gap of 10**18.
    A stream never seen whose first seq is beyond ``max_jump`` is joined there (a
    subscriber that starts late on a long-running stream); its prefix is not tracked.
    """

    def __init__(self, expect_first: int = 1, max_missing_ranges: int = MAX_MISSING_RANGES,
                 max_jump: int = MAX_SEQ_JUMP):
        if max_jump < 1:
            raise SchemaError("must be >= 1", reason="bad_option", field="max_jump", value=max_jump)
        self.expect_first = expect_first
        self.max_missing_ranges = max_missing_ranges
        self.max_jump = max_jump
        self.next_seq: dict[str, int] = {}
        self.missing: dict[str, SeqRanges] = {}
        self.forgotten = 0  # missing seqs no longer tracked (ranges over the cap)

    def _miss(self, stream: str) -> SeqRanges:
        m = self.missing.get(stream)
        if m is None:
            m = self.missing[stream] = SeqRanges(max_ranges=self.max_missing_ranges)
        return m

    def seed(self, stream: str, last_seq: int, missing: Iterable = ()) -> None:
        """Resume from stored history: everything ≤ last_seq except `missing` was seen.

        `missing` holds ``(lo, hi)`` ranges (or single ints, the older form)."""
        self.next_seq[stream] = max(self.next_seq.get(stream, 0), last_seq + 1)
        m = self._miss(stream)
        for r in missing:
            lo, hi = (r, r) if isinstance(r, int) else r
            self.forgotten += m.add(lo, hi)

    def offer(self, source: str, seq: int) -> tuple[bool, tuple[int, int] | None, str]:
        """→ (accept, gap, verdict): gap = (expected, received) if seq jumped ahead within
        ``max_jump``; verdict is "new", "gap", "fill", "duplicate" or "seq_jump"."""
        seen = source in self.next_seq
        nxt = self.next_seq.get(source, self.expect_first)
        if seq == nxt:
            self.next_seq[source] = seq + 1
            return True, None, "new"
        if seq > nxt:
            if seq - nxt > self.max_jump:
                if seen:
                    return False, None, "seq_jump"
                self.next_seq[source] = seq + 1  # joined a long-running stream late
                return True, None, "new"
            self.forgotten += self._miss(source).add(nxt, seq - 1)
            self.next_seq[source] = seq + 1
            return True, (nxt, seq), "gap"
        miss = self.missing.get(source)
        if miss and miss.discard(seq):
            return True, None, "fill"
        return False, None, "duplicate"

    def horizon(self, stream: str) -> int:
        """The highest seq of `stream` that would not be a `seq_jump` now."""
        return self.next_seq.get(stream, self.expect_first) - 1 + self.max_jump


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


def dead_letter(payload: bytes, key: str, err: SchemaError, component: str) -> DeadLetter:
    """The bounded record of a rejected payload: its first `DEAD_LETTER_PREFIX_BYTES`
    bytes, its length and its SHA-256, with why (never the whole payload)."""
    return DeadLetter(mission_id=mission_of_key(key), source=component, key_expr=str(key)[:1024], reason=err.reason,
                      field_name=str(err.field), value=repr(err.value)[:256], message=str(err)[:1024],
                      payload=bytes(payload[:DEAD_LETTER_PREFIX_BYTES]), payload_bytes=len(payload),
                      payload_sha256=hashlib.sha256(payload).hexdigest())


def envelope_error(events: list[Event], key) -> SchemaError | None:
    """The ``key_mismatch`` of the first event whose mission or source is not its key's
    (`keys.EventKey`), or None."""
    for e in events:
        if e.source != key.source or e.mission_id != key.mission_id:
            return _key_mismatch(e.mission_id, e.source, key)
    return None


def envelope_error_rows(missions: list[str], sources: list[str], key) -> SchemaError | None:
    """`envelope_error` of rows given by their mission and source columns."""
    m, s = key.mission_id, key.source
    for mission, source in zip(missions, sources):
        if source != s or mission != m:
            return _key_mismatch(mission, source, key)
    return None


def _key_mismatch(mission_id: str, source: str, key) -> SchemaError:
    return SchemaError(f"envelope says {mission_id}/{source}, key says {key.mission_id}/{key.source}",
                       reason="key_mismatch", field="source", value=source)


class _Bucket:
    __slots__ = ("tokens", "t")

    def __init__(self, tokens: float, t: float):
        self.tokens, self.t = tokens, t


class Admission:
    """Per-source budgets at the door, before anything is decoded (Kafka's
    ``message.max.bytes`` and quotas, in spirit).

    - ``max_payload_bytes``: a bigger payload is dropped unread (reason ``too_large``);
    - ``bytes_per_s`` / ``burst_bytes``: a token bucket per key source; a payload over it
      is dropped unread (``over_rate``) and counted, not dead-lettered: the seq
      bookkeeping is untouched, so a real event dropped here is fetched again from its
      publisher's cache by `recovery` once the source is within budget;
    - ``dead_letters_per_s`` / ``dead_letter_burst``: how many DeadLetters one source may
      cause; beyond that rejects are only counted (``dead_letters_suppressed``).

    At most ``max_sources`` buckets are kept (the least recently used is forgotten).
    """

    def __init__(self, *, max_payload_bytes: int = 4 * 1024 * 1024, bytes_per_s: float = 8 * 1024 * 1024,
                 burst_bytes: float = 32 * 1024 * 1024, dead_letters_per_s: float = 10.0,
                 dead_letter_burst: float = 50.0, max_sources: int = 10_000,
                 clock: Callable[[], float] = time.monotonic):
        for name, v in (("max_payload_bytes", max_payload_bytes), ("bytes_per_s", bytes_per_s),
                        ("burst_bytes", burst_bytes), ("dead_letters_per_s", dead_letters_per_s),
                        ("dead_letter_burst", dead_letter_burst), ("max_sources", max_sources)):
            if not v > 0:
                raise SchemaError("must be > 0", reason="bad_option", field=name, value=v)
        self.max_payload_bytes = max_payload_bytes
        self.bytes_per_s, self.burst_bytes = bytes_per_s, burst_bytes
        self.dead_letters_per_s, self.dead_letter_burst = dead_letters_per_s, dead_letter_burst
        self.max_sources, self.clock = max_sources, clock
        self._bytes: collections.OrderedDict[str, _Bucket] = collections.OrderedDict()
        self._dls: collections.OrderedDict[str, _Bucket] = collections.OrderedDict()
        self._lock = threading.Lock()

    def _take(self, table, source: str, n: float, rate: float, burst: float) -> bool:
        now = self.clock()
        b = table.get(source)
        if b is None:
            b = table[source] = _Bucket(burst, now)
            while len(table) > self.max_sources:
                table.popitem(last=False)
        else:
            table.move_to_end(source)
            b.tokens = min(burst, b.tokens + (now - b.t) * rate)
            b.t = now
        if b.tokens >= n:
            b.tokens -= n
            return True
        return False

    def admit(self, source: str, nbytes: int) -> str | None:
        """None if a payload of `nbytes` from `source` may be read, else the reason it may not."""
        if nbytes > self.max_payload_bytes:
            return "too_large"
        with self._lock:
            return None if self._take(self._bytes, source, nbytes, self.bytes_per_s, self.burst_bytes) else "over_rate"

    def may_dead_letter(self, source: str) -> bool:
        with self._lock:
            return self._take(self._dls, source, 1, self.dead_letters_per_s, self.dead_letter_burst)


class _Lru(collections.OrderedDict):
    """A dict that forgets its least recently set keys beyond ``limit``."""

    def __init__(self, limit: int):
        super().__init__()
        self.limit = limit

    def put(self, k, v) -> None:
        self[k] = v
        self.move_to_end(k)
        while len(self) > self.limit:
            self.popitem(last=False)


class Rows:
    """One payload's rows as `Intake` bookkeeping reads them: the kind, mission and source
    its key names (its envelope matched), per row the seq, the interaction id (kinds of one
    interaction; else None) and the digest (`onerow.digest`), and ``event_at(j)``: row j as
    an event, made only when it is needed (held, a plan, handed to a handler)."""

    __slots__ = ("kind", "mission_id", "source", "seqs", "iids", "digests", "event_at")

    def __init__(self, kind: str, mission_id: str, source: str, seqs: list[int], iids: list[int] | None,
                 digests: list[int], event_at: Callable[[int], Event]):
        self.kind, self.mission_id, self.source = kind, mission_id, source
        self.seqs, self.iids, self.digests, self.event_at = seqs, iids, digests, event_at

    @classmethod
    def of_events(cls, events: list[Event]) -> "Rows":
        """The rows of decoded events (one payload's: one kind, mission and source)."""
        e0 = events[0]
        return cls(e0.KIND, e0.mission_id, e0.source, [e.seq for e in events],
                   [e.interaction_id for e in events] if e0.KIND in INTERACTION_KINDS else None,
                   [digest(e) for e in events], events.__getitem__)


class Intake:
    """Admit → decode → validate → match key → dedupe → deliver; rejects become DeadLetters.

    ``handler(event, key_expr)`` receives accepted events (default: ``self.queue``).
    ``on_reject(DeadLetter)`` / ``on_gap(Gap)`` / ``on_alert(Alert)`` are optional.
    Counters: ``in.<kind>``, ``rejects``, ``rejects.<reason>``, ``dropped.<reason>``,
    ``duplicates``, ``gaps``, ``missing``, ``conflicts``, ``dead_letters_suppressed``.

    Integrity rules, beyond the contract's value checks:

    - **Admission** (`Admission`): payload size and per-source byte rate are checked
      before decoding.
    - **Seq window** (`SeqTracker`): a seq more than ``max_jump`` ahead of its stream is a
      ``seq_jump`` DeadLetter plus an Alert; the stream's bookkeeping is untouched.
    - **Conflicting duplicate**: the same (stream, seq) again with a different event (any
      field) is a ``conflict`` DeadLetter plus an Alert, never a silent drop. It is seen
      for the last ``conflict_window`` accepted events of this intake (digests in memory);
      older or pre-restart copies count as plain duplicates. A third-party client that
      restarts must therefore never reuse a (source, seq) for a different event: take a
      new source per run (`bus.incarnation_id`), or continue from the last seq the store
      holds (history).
    - **One detection per interaction**: a Detection for a (mission, interaction) that
      already has one from another source is a ``conflict`` (its seq counts as seen), for
      the last ``claims_window`` interactions.
    - **Announced interactions** (`plans.Plans`, shared by the intakes of one consumer
      through ``plans``): once a mission's `Plan` is known, an event of one interaction
      beyond it (an id above ``interactions``, a Detection from a source it does not
      name) is *held*: not delivered, its seq counted as seen, it claims no interaction.
      A plan that announces it releases it (delivered then); otherwise, after
      ``hold_unannounced_s`` (checked on every payload and on `expire_held`) or when more
      than ``max_held`` (events) or ``max_held_bytes`` are held (oldest first), it is an
      ``unannounced`` DeadLetter plus one Alert per mission per ``alert_every_s``.
      Accepted Plans are learned here before they are delivered; a second, different plan
      of a mission, or one from a source that is not the driver's, is a ``conflict``.
    - DeadLetters keep a bounded payload prefix (`dead_letter`); the in-memory list
      ``dead_letters`` holds at most ``keep_dead_letters`` of them and
      ``keep_dead_letter_bytes`` bytes of prefixes.
    """

    def __init__(self, handler: Callable[[Event, str], None] | None = None, *, component: str = "imrisk",
                 on_reject: Callable[[DeadLetter], None] | None = None, on_gap: Callable[[Gap], None] | None = None,
                 on_alert: Callable[[Alert], None] | None = None,
                 tracker: SeqTracker | None = None, dedupe: bool = True, keep_dead_letters: int = 1000,
                 keep_dead_letter_bytes: int = 1024 * 1024, admission: Admission | None = None,
                 conflict_window: int = 65_536, claims_window: int = 100_000, alert_every_s: float = 10.0,
                 keep_gaps: int = 1000, plans: Plans | None = None, hold_unannounced_s: float = HOLD_UNANNOUNCED_S,
                 max_held: int = MAX_HELD_UNANNOUNCED, max_held_bytes: int = 16 * 1024 * 1024,
                 clock: Callable[[], float] = time.monotonic):
        self.component = component
        self.queue: queue.Queue = queue.Queue()
        self.handler = handler or (lambda ev, key: self.queue.put((ev, key)))
        self.on_reject, self.on_gap, self.on_alert = on_reject, on_gap, on_alert
        self.tracker = tracker or SeqTracker()
        self.dedupe = dedupe
        self.admission = admission or Admission()
        self.counters = Counters()
        self.dead_letters: collections.deque[DeadLetter] = collections.deque(maxlen=keep_dead_letters)
        self.keep_dead_letter_bytes = keep_dead_letter_bytes
        self._dl_bytes = 0
        self.gaps: collections.deque[Gap] = collections.deque(maxlen=keep_gaps)
        self.alerts: collections.deque[Alert] = collections.deque(maxlen=100)
        self._digests = _Lru(conflict_window)  # (stream, seq) -> `onerow.digest` of the accepted row
        self._claims = _Lru(claims_window)  # (mission, interaction) -> detection source
        self._alerted = _Lru(10_000)  # (reason, stream) -> monotonic time of the last alert
        self.alert_every_s = alert_every_s
        self._lock = threading.Lock()
        self.plans = plans if plans is not None else Plans()
        self.plans.listeners.append(self._release)
        self.hold_unannounced_s, self.max_held, self.max_held_bytes = hold_unannounced_s, max_held, max_held_bytes
        self.clock = clock
        # held unannounced events, oldest first: (since, event, key, its DeadLetter-to-be, bytes, why)
        self._held: collections.deque[tuple] = collections.deque()
        self._held_bytes = 0
        self.held_peak = 0  # the most unannounced events held at once

    def feed(self, payload: bytes, key: str) -> list[Event]:
        """Process one payload as if it arrived on `key`; returns the accepted events."""
        return self.ingest(payload, key)[0]

    def admit(self, key: str, nbytes: int) -> str | None:
        """The door alone (`Admission`), for a receive callback to call with the payload's
        length before copying it: None = admitted (then `ingest(..., admitted=True)`),
        else the reason, counted under ``dropped.<reason>``. An ``over_rate`` payload
        needs nothing more; a ``too_large`` one should still be passed to `ingest` (it
        dead-letters its prefix)."""
        parts = str(key).split("/")
        verdict = self.admission.admit(parts[3] if len(parts) == 4 else "?", nbytes)
        if verdict is not None:
            self.counters.add("dropped")
            self.counters.add(f"dropped.{verdict}")
        return verdict

    def _door(self, key: str, nbytes: int, admitted: bool) -> str | None:
        """`admit`, or with ``admitted`` (counted by `admit` already) only the size limit."""
        if admitted:
            return "too_large" if nbytes > self.admission.max_payload_bytes else None
        return self.admit(key, nbytes)

    def _refused(self, payload: bytes, key: str, verdict: str) -> None:
        """What the door refused: a ``too_large`` payload is dead-lettered (its prefix),
        an ``over_rate`` one only counted (by `admit`)."""
        if verdict == "too_large":
            self._reject(payload, key, SchemaError(
                f"payload of {len(payload)} bytes is over the limit of {self.admission.max_payload_bytes}",
                reason="too_large", field="payload", value=len(payload)))

    def ingest(self, payload: bytes, key: str, *, admitted: bool = False) -> tuple[list[Event], bool]:
        """As `feed`, → (accepted events, whether the payload was rejected or dropped
        whole or in part) so a recorder can keep only the prefix of what was rejected.
        ``admitted``: `admit` already let it in."""
        verdict = self._door(key, len(payload), admitted)
        if verdict is not None:
            self._refused(payload, key, verdict)
            return [], True
        try:
            k = parse_event_key(key)
            events = decode(payload, expect_kind=k.kind)
            err = envelope_error(events, k)
            if err is not None:
                raise err
        except SchemaError as err:
            self._reject(payload, key, err)
            return [], True
        return self._take(events, payload, key)

    def _take(self, events: list[Event], payload: bytes, key: str, deliver: bool = True) -> tuple[list[Event], bool]:
        """The bookkeeping of one decoded payload whose envelope matches its key (`_book`),
        then its accepted events to the handler (``deliver=False``: counted, not handed
        over). → (accepted events, whether any was refused)."""
        acc, problems = self._book(Rows.of_events(events), payload, key, deliver)
        return [events[j] for j in acc], problems

    def _book(self, rows: "Rows", payload: bytes, key: str, deliver: bool = True) -> tuple[list[int], bool]:
        """The bookkeeping of one payload's rows (dedupe, gaps, seq window, conflicts,
        claims, plan holds), read from `Rows`: the events of a payload one-by-one paths
        decoded, or the columns of a batch (`batch_intake.feed_many`), whose rows become
        events only when held or handed over. Shared by `ingest` and `feed_many`, so both
        keep one state. → (indices of the accepted rows, whether any was refused)."""
        n = len(rows.seqs)
        accepted: list[int] = []
        problems: list[SchemaError] = []
        gaps: list[Gap] = []
        evicted: list[tuple[Event, DeadLetter]] = []
        share = max(1, len(payload) // n)  # held bytes per event of this payload
        kind, mission, source = rows.kind, rows.mission_id, rows.source
        stream = sys.intern(f"{mission}/{kind}/{source}")  # one string per stream in the windows' keys
        if self._held:
            self.expire_held()
        judge = self.plans.judge(kind, mission, source)
        seqs, iids, digests = rows.seqs, rows.iids, rows.digests
        with self._lock:
            if not self.dedupe:
                for j in range(n):
                    why = None if judge is None else judge(iids[j])
                    if why is not None:
                        evicted += self._hold(rows.event_at(j), payload, key, why, share)
                    else:
                        accepted.append(j)
            else:
                offer, known, remember = self.tracker.offer, self._digests.get, self._digests.put
                is_detection = kind == "detection"
                mission_i = sys.intern(mission)
                for j in range(n):
                    seq = seqs[j]
                    ok, gap, verdict = offer(stream, seq)
                    if verdict == "seq_jump":
                        problems.append(SchemaError(
                            f"seq jumps more than {self.tracker.max_jump} ahead of the stream (next {self.tracker.next_seq.get(stream)})",
                            reason="seq_jump", field="seq", value=seq))
                        continue
                    if gap is not None:
                        g = Gap(mission_id=mission, source=self.component, observed_source=source,
                                observed_kind=kind, expected_seq=gap[0], received_seq=gap[1])
                        gaps.append(g)
                        self.gaps.append(g)
                        self.counters.add("gaps")
                        self.counters.add("missing", gap[1] - gap[0])
                    if not ok:
                        before = known((stream, seq))
                        if before is not None and before != digests[j]:
                            problems.append(SchemaError("the same (source, seq) again with a different event",
                                                        reason="conflict", field="seq", value=seq))
                        else:
                            self.counters.add("duplicates")
                        continue
                    remember((stream, seq), digests[j])
                    why = None if judge is None else judge(iids[j])
                    if why is not None:
                        evicted += self._hold(rows.event_at(j), payload, key, why, share)
                        continue
                    if is_detection:  # one detection per (mission, interaction)
                        err = self._claim_detection(mission_i, iids[j], source)
                        if err is not None:
                            problems.append(err)
                            continue
                    elif kind == "plan":
                        err = self.plans.check(rows.event_at(j))
                        if err is not None:
                            problems.append(err)
                            continue
                    accepted.append(j)
        for g in gaps:
            if self.on_gap:
                self.on_gap(g)
        for err in problems:
            if err.reason == "conflict":
                self.counters.add("conflicts")
            self._reject(payload, key, err)
            self._alert(mission, stream, err)
        self._dead_letter_unannounced(evicted)
        if kind == "plan":
            for j in accepted:
                self.plans.add(rows.event_at(j))  # may release what this and sibling intakes held
        if accepted:
            self.counters.add(f"in.{kind}", len(accepted))
            if deliver:
                for j in accepted:
                    self.handler(rows.event_at(j), key)
        return accepted, bool(problems)

    def _claim(self, e: Event) -> SchemaError | None:
        """One detection per (mission, interaction): a second source's is a conflict; one
        plan per mission, from the driver (`Plans.check`). Under the lock."""
        if isinstance(e, Plan):
            return self.plans.check(e)
        if not isinstance(e, Detection):
            return None
        return self._claim_detection(sys.intern(e.mission_id), e.interaction_id, e.source)

    def _claim_detection(self, mission_id: str, iid: int, source: str) -> SchemaError | None:
        """A detection of (``mission_id`` interned, ``iid``) from `source` claims that
        interaction, unless another source has (a conflict). Under the lock."""
        claim = (mission_id, iid)  # interned: the window keeps no string per event
        owner = self._claims.get(claim)
        if owner is not None and owner != source:
            return SchemaError(f"interaction {iid} already has a detection from {owner}",
                               reason="conflict", field="source", value=source)
        self._claims.put(claim, sys.intern(source))
        return None

    # ------------------------------------------------------------------ unannounced events
    def _hold(self, e: Event, payload: bytes, key: str, why: str, nbytes: int) -> list[tuple]:
        """Hold `e` (under the lock); → the oldest held events pushed out by the bounds."""
        field = "source" if why.startswith("source") else "interaction_id"
        err = SchemaError(why, reason=UNANNOUNCED, field=field, value=e.source if field == "source" else e.interaction_id)
        self._held.append((self.clock(), e, key, dead_letter(payload, key, err, self.component), nbytes,
                           (why, err.field, err.value)))
        self._held_bytes += nbytes
        self.counters.add("unannounced.held")
        out = []
        while self._held and (len(self._held) > self.max_held or self._held_bytes > self.max_held_bytes):
            _, old, _, dl, n, err = self._held.popleft()
            self._held_bytes -= n
            self.counters.add("unannounced.evicted")
            out.append((old, dl, err))
        self.held_peak = max(self.held_peak, len(self._held))
        return out

    @property
    def held(self) -> int:
        """Unannounced events held right now (waiting for a plan that would announce them)."""
        return len(self._held)

    def expire_held(self, *, force: bool = False) -> int:
        """Dead-letter the unannounced events held longer than ``hold_unannounced_s`` (all
        of them with ``force``, e.g. at close); → how many."""
        now = self.clock()
        try:
            if not force and now - self._held[0][0] < self.hold_unannounced_s:
                return 0  # nothing due (read without the lock: the lock below decides)
        except IndexError:
            return 0
        out = []
        with self._lock:
            while self._held and (force or now - self._held[0][0] >= self.hold_unannounced_s):
                _, e, _, dl, n, err = self._held.popleft()
                self._held_bytes -= n
                out.append((e, dl, err))
        self._dead_letter_unannounced(out)
        return len(out)

    def _release(self, mission_id: str) -> None:
        """The plan of `mission_id` was learned: deliver what it announces of what was held."""
        ready: list[tuple[Event, str]] = []
        problems: list[tuple[Event, DeadLetter, SchemaError]] = []
        with self._lock:
            keep: collections.deque = collections.deque()
            for item in self._held:
                _, e, key, dl, n, _ = item
                if e.mission_id != mission_id or self.plans.unannounced(e) is not None:
                    keep.append(item)
                    continue
                self._held_bytes -= n
                err = self._claim(e)
                if err is not None:
                    problems.append((e, dl, err))
                else:
                    ready.append((e, key))
            self._held = keep
        for e, dl, err in problems:
            self.counters.add("conflicts")
            self._reject(b"", dl.key_expr, err, dl=replace(dl, reason=err.reason, field_name=str(err.field),
                                                           value=repr(err.value)[:256], message=str(err)[:1024]))
            self._alert(e.mission_id, stream_of(e), err)
        for e, key in ready:
            self.counters.add("unannounced.released")
            self.counters.add(f"in.{e.KIND}")
            self.handler(e, key)

    def _dead_letter_unannounced(self, items: list[tuple]) -> None:
        for e, dl, (why, field, value) in items:
            self._reject(b"", dl.key_expr, SchemaError(why, reason=UNANNOUNCED, field=field, value=value), dl=dl)
        if items:  # one Alert per mission per alert_every_s, naming the latest and the total so far
            e, dl, (why, field, value) = items[-1]
            n = self.counters[f"rejects.{UNANNOUNCED}"]
            self._alert(e.mission_id, stream_of(e), SchemaError(f"{why} ({n} unannounced so far)",
                                                                reason=UNANNOUNCED, field=field, value=value),
                        rate_key=e.mission_id)

    def wanted(self, stream: str, first: int, last: int) -> tuple[list[tuple[int, int]], int]:
        """What of ``first..last`` (a publisher's cache of `stream`) this intake has not accepted.

        → (ranges ``[(lo, hi), ...]`` to fetch, count of seqs still missing below ``first``
        that no cache holds any more). A stream never seen counts from ``expect_first``.
        Nothing beyond the stream's seq window (`SeqTracker.horizon`) is ever wanted: a
        cache claiming seq 2**62 is asked for nothing there.
        """
        with self._lock:
            nxt = self.tracker.next_seq.get(stream, self.tracker.expect_first)
            horizon = self.tracker.horizon(stream)
            miss = self.tracker.missing.get(stream) or SeqRanges()
            ranges = miss.clip(first, min(last, horizon))
            evicted = miss.count_below(first)
        lo, hi = max(nxt, first), min(last, horizon)
        if lo <= hi:
            if ranges and ranges[-1][1] + 1 >= lo:
                ranges[-1] = (ranges[-1][0], hi)
            else:
                ranges.append((lo, hi))
        if nxt < first <= horizon:  # never seen nxt..first-1 and no cache has them
            evicted += first - nxt
        return ranges, evicted

    def _alert(self, mission_id: str, stream: str, err: SchemaError, rate_key: str | None = None) -> None:
        """An Alert of kind ``err.reason``: at most one per (reason, `rate_key` or stream) per ``alert_every_s``."""
        now = time.monotonic()
        rk = (err.reason, rate_key or stream)
        with self._lock:
            last = self._alerted.get(rk)
            if last is not None and now - last < self.alert_every_s:
                self.counters.add("alerts_suppressed")
                return
            self._alerted.put(rk, now)
        a = Alert(mission_id=mission_id, source=self.component, model_key="", alert_kind=err.reason,
                  message=f"{stream}: {err}"[:1024], value=float(err.value) if isinstance(err.value, int) else None)
        self.alerts.append(a)
        self.counters.add(f"alerts.{err.reason}")
        log.warning("integrity alert on %s: %s", stream, err)
        if self.on_alert:
            self.on_alert(a)

    def _reject(self, payload: bytes, key: str, err: SchemaError, dl: DeadLetter | None = None) -> None:
        self.counters.add(f"rejects.{err.reason}")
        self.counters.add("rejects")
        parts = str(key).split("/")
        if not self.admission.may_dead_letter(parts[3] if len(parts) == 4 else "?"):
            self.counters.add("dead_letters_suppressed")
            return
        dl = dl or dead_letter(payload, key, err, self.component)
        with self._lock:
            if len(self.dead_letters) == self.dead_letters.maxlen:
                self._dl_bytes -= len(self.dead_letters[0].payload)
            self.dead_letters.append(dl)
            self._dl_bytes += len(dl.payload)
            while self._dl_bytes > self.keep_dead_letter_bytes and self.dead_letters:
                self._dl_bytes -= len(self.dead_letters.popleft().payload)
        log.info("rejected payload on %s: %s", key, err)
        if self.on_reject:
            self.on_reject(dl)
