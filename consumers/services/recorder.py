"""The recorder: every event on the bus into the store, nothing lost that was stored.

`Recorder(bus, store).start()` subscribes to ``imrisk/*/*/*`` (or one mission's
``imrisk/<mission>/*/*``) and, for every payload:

1. feeds it through an `Intake` (decode, validate, key match, dedupe by stream);
   accepted events are buffered per (kind, mission, source) and written as Parquet
   segments (`segments`) every ``flush_events`` events or ``flush_ms`` ms. zenoh's
   receive thread only admits the payload and puts it in a bounded inbox; one ingest
   thread takes up to ``batch_max`` payloads at once through `batch_intake.feed_many`
   (exactly `Intake.ingest` one by one, columnar decode) and appends the accepted rows to
   the segment writer as Arrow tables; those rows (and those of one-event payloads read
   without Arrow) are booked (dedupe, digests, claims) from their values and never made
   Python events;
2. appends the raw bytes, as received (duplicates too), to the mission's MCAP
   recording (`mcap_log`), log time = receive time; of a rejected payload only its
   first `intake.DEAD_LETTER_PREFIX_BYTES` bytes are recorded (its DeadLetter has the
   length and SHA-256), so a flood of big rejects costs the recording next to nothing;
3. events of an interaction its mission's `Plan` did not announce (an id above it, a
   Detection from another source) are held, then dead-lettered ``unannounced``
   (`intake.Intake`, `plans.Plans`; the plans are read back from the store at start;
   ``require_plan``: hold a mission's events until its plan comes);
4. rejected payloads become `DeadLetter` events, seq gaps `Gap` events and integrity
   violations (``seq_jump``, ``conflict``) `Alert` events too, stored under their own
   kinds with ``source`` = the bus component (seq continued from the store across
   restarts). Each DeadLetter is also **published** at once on
   ``imrisk/<mission>/deadletter/<recorder>`` (mission ``unknown`` when the key named
   none), so the client whose payload was rejected sees why (reason, field, value, the
   offending key) without querying the store. The recorder is the one component that
   publishes dead letters (it sees every payload); the predictor only counts its own
   rejects, so a rejection is published once per recorder.

Guarantees:

- **Stored = renamed segment.** An event is stored once its segment is durable
  (fsynced, renamed, directory fsynced). ``on_stored(list[SegmentRef])`` reports that,
  from the flusher thread or `flush`. Events accepted but not yet written are lost by a
  crash (at most ``flush_ms`` ms or ``flush_events`` per stream; with more than
  ``max_segments_per_s * flush_ms / 1000`` streams buffered, ``1000 * streams /
  max_segments_per_s`` ms: a farm's segments stay few); the dedupe state is
  rebuilt from the store, so a re-sent copy of a lost event is accepted again.
- **Exactly once in the store.** On start the Intake's `SeqTracker` is seeded from the
  segment names (highest seq per stream plus the seqs missing below it): a replay or
  re-delivery of anything stored is dropped as a duplicate, across any number of
  restarts. Each stored event identity (mission, kind, source, seq) is in one segment.
- **MCAP loss bound.** The recording's open chunk is flushed every ``mcap_flush_ms``;
  a kill loses at most that much of the raw log (the Parquet store is unaffected).
- **MCAP parts bound the memory.** A mission's recording goes on in its next part once
  the current one holds ``mcap_part_bytes`` of payloads (default 1 GiB, counted
  ``mcap.parts_ended``): the writer's in-memory chunk index is one part's, not the mission's.
- **Repair.** A `Recovery` asks the publishers' caches (``imrisk/@cache/...``) what
  they hold and fetches what the store lacks: events published while the recorder was
  down, lost in its buffer by a kill, or dropped while a router restarted, are stored
  once their publisher still has them (``recover_interval_s``, default 1 s).
- **Acknowledgements** (``acks=True``, the default; issue #18): once a flush has made a
  stream's events durable, the recorder puts an ack on ``imrisk/@ack/<mission>/<kind>/<source>``
  (the highest seq stored, the ranges below it not received; repeated every second for
  30 s), so a publisher can tell a put the router dropped from one that arrived
  (`transport.acks`).
- **History** is served while recording (`history.HistoryServer`): the buffers of the
  asked kind and mission are flushed before the store is read.
- **Compaction** (with ``compaction=CompactionPolicy(...)``; the CLI's default): a
  background thread runs a `compaction.compact_store` pass every ``every_s`` over the
  partitions this recorder has written to, merging each stream's small segments once
  it has ``min_files`` of them; `close` runs a last pass that merges every run of two
  or more. Passes never race the writer (only renamed, immutable segments are merged),
  the history queryable (it reads covering segments and re-reads a stream whose segment
  vanished) or DuckDB readers (merged-away segments stay ``grace_s``; views dedupe).
  A kill mid-pass leaves the merged segment beside the small ones; the next start's
  `recover` removes the small ones.
- `close()` (and SIGTERM/SIGINT in the CLI) undeclares the subscription first and stops
  accepting (zenoh still runs callbacks for samples it had queued: those are counted as
  ``dropped_at_close``, neither stored nor acknowledged: the next incarnation fetches
  them from the publishers' caches), waits for callbacks in progress, then flushes everything, finishes the
  MCAP files and runs the last compaction pass.
"""

from __future__ import annotations

import collections
import logging
import os
import queue
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import pyarrow as pa

from imrisk.schemas.batch_intake import Fed, feed_many
from imrisk.schemas.errors import ConfigError, ImriskError
from imrisk.schemas.events import Alert, DeadLetter, Event, Gap
from imrisk.schemas.intake import DEAD_LETTER_PREFIX_BYTES, MAX_SEQ_JUMP, Admission, Counters, Intake, SeqTracker, stream_of
from imrisk.schemas.keys import check_id, deadletter_key, mission_events, mission_of_key
from imrisk.storage.compaction import CompactionPolicy, compact_store
from imrisk.consumers.services.history_server import HistoryServer
from imrisk.schemas.codec import from_table
from imrisk.schemas.plans import Plans
from imrisk.storage.layout import SegmentRef, list_segments
from imrisk.storage.mcap_log import MCAP_PART_BYTES, McapLog, open_next_recording
from imrisk.storage.segments import SegmentWriter, read_segment, seed_tracker

log = logging.getLogger("imrisk.recorder")

#: Segments a second the recorder's aged streams may cost (`SegmentWriter.max_segments_per_s`):
#: up to 100 streams flush every ``flush_ms`` (500 ms) as before; a farm's 400 flush every
#: 2 s, in 4x fewer, 4x larger segments (each costs ~0.85 ms of CPU, fsync included).
MAX_SEGMENTS_PER_S = 200.0

__all__ = ["Recorder"]


def _publish_time(payload: bytes) -> int | None:
    """t_ns of the first row of an Arrow IPC payload, or None (not decodable)."""
    try:
        reader = pa.ipc.open_stream(pa.py_buffer(payload))
        batch = reader.read_next_batch()
        v = batch.column(batch.schema.get_field_index("t_ns"))[0].as_py()
        return int(v) if v is not None else None
    except Exception:
        return None


class Recorder:
    """Records the bus to a store (see the module docstring for the guarantees).

    Usable in-process (``with Recorder(bus, store) as rec: ...``) and from the CLI.
    `flush()` makes everything accepted so far durable and returns the new segments.
    """

    def __init__(self, bus, store: str | Path, *, mission_id: str | None = None, flush_events: int = 1000,
                 flush_ms: float = 500.0, mcap: bool = True, mcap_chunk_bytes: int = 256 * 1024,
                 mcap_flush_ms: float = 1000.0, serve_history: bool = True, recover: bool = True,
                 recover_interval_s: float = 1.0, on_stored: Callable[[list[SegmentRef]], None] | None = None,
                 compaction: CompactionPolicy | None = None, max_seq_jump: int = MAX_SEQ_JUMP,
                 admission: Admission | None = None, require_plan: bool = False, acks: bool = True,
                 batch_max: int = 256, inbox_max: int = 8192, inbox_max_bytes: int = 4 * 1024 * 1024,
                 write_threads: int = 4, max_segments_per_s: float = MAX_SEGMENTS_PER_S,
                 mcap_part_bytes: int = MCAP_PART_BYTES):
        if isinstance(mcap_part_bytes, bool) or not isinstance(mcap_part_bytes, int) or mcap_part_bytes <= 0:
            raise ConfigError("must be an int > 0", reason="bad_option", field="mcap_part_bytes", value=mcap_part_bytes)
        self.bus, self.store = bus, Path(store)
        self.acks_enabled, self.acks = acks, None
        self.require_plan = require_plan
        self.max_seq_jump, self.admission = max_seq_jump, admission
        self.mission_id = None if mission_id is None else check_id("mission_id", mission_id)
        self.flush_events, self.flush_ms, self.max_segments_per_s = flush_events, flush_ms, max_segments_per_s
        self.mcap_enabled, self.mcap_chunk_bytes, self.mcap_flush_ms = mcap, mcap_chunk_bytes, mcap_flush_ms
        self.mcap_part_bytes = mcap_part_bytes
        self.serve_history, self.on_stored = serve_history, on_stored
        self.recover, self.recover_interval_s = recover, recover_interval_s
        self.recovery = None
        self.counters = Counters()
        self.component = bus.component
        self.writer: SegmentWriter | None = None
        self.intake: Intake | None = None
        self.history: HistoryServer | None = None
        self._mcaps: dict[str, McapLog] = {}
        self._mcap_lock = threading.Lock()
        self._own_seq: dict[tuple[str, str], int] = {}
        self._own_lock = threading.Lock()
        self._own_keys: set[str] = set()  # keys this recorder publishes on (its dead letters)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        self.compaction = compaction
        self._compactor: threading.Thread | None = None
        self._dirty: set[tuple[str, str]] = set()  # (kind, mission) partitions written to
        self._dirty_lock = threading.Lock()
        self._sub = None
        self._drain = None
        self._dl_queue: queue.Queue = queue.Queue(maxsize=1000)
        self._dl_thread: threading.Thread | None = None
        # received payloads wait here for the ingest thread, which takes up to batch_max at
        # once through feed_many (columnar decode, Arrow rows into the segment writer); a
        # full inbox holds the receive thread, whose bounded channel then makes zenoh wait:
        # a recorder that falls behind slows its BLOCK publishers instead of growing
        # (at most inbox_max payloads and inbox_max_bytes bytes: a flood of big payloads
        # waits in zenoh's bounded channel, not in this process's memory)
        self.batch_max, self.inbox_max, self.inbox_max_bytes = batch_max, inbox_max, inbox_max_bytes
        self._inbox_bytes = 0
        # many streams due at once (a farm: hundreds of tiny segments per flush) are written
        # from this many threads, whose fsyncs share the journal commits (`SegmentWriter`)
        self.write_threads = write_threads
        self._inbox: collections.deque[tuple[bytes, str, int]] = collections.deque()
        self._inbox_cv = threading.Condition()
        self._ingest_lock = threading.Lock()  # one batch at a time, in arrival order
        self._ingest_stop = False
        self._ingester: threading.Thread | None = None
        self._started = self._closed = False
        # samples zenoh still delivers after undeclare (measured: hundreds under load) must
        # not be accepted after the final flush: close stops accepting, then waits for the
        # callbacks in progress
        self._gate = threading.Condition()
        self._accepting = True
        self._in_callback = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "Recorder":
        if self._started:
            return self
        self.store.mkdir(parents=True, exist_ok=True)
        self.writer = SegmentWriter(self.store, flush_events=self.flush_events, flush_ms=self.flush_ms,
                                    write_threads=self.write_threads, max_segments_per_s=self.max_segments_per_s)
        tracker = SeqTracker(max_jump=self.max_seq_jump)
        coverage = seed_tracker(tracker, self.store, self.mission_id)
        for c in coverage.values():
            mission, kind, source = c.stream.split("/")
            if source == self.component and kind in ("deadletter", "gap", "alert"):
                self._own_seq[(mission, kind)] = c.last_seq
            if c.poisoned:
                self.counters.add("poisoned_streams")
        self.counters.add("seeded_streams", len(coverage))
        self.intake = Intake(self._accept, component=self.component, on_reject=self._on_reject,
                             on_gap=self._on_gap, on_alert=self._on_alert, tracker=tracker, admission=self.admission,
                             plans=self._seed_plans())
        if self.acks_enabled:
            from imrisk.schemas.transport.acks import Acknowledger
            self.acks = Acknowledger(self.bus.session, self._missing, skip_source=self.component, counters=self.counters)
            for stream, nxt in tracker.next_seq.items():  # what the store holds: acknowledged again for a while
                self.acks.seed(stream, nxt - 1)
        self._flusher = threading.Thread(target=self._flush_loop, name="recorder-flush", daemon=True)
        self._flusher.start()
        self._ingester = threading.Thread(target=self._ingest_loop, name="recorder-ingest", daemon=True)
        self._ingester.start()
        if self.compaction is not None and self.compaction.every_s > 0:
            self._compactor = threading.Thread(target=self._compact_loop, name="recorder-compact", daemon=True)
            self._compactor.start()
        if self.serve_history:
            self.history = HistoryServer(self.bus, self.store, mission_id=self.mission_id, before_read=self._flush_for)
        from imrisk.schemas.transport.bus import receive
        sub, self._drain = receive(self.bus.session, mission_events(self.mission_id), self._on_sample, name="recorder")
        self._sub = self.bus.declare(sub)
        if self.recover:
            from imrisk.schemas.transport.recovery import Recovery
            self.recovery = Recovery(self.bus.session, self.intake, mission_events(self.mission_id), self._ingest,
                                     interval_s=self.recover_interval_s, counters=self.counters,
                                     backlog=lambda: bool(self._inbox) or self._ingest_lock.locked()).start()
        self._started = True
        log.info("recording %s to %s (seeded %d streams)", mission_events(self.mission_id), self.store, len(coverage))
        return self

    def _seed_plans(self) -> Plans:
        """The plans this store holds (a restarted recorder judges the flood as before)."""
        plans = Plans(require_plan=self.require_plan)
        for ref in list_segments(self.store, "plan", self.mission_id):
            try:
                for ev in from_table(read_segment(ref.path, "plan"), "plan"):
                    plans.add(ev)
            except (ImriskError, OSError) as err:  # a damaged segment: `imrisk check` reports it
                log.warning("cannot read plan segment %s: %s", ref.path, err)
        return plans

    def close(self) -> None:
        if self._closed or not self._started:
            return
        self._closed = True
        for thing in (self.recovery, self._sub, self.history):
            try:
                if thing is not None:
                    (thing.close if hasattr(thing, "close") else thing.undeclare)()
            except Exception:
                pass
        if self._drain is not None:
            self._drain.join(timeout=10)  # the channel's last samples are in the inbox
        with self._inbox_cv:  # the ingest thread records what the inbox holds, then ends
            self._ingest_stop = True
            self._inbox_cv.notify_all()
        if self._ingester is not None:
            self._ingester.join(timeout=60)
        self._take_inbox()  # anything left (a join that timed out)
        self.intake.expire_held(force=True)  # what no plan announced by now is dead-lettered
        if self._dl_thread is not None:  # the dead letters still queued are published and stored
            self._dl_queue.put(None)
            self._dl_thread.join(timeout=30)
        with self._gate:
            self._accepting = False
            if not self._gate.wait_for(lambda: self._in_callback == 0, timeout=10):
                log.error("%d sample callbacks still running at close", self._in_callback)
        self._stop.set()
        self._wake.set()
        if self._flusher:
            self._flusher.join(timeout=30)
        try:
            self.flush()
            self.writer.close()
        finally:
            with self._mcap_lock:
                for m in self._mcaps.values():
                    try:
                        m.close()
                    except Exception:
                        log.exception("closing %s", m.path)
            if self._compactor:
                self._compactor.join(timeout=60)  # a pass in progress finishes (its grace included)
            if self.compaction is not None:
                self.compact(final=True)

    def __enter__(self) -> "Recorder":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ receive
    def _on_sample(self, sample) -> None:
        with self._gate:
            if not self._accepting:  # delivered after close began: not accepted, not stored
                self.counters.add("dropped_at_close")
                return
            self._in_callback += 1
        try:
            self._record_sample(sample)
        finally:
            with self._gate:
                self._in_callback -= 1
                if self._in_callback == 0:
                    self._gate.notify_all()

    def _record_sample(self, sample) -> None:
        """The receive thread: the door (`Intake.admit`: an over-rate payload is dropped
        before any copy), then into the inbox; a full inbox makes this thread wait."""
        key = str(sample.key_expr)
        try:
            if self.intake.admit(key, len(sample.payload)) == "over_rate":
                return
            item = (sample.payload.to_bytes(), key, time.time_ns())
        except Exception:  # never kill the receive thread
            log.exception("receiving %s failed", key)
            self.counters.add("errors")
            return
        with self._inbox_cv:
            while self._inbox and (len(self._inbox) >= self.inbox_max or self._inbox_bytes >= self.inbox_max_bytes) \
                    and not self._ingest_stop:
                self.counters.add("inbox_full_waits")
                self._inbox_cv.wait(0.05)
            self._inbox.append(item)
            self._inbox_bytes += len(item[0])
            self._inbox_cv.notify_all()

    def _ingest_loop(self) -> None:
        while True:
            with self._inbox_cv:
                while not self._inbox and not self._ingest_stop:
                    self._inbox_cv.wait(0.1)
                if not self._inbox and self._ingest_stop:
                    return
            try:
                self._take_inbox(once=True)
            except Exception:  # never end ingestion; what failed is counted
                log.exception("recording a batch failed")
                self.counters.add("errors")

    def _take_inbox(self, once: bool = False) -> None:
        """Ingest what the inbox holds (one batch with ``once``), in arrival order."""
        with self._ingest_lock:
            while True:
                with self._inbox_cv:
                    n = min(self.batch_max, len(self._inbox))
                    batch = [self._inbox.popleft() for _ in range(n)]
                    if n:
                        self._inbox_bytes -= sum(len(x[0]) for x in batch)
                        self._inbox_cv.notify_all()
                if not batch:
                    return
                self._ingest_many(batch)
                if once:
                    return

    def _ingest_many(self, batch: list[tuple[bytes, str, int]], events: bool = False) -> Fed:
        """Admitted payloads, received live or recovered: through the Intake (`feed_many`:
        exactly `Intake.ingest` one by one) into the segment writer as Arrow rows, and each
        as received into the raw recording (of a rejected one, its prefix only). Rows
        decoded columnar are booked from their columns and appended as record batches, and
        one-event payloads read without Arrow as their rows' values: neither is made events
        (``events``: they are, in ``Fed.events``, for a caller that counts them)."""
        batch = [x for x in batch if x[1] not in self._own_keys]  # our own dead letters' echo: stored when made
        if not batch:
            return Fed()
        self.counters.add("received", len(batch))
        fed = feed_many(self.intake, [(p, k) for p, k, _ in batch], admitted=True, events=events)
        full = False
        for kind, table in fed.tables.items():
            full |= self.writer.add_table(kind, table)
        for kind, rows in fed.rows.items():  # one-event payloads read as their rows' values (a table when flushed)
            full |= self.writer.add_rows(kind, rows)
        for ev in fed.loose:  # decoded one by one (codec): events at hand, no table
            full |= self.writer.add(ev)
        if full:
            self._wake.set()
        if self.mcap_enabled:
            for (payload, key, t_recv), rejected, t_pub in zip(batch, fed.rejected, fed.first_t_ns):
                if rejected and len(payload) > DEAD_LETTER_PREFIX_BYTES:
                    payload = payload[:DEAD_LETTER_PREFIX_BYTES]  # the DeadLetter holds its length and hash
                    self.counters.add("mcap.truncated_rejects")
                self._record_raw(key, payload, t_recv, t_pub if t_pub is not None else _publish_time(payload))
        return fed

    def _ingest(self, payload: bytes, key: str) -> list[Event]:
        """One payload recovered from a cache (`Recovery`'s feed): after what the inbox
        already holds, through the same path; → the accepted events."""
        if key in self._own_keys:  # our own dead letters coming back: stored when made
            return []
        if self.intake.admit(key, len(payload)) == "over_rate":
            return []
        self._take_inbox()
        with self._ingest_lock:
            fed = self._ingest_many([(payload, key, time.time_ns())], events=True)
        return [e for e, _ in fed.events]

    def _record_raw(self, key: str, payload: bytes, log_time_ns: int, publish_time_ns: int | None) -> None:
        """Into the mission's recording part (called under the ingest lock: one writer);
        a part that holds ``mcap_part_bytes`` is finished and the next one begun."""
        mission = mission_of_key(key)
        m = self._mcaps.get(mission)
        if m is None or m.bytes >= self.mcap_part_bytes:
            with self._mcap_lock:
                if m is not None:
                    self._mcaps.pop(mission)  # a part that fails to finish is not written to again
                    try:
                        m.close()
                        self.counters.add("mcap.parts_ended")
                    except Exception:  # (its chunks are on disk: `salvage_recording` reads them)
                        log.exception("finishing recording part %s", m.path)
                        self.counters.add("mcap.part_errors")
                m = self._mcaps[mission] = open_next_recording(self.store, mission, chunk_size=self.mcap_chunk_bytes)
        m.write(key, payload, log_time_ns, publish_time_ns)

    def _accept(self, ev: Event, key: str) -> None:
        if self.writer.add(ev):
            self._wake.set()

    def _own(self, ev: Event) -> None:
        with self._own_lock:
            k = (ev.mission_id, ev.KIND)
            seq = self._own_seq.get(k, 0) + 1
            self._own_seq[k] = seq
            stamped = replace(ev, source=self.component, seq=seq)
        self.counters.add(f"own.{ev.KIND}")
        if self.writer.add(stamped):
            self._wake.set()

    def _on_reject(self, dl: DeadLetter) -> None:
        """Hand the dead letter to the publishing thread: publishing from the receive
        thread could block on this recorder's own (bounded, full) receive channel."""
        if self._dl_thread is None:
            with self._own_lock:
                if self._dl_thread is None:
                    self._dl_thread = threading.Thread(target=self._dl_loop, name="recorder-dl", daemon=True)
                    self._dl_thread.start()
        try:
            self._dl_queue.put_nowait(dl)
        except queue.Full:
            self.counters.add("deadletters.dropped")

    def _dl_loop(self) -> None:
        while True:
            dl = self._dl_queue.get()
            if dl is None:
                return
            try:
                self._publish_dead_letter(dl)
            except Exception:
                log.exception("dead letter not published")
                self.counters.add("deadletters.unpublished")

    def _publish_dead_letter(self, dl: DeadLetter) -> None:
        """Publish the dead letter (seq continued from the store), then store it; its
        stream is marked seen, so neither the echo nor a cache recovery stores it twice."""
        k = (dl.mission_id, dl.KIND)
        key = deadletter_key(dl.mission_id, self.component)
        with self._own_lock:
            self._own_keys.add(key)
            first = self._own_seq.get(k, 0) + 1
        # Only this thread publishes dead letters, so the put needs no lock: holding
        # `_own_lock` across it deadlocked (the put waits for this recorder's own full
        # receive channel while the receive thread waits for the lock to store an Alert).
        pub = self.bus.publisher(dl.mission_id, dl.KIND, self.component, first_seq=first)
        try:
            (stamped,) = pub.put(dl)
            self.counters.add("deadletters.published")
        except ImriskError as err:  # cannot happen for a DeadLetter we built; never lose it
            log.error("dead letter not published: %s", err)
            self.counters.add("deadletters.unpublished")
            stamped = replace(dl, source=self.component, seq=pub.next_seq)
            pub.next_seq += 1
        with self._own_lock:
            self._own_seq[k] = stamped.seq
            self.intake.tracker.offer(stream_of(stamped), stamped.seq)
        self.counters.add("own.deadletter")
        if self.writer.add(stamped):
            self._wake.set()

    def _on_gap(self, gap: Gap) -> None:
        self._own(gap)

    def _on_alert(self, alert: Alert) -> None:
        self._own(alert)

    # ------------------------------------------------------------------ flush
    def _stored(self, refs: list[SegmentRef]) -> None:
        if refs:
            with self._dirty_lock:
                self._dirty.update((r.kind, r.mission_id) for r in refs)
            self.counters.add("stored", sum(r.rows for r in refs))
            self.counters.add("segments", len(refs))
            if self.acks is not None:
                self.acks.stored(refs)
            if self.on_stored:
                try:
                    self.on_stored(refs)
                except Exception:
                    log.exception("on_stored callback failed")

    # ------------------------------------------------------------------ compaction
    def compact(self, *, final: bool = False) -> dict[str, int]:
        """One compaction pass over the partitions written to so far (``final``: merge
        every run of two or more small segments). Returns the pass's report as a dict;
        errors are logged and counted, never raised."""
        if self.compaction is None:
            return {}
        with self._dirty_lock:
            parts = set(self._dirty)
        if not parts:
            return {}
        try:
            rep = compact_store(self.store, self.compaction, only=parts, min_files=2 if final else None)
        except (ImriskError, OSError) as err:  # the small segments are still there: nothing is lost
            log.error("compaction failed (will retry): %s", err)
            self.counters.add("compaction.errors")
            return {}
        self.counters.add("compaction.passes")
        self.counters.add("compaction.merged", len(rep.merged))
        self.counters.add("compaction.removed", len(rep.removed))
        self.counters.add("compaction.rows_rewritten", rep.rows_rewritten)
        return rep.as_dict()

    def _compact_loop(self) -> None:
        _nicer_thread(self.compaction.nice)
        while not self._stop.wait(self.compaction.every_s):
            try:
                self.compact()
            except Exception:  # a bug here must not end compaction for the recorder's lifetime
                log.exception("compaction pass failed")
                self.counters.add("compaction.errors")

    def _missing(self, stream: str) -> list[tuple[int, int]]:
        """The stream's missing seq ranges (for its ack)."""
        with self.intake._lock:
            m = self.intake.tracker.missing.get(stream)
            return list(m) if m else []

    def _flush_for(self, kind: str, mission_id: str) -> None:
        self._take_inbox()  # what was received before the history query is in the answer
        self._stored(self.writer.flush(kind=kind, mission_id=mission_id))

    def _flush_mcaps(self) -> None:
        with self._mcap_lock:
            logs = list(self._mcaps.values())
        for m in logs:
            m.flush()

    def _flush_loop(self) -> None:
        tick_s = max(0.005, min(self.flush_ms / 4000.0, 0.05))
        last_mcap = time.monotonic()
        while not self._stop.is_set():
            self._wake.wait(tick_s)
            self._wake.clear()
            try:
                self.intake.expire_held()
                self._stored(self.writer.flush(due_only=True))
                if self.acks is not None:
                    self.acks.tick()
                if self.mcap_enabled and (time.monotonic() - last_mcap) * 1000.0 >= self.mcap_flush_ms:
                    self._flush_mcaps()
                    last_mcap = time.monotonic()
            except ImriskError as err:
                log.error("flush failed (will retry): %s", err)
                self.counters.add("flush_errors")
                time.sleep(tick_s)

    def flush(self) -> list[SegmentRef]:
        """Write everything accepted so far; returns the segments now durable."""
        if not self._started:
            return []
        self._take_inbox()
        refs = self.writer.flush()
        self._stored(refs)
        if self.mcap_enabled:
            self._flush_mcaps()
        return refs

    def stats(self) -> dict[str, int]:
        out = {f"intake.{k}": v for k, v in (self.intake.counters.snapshot() if self.intake else {}).items()}
        out.update(self.counters.snapshot())
        out["pending"] = self.writer.pending() if self.writer else 0
        out["inbox"] = len(self._inbox)
        out["unannounced_held"] = self.intake.held if self.intake else 0
        out["cache_bytes"] = self.bus.cache_bytes()  # its dead letters' and alerts' caches (bounded)
        if self.recovery is not None:
            out.update(self.recovery.stats())
        return out


def _nicer_thread(increment: int) -> None:
    """Lower the calling thread's CPU priority by ``increment`` (Linux, where a thread is a
    task with its own nice value; elsewhere nothing: a process-wide renice would slow the
    writer too). Refused (no permission): logged, and the thread runs as it was."""
    if increment <= 0 or not sys.platform.startswith("linux"):
        return
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + increment))
    except OSError as err:
        log.warning("compaction thread keeps its priority: %s", err)
