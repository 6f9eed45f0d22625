"""`imrisk predictor`: the predictor core on the bus.

Subscribes to Detections and Outcomes of one mission (or all), folds them on ONE
thread through `PredictorCore` (so the model sees events in one well-defined order),
and publishes Predictions, Alerts and Metrics as ``imrisk/<mission>/<kind>/<source>``.

Batches (issue #17): the subscribers' receive threads only admit a payload and put it in
one bounded inbox (arrival order); the fold thread takes up to ``batch_max`` payloads,
feeds them through their subscribers' intakes (`batch_intake.feed_many`: exactly
`Intake.ingest` one by one, columnar decode), folds the events in arrival order and
publishes each stream's output of the batch as one multi-row payload (schemas/README.md).
A payload that finds the predictor idle (nothing queued, nothing being folded) is folded
at once on the thread that received it (``inline=True``, the default): one thread hand-off
fewer on the latency path (the fold thread waits meanwhile, so arrival order holds).

Live events it missed (down, or a router restarting) are fetched from the publishers'
caches (``recover=True``, see `schemas.recovery`); the core learns each once.

Start-up: subscriptions are declared first (live events queue up), then the history
(predictions, detections, outcomes — from the recorder's history queryable, or any
callable; of one mission, or of every mission) is folded with ``replaying=True``
(a history that does not end — refused by an ACL, no server — is a ``history_unanswered``
Alert and a StoreError from `start`, never an empty rebuild),
mission after mission in the order they started, then the queue is drained. Events seen in
both are learned once (the core is idempotent per interaction), so nothing arriving
during the catch-up is missed or double-learned.

Holds (prequential): the fold thread ticks the core every ``tick_s`` with the wall clock,
(it also folds ``hold_timeout`` Alerts of other sources: another predictor's decisions,
or a recording replayed to the bus with ``--kinds detection,outcome,alert``),
so a held detection raises a ``held`` Alert after ``hold_alert_s`` and, with
``hold_timeout_s``, is predicted with what is learned by then (the ``hold_timeout``
Alerts record each give-up; the rebuild folds them back, before the outcomes).
`counters()` (the health heartbeat, `imrisk status`) shows ``holding`` and, per mission,
the interaction the held detections wait for.

``lag_ms``: publication (the event's ``t_ns``, UTC wall time) → folded, of the last live
event: pipeline lag only (a sensor's own stamp is ``sensor_t_ns`` and never enters it).

Physics twin (``twin=True``, ``imrisk predictor --twin``): it also subscribes to the
mission's ``Twin`` events (asked of the sim workers by ``mission run --twin K``) and
rebuilds them before the detections; the core holds each detection until its Twin is
folded (``consumers/core/predictor.py``).

Plans (issue #18): the service follows ``imrisk/<mission>/plan/*`` (and folds the
stored plans first on a rebuild); its detection and outcome subscribers share those
`plans.Plans`, so an event of an interaction its mission did not announce is held in the
subscriber (bounded: `intake.MAX_HELD_UNANNOUNCED`) and dropped as ``unannounced`` after
`intake.HOLD_UNANNOUNCED_S`, with an Alert: the core never holds it, and `wait_idle` does
not wait for it. ``require_plan``: a mission's events wait (bounded) for its plan.

Also declares ``imrisk/<mission>/rank``: a query whose payload holds several Detections
(alternatives) is answered with their Predictions, best P(success) first (paper 5.3).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Callable, Iterable, Mapping

from imrisk.schemas import Alert, Detection, Event, Prediction, decode, encode, mission_events
from imrisk.schemas.batch_intake import feed_many
from imrisk.schemas.errors import StoreError
from imrisk.schemas.intake import Intake
from imrisk.schemas.transport.history import HISTORY_INCOMPLETE, HISTORY_UNANSWERED
from imrisk.schemas.transport.bus import Bus, incarnation_id
from imrisk.schemas.keys import rank_key
from imrisk.schemas.plans import Plans

from imrisk.consumers.core.decision import CostPolicy, rank_alternatives
from imrisk.consumers.core.predictor import DEFAULT_POLICY, HOLD_TIMEOUT, PredictorCore

log = logging.getLogger("imrisk.predictor")

__all__ = ["PredictorService"]

HistoryFn = Callable[[str], Iterable[Event]]
REBUILD_KINDS = ("prediction", "detection", "alert", "outcome")
TWIN_REBUILD_KINDS = ("prediction", "twin", "detection", "alert", "outcome")  # twins before their detections


class PredictorService:
    def __init__(self, bus: Bus, *, mission_id: str | None = None, protocol: str = "prequential",
                 policies: Mapping[str, CostPolicy] | None = None, default_policy: CostPolicy = DEFAULT_POLICY,
                 metrics_every: int = 100, metrics_interval_s: float = 1.0, history: HistoryFn | None = None,
                 source: str | None = None, recover: bool = True, hold_alert_s: float | None = 10.0,
                 hold_timeout_s: float | None = None, tick_s: float = 0.1, clock: Callable[[], int] = time.time_ns,
                 require_plan: bool = False, twin: bool = False, batch_max: int = 256, inbox_max: int = 8192,
                 inbox_max_bytes: int = 4 * 1024 * 1024, inline: bool = True):
        self.bus = bus
        self.mission_id = mission_id
        self.core = PredictorCore(protocol, policies=policies, default_policy=default_policy,
                                  metrics_every=metrics_every, hold_alert_s=hold_alert_s, hold_timeout_s=hold_timeout_s,
                                  twin=twin)
        self.rebuild_kinds = TWIN_REBUILD_KINDS if twin else REBUILD_KINDS
        self.tick_s, self.clock = tick_s, clock
        self.metrics_interval_s = metrics_interval_s
        self.history = history
        self.source = source or incarnation_id("predictor")
        self.recover = recover
        self.plans = Plans(require_plan=require_plan)
        # payloads as received, (subscriber, payload, key), in arrival order: the fold thread
        # takes up to batch_max at once through feed_many; a full inbox holds the receive
        # thread, whose bounded channel then makes zenoh wait (BLOCK publishers slow down)
        self.batch_max, self.inbox_max, self.inbox_max_bytes = batch_max, inbox_max, inbox_max_bytes
        self._inbox_bytes = 0  # bounded in bytes too: big payloads wait in zenoh's channel
        self._inbox: collections.deque[tuple[Intake, bytes, str]] = collections.deque()
        self._ready: collections.deque[Event] = collections.deque()  # events handed over one by one
        self._cv = threading.Condition()
        self._lock = threading.Lock()  # guards the core (fold thread vs rank queries)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._busy = threading.Event()
        # a payload that finds nothing queued and nothing being folded is folded on its receive
        # thread (one hand-off fewer: measured ~50-100 µs on loopback); meanwhile the fold thread
        # takes nothing (``_inline`` set), so events are folded in arrival order all the same
        self.inline = inline
        self._inline = False
        self.subscribers = []
        self.published = 0
        self.counts_unannounced = 0  # history events left out of the rebuild: beyond their plan
        self.history_errors = 0  # histories that did not end (the rebuild failed, alerted)
        self.last_event_ns = 0
        self.lag_ms = 0.0  # publish → folded, of the last event (event time vs. wall clock)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "PredictorService":
        # the mission plans first: detections/outcomes they do not announce are held by the
        # subscribers (bounded) and dead-lettered there, never reaching the core
        self.subscribers.append(self.bus.subscribe(mission_events(self.mission_id, "plan"), lambda ev, key: None,
                                                   recover=self.recover,
                                                   plans=self.plans))
        for kind in ("detection", "outcome") + (("twin",) if self.core.twin else ()):
            self.subscribers.append(self.bus.subscribe(mission_events(self.mission_id, kind), self._deliver,
                                                       inbox=self._receive, backlog=self._behind, recover=self.recover,
                                                       on_alert=self._integrity_alert, plans=self.plans))
        # hold decisions made by another predictor (or replayed from a recording) are folded
        # too, so a replay to the bus reproduces the predictions they shaped
        self.subscribers.append(self.bus.subscribe(mission_events(self.mission_id, "alert"), self._on_alert,
                                                   recover=self.recover))
        self.bus.answer(rank_key(self.mission_id), self.rank, "rank")
        if self.history is not None:
            self._rebuild()
        self._thread = threading.Thread(target=self._run, name="predictor-fold", daemon=True)
        self._thread.start()
        return self

    def _on_alert(self, ev, key: str) -> None:
        if ev.alert_kind == HOLD_TIMEOUT and ev.source != self.source:
            self._deliver(ev, key)

    def _deliver(self, ev: Event, key: str) -> None:
        """An event handed over by an intake (recovered from a cache, released by a plan)
        or an alert to fold: folded after what the fold thread has taken already."""
        with self._cv:
            self._ready.append(ev)
            self._cv.notify_all()

    def _receive(self, intake: Intake, payload: bytes, key: str) -> None:
        """A subscriber's admitted payload: folded here if the predictor is idle (``inline``),
        else into the inbox (waits while it is full)."""
        with self._cv:
            if (self.inline and self._thread is not None and not self._inline and not self._inbox
                    and not self._ready and not self._busy.is_set() and not self._stop.is_set()
                    and self._lock.acquire(blocking=False)):  # the core is free (never wait for it here)
                self._inline = True
            else:
                while self._inbox and (len(self._inbox) >= self.inbox_max or self._inbox_bytes >= self.inbox_max_bytes) \
                        and not self._stop.is_set():
                    self._cv.wait(0.05)
                self._inbox.append((intake, payload, key))
                self._inbox_bytes += len(payload)
                self._cv.notify_all()
                return
        try:
            self._fold([], [(intake, payload, key)], locked=True)
        finally:
            with self._cv:
                self._inline = False
                if self._inbox or self._ready:  # the fold thread has work (else waking it only
                    self._cv.notify_all()  # takes the GIL from whoever reads the Prediction)

    def _behind(self) -> bool:
        """Received payloads not yet through their intakes (queued, or being folded)."""
        return bool(self._inbox or self._busy.is_set() or self._inline)

    def _rebuild(self) -> None:
        t0 = time.perf_counter()
        n = 0
        out: list[Event] = []
        by_mission: dict[str, dict[str, list[Event]]] = {}
        for ev in self._history("plan"):
            self.plans.add(ev)
        for kind in self.rebuild_kinds:
            for ev in self._history(kind):
                if kind == "alert" and ev.alert_kind != HOLD_TIMEOUT:
                    continue  # only the hold decisions change what the core learns
                if self.plans.get(ev.mission_id) is not None and self.plans.unannounced(ev) is not None:
                    self.counts_unannounced += 1  # stored before its mission's plan was known
                    continue
                by_mission.setdefault(ev.mission_id, {}).setdefault(kind, []).append(ev)
        with self._lock:
            # Mission after mission, in the order they started (first detection), each with
            # its predictions first (never re-published), then detections, then the hold
            # decisions, then outcomes: models shared by missions learn in the order they
            # did live when missions ran one after another.
            for mission in sorted(by_mission, key=lambda m: (_start_ns(by_mission[m]), m)):
                for kind in self.rebuild_kinds:
                    for ev in by_mission[mission].get(kind, ()):
                        out += self.core.on_event(ev, replaying=True)
                        n += 1
        self._publish(out)
        log.info("rebuilt from %d history events in %.2fs (%d learned)", n, time.perf_counter() - t0,
                 self.core.counts["learned"])

    def _history(self, kind: str) -> Iterable[Event]:
        """One kind's history; a history that did not end (refused, no server, too slow:
        `history.fetch_history`) is never taken as empty: a ``history_unanswered`` (or
        ``history_incomplete``) Alert naming the key is published, and the error raised."""
        try:
            return list(self.history(kind))
        except StoreError as err:
            if err.reason in (HISTORY_UNANSWERED, HISTORY_INCOMPLETE):
                self.history_errors += 1
                self._integrity_alert(Alert(mission_id=self.mission_id or "unknown", source=self.source, model_key="",
                                            alert_kind=err.reason, message=f"rebuild of {kind}s: {err}"[:1024]))
            raise

    def close(self, final_metrics: bool = True) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=10)
        for sub in self.subscribers:
            sub.expire_held(force=True)  # what no plan announced by now is dropped, counted
        if final_metrics:
            with self._lock:
                self._publish(self.core.flush_metrics(final=True))

    # ------------------------------------------------------------------ fold thread
    def _run(self) -> None:
        last_flush = last_tick = time.monotonic()
        while not self._stop.is_set():
            if time.monotonic() - last_tick >= self.tick_s:
                last_tick = time.monotonic()
                for sub in self.subscribers:
                    sub.expire_held()  # unannounced events held past their time: dead-lettered
                try:
                    with self._lock:
                        out = self.core.on_tick(self.clock())
                    self._publish(out)
                except Exception:
                    log.exception("tick failed")
            with self._cv:
                if self._inline or (not self._inbox and not self._ready):
                    if not self._inline:
                        self._busy.clear()
                    self._cv.wait(min(0.05, self.tick_s))
                if self._inline:  # a receive thread is folding: take nothing before it is done
                    continue
                ready = [self._ready.popleft() for _ in range(len(self._ready))]
                items = [self._inbox.popleft() for _ in range(min(self.batch_max, len(self._inbox)))]
                if items:
                    self._inbox_bytes -= sum(len(p) for _, p, _ in items)
                    self._cv.notify_all()
                if ready or items:
                    self._busy.set()
            if not ready and not items:
                if time.monotonic() - last_flush >= self.metrics_interval_s:
                    with self._lock:
                        self._publish(self.core.flush_metrics())
                    last_flush = time.monotonic()
                continue
            self._fold(ready, items)

    def _fold(self, ready: list[Event], items: list[tuple[Intake, bytes, str]], locked: bool = False) -> None:
        """Events handed over, then received payloads (through their intakes), folded in
        that order; their output published. ``locked``: the caller holds the core's lock
        (released here once the core is done, before publishing, whatever happens)."""
        out: list[Event] = []
        try:
            events = ready + self._take(items)  # (the fold thread decodes outside the lock: rank queries go on)
        except BaseException:
            if locked:
                self._lock.release()
            raise
        if not locked:
            self._lock.acquire()
        try:
            for ev in events:
                try:
                    out += self.core.on_event(ev)
                except Exception:  # one bad event must not stop the predictor
                    log.exception("failed on %s %s/%s", ev.KIND, ev.mission_id, ev.interaction_id)
        finally:
            self._lock.release()
        try:
            self._publish(out)
        except Exception:
            log.exception("publishing %d events failed", len(out))
        if events:
            self.last_event_ns = time.time_ns()
            self.lag_ms = max(0.0, (self.last_event_ns - events[-1].t_ns) / 1e6)

    def _take(self, items: list[tuple[Intake, bytes, str]]) -> list[Event]:
        """Received payloads through their subscribers' intakes (`feed_many`: exactly
        `Intake.ingest` one by one, each intake's payloads in order) → the accepted events
        in arrival order."""
        per: list[list] = [[] for _ in items]
        groups: dict[int, tuple[Intake, list[int]]] = {}
        for i, (intake, _, _) in enumerate(items):
            groups.setdefault(id(intake), (intake, []))[1].append(i)
        for intake, idx in groups.values():
            try:
                fed = feed_many(intake, [items[i][1:] for i in idx], admitted=True)
            except Exception:  # a bug in the intake must not stop the predictor; counted
                log.exception("intake failed on %d payloads", len(idx))
                intake.counters.add("intake_errors")
                continue
            pos = 0
            for i, n in zip(idx, fed.accepted):
                per[i] = fed.events[pos:pos + n]
                pos += n
        return [e for evs in per for e, _ in evs]

    def _integrity_alert(self, alert) -> None:
        """An input stream broke its integrity (``seq_jump``, ``conflict``): say so on the bus."""
        try:
            self._publish([alert])
        except Exception:  # never kill zenoh's thread
            log.exception("cannot publish %s alert", alert.alert_kind)

    def _publish(self, events: list[Event]) -> None:
        """Each stream's events (in order) as one multi-row payload (schemas/README.md)."""
        streams: dict[tuple[str, str], list[Event]] = {}
        for ev in events:
            streams.setdefault((ev.mission_id, ev.KIND), []).append(ev)
        for (mission, kind), evs in streams.items():
            self.bus.publisher(mission, kind, self.source).put(evs)
            self.published += len(evs)

    def wait_idle(self, timeout_s: float = 30.0) -> bool:
        """Block until the queue is drained and the core holds nothing it could act on."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self._cv:
                empty = not self._inbox and not self._ready and not self._inline
            if empty and not self._busy.is_set():
                with self._lock:
                    if self.core.idle():
                        return True
            time.sleep(0.01)
        return False

    def counters(self) -> dict[str, int]:
        c = dict(self.core.counts)
        for s in self.subscribers:
            for k, v in s.counters.snapshot().items():
                c[k] = c.get(k, 0) + v
        c["published"] = self.published
        c["unannounced_held"] = sum(s.held for s in self.subscribers)
        c["unannounced_history"] = self.counts_unannounced
        c["history_unanswered"] = self.history_errors
        c["queue"] = len(self._inbox) + len(self._ready)
        c["cache_bytes"] = self.bus.cache_bytes()  # its publishers' caches: bounded by the session's budget
        c["lag_ms"] = round(self.lag_ms, 3)
        with self._lock:
            holds = self.core.holds()
        c["holding"] = sum(h["held"] for h in holds)
        for h in holds[:10]:  # what each mission's held detections wait for (status lists it)
            c[f"held.{h['mission_id']}"] = f"{h['held']} waiting for the outcome of interaction {h['waiting_for']}"
        for s in self.subscribers:
            if s.recovery is not None:
                for k, v in s.recovery.stats().items():
                    c[k] = c.get(k, 0) + v
        return c

    # ------------------------------------------------------------------ rank
    def rank(self, payload: bytes) -> bytes:
        """The rank queryable: Detections of alternative poses (one payload) → their
        Predictions, best P(success) first, as one payload; nothing is learned or published.
        A malformed payload is a SchemaError (an error reply naming the field)."""
        dets = [d for d in decode(payload, expect_kind="detection") if isinstance(d, Detection)]
        with self._lock:
            preds = [self.core.assess(d) for d in dets]
        order = rank_alternatives([(i, p.p_success) for i, p in enumerate(preds)])
        ranked = [preds[i] for i, _ in order]
        return encode([_stamp(p, self.source, n + 1, f"rank {n + 1} of {len(ranked)}") for n, p in enumerate(ranked)])


def _start_ns(events: Mapping[str, list[Event]]) -> int:
    """When a mission started: its first detection's t_ns (else its first event's)."""
    first = events.get("detection") or [e for evs in events.values() for e in evs]
    return min((e.t_ns for e in first), default=0)


def _stamp(p: Prediction, source: str, seq: int, note: str) -> Prediction:
    from dataclasses import replace
    return replace(p, source=source, seq=seq, reason=f"{note}; {p.reason}")
