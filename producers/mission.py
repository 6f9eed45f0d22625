"""The mission driver: perception → Detection → simulated task → Outcome, in mission order.

For each interaction i = 1 … N the driver makes the Detection (deterministically from
``(seed, i)``: the same seed gives the same detections whatever the number of workers),
publishes it, then hands it to a simulation worker, which publishes the Outcome and the
Trajectory. At most ``in_flight`` interactions are between "detection published" and
"outcome acknowledged" at once.

Protocols (what the predictor's answer means for the task):

- ``prequential`` (the paper's): the task runs at once; in simulation its outcome does
  not depend on the prediction, so the predictor may hold the detection until every
  earlier outcome is learned. Predictions still come before their outcomes are learned.
- ``live`` (real operations): the task waits for the Prediction of its detection
  (``prediction_timeout_s``), then runs.

A worker that dies or times out is dropped and the task is sent to another; the list of
workers is refreshed from their liveliness tokens, so a restarted worker rejoins.

**Physics twin** (``twin_k`` = K > 0, ``imrisk mission run --twin K``; off by default):
after publishing a detection and before its task runs, the driver asks a worker for the
detection's Twin (``imrisk/@sim/<worker>/twin?k=K``: K simulations with offsets ~
N(0, sigma^2), published by the worker as a ``Twin`` event) with the same retries and
deadline as a task; the predictor (``--twin``) holds the detection until that Twin is
folded. A twin costs K simulations per interaction (``ops/bench/bench_twin.py``).

**Partitions.** While no worker answers (a cut link, every worker restarting) a task
waits and retries; the mission fails (``task_failed``) only once a task has had no
outcome for ``deadline_s`` (default 10 min). Meanwhile `status` says so
(``waiting: no worker answered for 42 s``), shown on the progress bar and logged every
10 s.

**Plan.** Before its first Detection the driver announces the mission's `Plan`
(`announce`): interactions 1 … N, detections from ``plan.source``, outcomes from sources
starting with ``plan.outcome_sources`` (the workers `imrisk mission run --workers N`
starts: ``<mission>-sim``; "" = any worker). The recorder and the
predictor hold and then dead-letter (``unannounced``) what it does not announce, so a flood
of valid-looking events for other ids or from other sources changes nothing of the mission.

**Acknowledgements** (``ack_deadline_s``, default 30 s; ``None`` turns them off): the
driver watches its plan and detection streams against the recorders' acks
(`transport.acks.AckWatch`). Puts that no recorder acknowledges within the deadline (a
put the router dropped while a subscriber matched, e.g. an ACL refusal; no recorder on the
bus) raise an ``unacknowledged`` Alert naming the key and the seq range, published on
the driver's alert stream and logged; `status` and the progress bar show it, and the
summary lists what was still unacknowledged at the end (``unacknowledged``, after
waiting up to 5 s for the last acks). The driver also expects an ack of every Outcome a
worker returned to it: a task whose outcome no recorder acknowledged by the end (its worker
published it while the recorder was down and died before the recorder could fetch it
from its cache) runs once more on a live worker (``outcomes_rerun_unstored``).

**Resume** (``resume=True``, ``imrisk mission run --resume``): the driver first reads
the mission's stored detections and outcomes (the recorder's history), then runs only
what has no outcome: a stored detection is handed to a worker again as it is stored (not
re-published), an interaction with no detection gets one, published under the plan's
source with seqs after the last one stored. So any outage, the driver's own death
included, ends with every interaction once.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from imrisk.schemas import Detection, Outcome, Plan, Pose, decode_one, encode, mission_events
from imrisk.schemas.transport.acks import ACK_DEADLINE_S, AckWatch
from imrisk.schemas.transport.bus import Bus, incarnation_id
from imrisk.schemas.errors import BusError, ConfigError
from imrisk.schemas.keys import (
    SIM_SCOPES, SIM_TOKENS, TWIN_MAX_SIMS, check_id, event_key, parse_sim_token, sim_run_key, sim_twin_key,
)
from imrisk.schemas.vocabulary import PERCEPTIONS, PROTOCOLS

from .perception import detection_from_candidates, generate_candidates, load_candidates, perfect, sample_detection
from .registry import CONFIG_KEY
from .task import DEFAULT_TASK, TaskSpec

log = logging.getLogger("imrisk.mission")

__all__ = ["MissionPlan", "MissionDriver", "plan_detections", "PERCEPTIONS", "PROTOCOLS"]



@dataclass(frozen=True)
class MissionPlan:
    mission_id: str
    interactions: int = 1000
    seed: int = 0
    perception: str = "sampled"
    in_flight: int = 2
    protocol: str = "prequential"
    task: TaskSpec = DEFAULT_TASK
    config_key: str = CONFIG_KEY
    candidates_file: str | None = None
    source: str = "perception-1"
    twin_k: int = 0  # physics twin: simulations per detection before its task (0 = off)
    outcome_sources: str = ""  # source prefixes of the workers whose outcomes count ("" = any worker)

    def __post_init__(self):
        check_id("mission_id", self.mission_id)
        check_id("source", self.source)
        if not isinstance(self.interactions, int) or self.interactions < 1:
            raise ConfigError("must be a whole number >= 1", field="interactions", value=self.interactions)
        if self.perception not in PERCEPTIONS:
            raise ConfigError(f"must be one of {PERCEPTIONS}", field="perception", value=self.perception)
        if self.protocol not in PROTOCOLS:
            raise ConfigError(f"must be one of {PROTOCOLS}", field="protocol", value=self.protocol)
        if not isinstance(self.in_flight, int) or self.in_flight < 1:
            raise ConfigError("must be a whole number >= 1", field="in_flight", value=self.in_flight)
        if self.seed < 0:
            raise ConfigError("must be >= 0", field="seed", value=self.seed)
        if not isinstance(self.twin_k, int) or not 0 <= self.twin_k <= TWIN_MAX_SIMS:
            raise ConfigError(f"must be a whole number in 0 … {TWIN_MAX_SIMS} (0 = no twin)", field="twin",
                              value=self.twin_k)


def plan_detections(plan: MissionPlan) -> Iterator[Detection]:
    """The mission's detections, 1 … N, a pure function of the plan (eq. 7–11)."""
    true_pose = plan.task.start_pose
    loaded = load_candidates(plan.candidates_file) if plan.candidates_file else None
    for i in range(1, plan.interactions + 1):
        rng = np.random.default_rng([plan.seed, i])
        n_cand = 0
        if plan.perception == "sampled":
            d = sample_detection(rng, true_pose)
        elif plan.perception == "perfect":
            d = perfect(true_pose)
        else:
            cs = loaded if loaded is not None else generate_candidates(rng, true_pose)
            d = detection_from_candidates(cs.candidates, cs.ground_truth, true_pose)
            n_cand = len(cs.candidates)
        q = np.asarray(d.estimated_pose[3:], dtype=float)
        est = np.concatenate([d.estimated_pose[:3], q / np.linalg.norm(q)])
        yield Detection(mission_id=plan.mission_id, interaction_id=i, object_key=plan.task.object_key,
                        task_key=plan.task.task_key, config_key=plan.config_key,
                        estimated_pose=Pose.from_array(est), sigma=tuple(float(x) for x in d.sigma),
                        n_candidates=n_cand, perception=plan.perception)


def liveliness_keys(bus: Bus, pattern: str, timeout_s: float = 2.0) -> list[str]:
    return [str(r.ok.key_expr) for r in bus.session.liveliness().get(pattern, timeout=timeout_s) if r.ok is not None]


class MissionDriver:
    """Runs one mission's interactions across the workers on the bus."""

    def __init__(self, bus: Bus, plan: MissionPlan, *, progress: bool = True, task_timeout_s: float = 60.0,
                 prediction_timeout_s: float = 30.0, deadline_s: float = 600.0, resume: bool = False,
                 history_timeout_s: float = 10.0, on_outcome: Callable[[Outcome], None] | None = None,
                 ack_deadline_s: float | None = ACK_DEADLINE_S):
        if not deadline_s > 0:
            raise ConfigError("must be > 0", field="deadline_s", value=deadline_s)
        if ack_deadline_s is not None and not ack_deadline_s > 0:
            raise ConfigError("must be > 0 (None: off)", field="ack_deadline_s", value=ack_deadline_s)
        self.ack_deadline_s = ack_deadline_s
        self.acks: AckWatch | None = None
        self.ack_alerts: list = []
        self._tasks: dict[int, tuple[Detection, bytes]] = {}  # interaction -> what was handed to a worker
        self.reruns_unstored = 0
        self.bus, self.plan = bus, plan
        self.progress = progress
        self.task_timeout_s = task_timeout_s
        self.prediction_timeout_s = prediction_timeout_s
        self.deadline_s = deadline_s
        self.resume, self.history_timeout_s = resume, history_timeout_s
        self.status = "starting"
        self._bar = None
        self.resumed: dict[str, int] = {}
        self.on_outcome = on_outcome
        self.outcomes: dict[int, Outcome] = {}
        self.retries = 0
        self.twins = 0
        self.twin_s = 0.0  # wall seconds waited for twins (sum over interactions)
        self._lock = threading.Lock()
        self._predicted: dict[int, threading.Event] = collections.defaultdict(threading.Event)
        self._slots: queue.Queue[str] = queue.Queue()
        self._known: set[str] = set()
        self._dead: set[str] = set()
        self.foreign: set[str] = set()  # workers seen bound to another mission (never asked)
        self._announced: Plan | None = None

    # ------------------------------------------------------------------ plan
    def announce(self) -> Plan:
        """Publish the mission's `Plan` (interactions 1 … N, detections from the plan's
        source) under ``imrisk/<mission>/plan/<component>-<6 hex>``, once per driver;
        `run` calls it first. Consumers that know it hold, then dead-letter, events of
        interactions it does not announce (`schemas.plans`). A resumed driver announces
        the same plan again, which changes nothing."""
        if self._announced is None:
            src = self._src = incarnation_id(self.bus.component)
            (self._announced,) = self._watched(self.bus.publisher(self.plan.mission_id, "plan", src)).put(
                Plan(mission_id=self.plan.mission_id, interactions=self.plan.interactions,
                     detection_sources=self.plan.source, outcome_sources=self.plan.outcome_sources or None))
            log.info("announced %s: interactions 1..%d, detections from %s", self.plan.mission_id,
                     self.plan.interactions, self.plan.source)
        return self._announced

    # ------------------------------------------------------------------ acknowledgements
    def _watched(self, pub):
        """`pub`, its puts compared with the recorders' acks (when acks are on)."""
        if self.ack_deadline_s is None:
            return pub
        if self.acks is None:
            from imrisk.schemas.transport.acks import AckWatch
            self.acks = AckWatch(self.bus, deadline_s=self.ack_deadline_s, on_alert=self._unacknowledged)
        return self.acks.watch(pub)

    def _unacknowledged(self, alert) -> None:
        """Puts no recorder acknowledged in time: say so on the bus, the bar and the log."""
        self.ack_alerts.append(alert)
        self.status = f"unacknowledged: {alert.message.split(' were ')[0]}"
        if self._bar is not None:
            self._bar.set_postfix_str(self.status)
        try:
            self.bus.publisher(alert.mission_id, "alert", self._src).put(alert)
        except Exception:  # the alert is logged and in the summary even if the bus refuses it
            log.exception("unacknowledged alert not published")

    def _rerun_unstored(self) -> int:
        """Tasks whose Outcome no recorder acknowledged within the ack deadline (its worker
        published it while the recorder was away, then died before the recorder could fetch
        it from its cache: the only copy was the reply to the driver) run once more, on a
        live worker, so every interaction's outcome is stored (the `outcomes` view keeps the
        first stored per interaction). Not on a bus where nothing acknowledges anything (no
        recorder): the `unacknowledged` alerts say so. → tasks run again."""
        if self.acks is None:
            return 0
        self.acks.wait(self.ack_deadline_s)
        if not self.bus.counters["acks.received"]:
            return 0

        def key(oc: Outcome) -> str:
            return event_key(self.plan.mission_id, "outcome", oc.source)
        with self._lock:
            lost = sorted(i for i, oc in self.outcomes.items() if i in self._tasks and not self.acks.acked(key(oc), oc.seq))
        for i in lost:
            det, payload = self._tasks[i]
            log.warning("interaction %d: its outcome was never stored (no recorder acknowledged it); running it again", i)
            oc = self._on_a_worker(det, lambda w, t: self._ask(w, payload, t), self.task_timeout_s)
            with self._lock:
                self.acks.forget(key(self.outcomes[i]), self.outcomes[i].seq)
                self.outcomes[i] = oc
            self.acks.expect(key(oc), oc.seq)
        return len(lost)

    def _ack_summary(self) -> dict:
        if self.acks is None:
            return {}
        self.acks.wait(min(self.ack_deadline_s, 5.0))  # the last detections' acks are on their way
        out = {"unacknowledged": self.acks.status(older_than_s=0), "unacknowledged_alerts": len(self.ack_alerts),
               "outcomes_rerun_unstored": self.reruns_unstored}
        self.acks.close()
        return out

    # ------------------------------------------------------------------ workers
    def workers(self) -> list[str]:
        """Workers on the bus that may run this mission: unbound ones and those bound to it
        (a worker bound to another mission is never used)."""
        live = liveliness_keys(self.bus, SIM_TOKENS)
        bound = {}
        for key in liveliness_keys(self.bus, SIM_SCOPES):
            w, m = parse_sim_token(key)
            bound.setdefault(w, set()).add(m)
        out = []
        for key in live:
            w, _ = parse_sim_token(key)
            if w in self.foreign:
                continue
            if w not in bound or self.plan.mission_id in bound[w]:
                out.append(w)
            else:
                self.foreign.add(w)
        return sorted(out)

    def wait_for_workers(self, n: int, timeout_s: float = 60.0) -> list[str]:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            ws = self.workers()
            if len(ws) >= n:
                return ws
            time.sleep(0.1)
        raise BusError(f"only {len(self.workers())} of {n} simulation workers joined within {timeout_s:.0f}s",
                       reason="no_workers", field="workers", value=n)

    def _refresh_slots(self) -> None:
        with self._lock:
            for w in self.workers():
                if w not in self._known:
                    self._known.add(w)
                    self._dead.discard(w)
                    for _ in range(max(1, -(-self.plan.in_flight // max(1, len(self._known))))):
                        self._slots.put(w)

    # ------------------------------------------------------------------ one task
    def _execute(self, det: Detection, payload: bytes) -> Outcome:
        if self.plan.twin_k:
            t0 = time.perf_counter()
            self._on_a_worker(det, lambda w, t: self._ask_twin(w, payload, t), self.task_timeout_s * self.plan.twin_k)
            with self._lock:
                self.twins += 1
                self.twin_s += time.perf_counter() - t0
        if self.plan.protocol == "live":
            if not self._predicted[det.interaction_id].wait(self.prediction_timeout_s):
                log.warning("no prediction for interaction %d within %.0fs; running anyway",
                            det.interaction_id, self.prediction_timeout_s)
        return self._on_a_worker(det, lambda w, t: self._ask(w, payload, t), self.task_timeout_s)

    def _on_a_worker(self, det: Detection, ask: Callable[[str, float], object | None], timeout_s: float):
        """``ask(worker, timeout_s)`` on free workers until one answers (not None), within
        the deadline; a worker that gives no answer is dropped and another is asked."""
        t0 = last_note = time.monotonic()
        while True:
            waited = time.monotonic() - t0
            if waited >= self.deadline_s:
                raise BusError(f"no worker completed the task within the deadline of {self.deadline_s:.0f}s "
                               f"(resume with: imrisk mission run --resume {self.plan.mission_id})",
                               reason="task_failed", field="interaction_id", value=det.interaction_id)
            if waited >= 5 and time.monotonic() - last_note >= 10:
                self.status = f"waiting: no worker answered for {waited:.0f} s (deadline {self.deadline_s:.0f} s)"
                log.warning("interaction %d: %s", det.interaction_id, self.status)
                if self._bar is not None:
                    self._bar.set_postfix_str(self.status)
                last_note = time.monotonic()
            try:
                w = self._slots.get(timeout=min(5.0, max(0.1, self.deadline_s - waited)))
            except queue.Empty:
                self._refresh_slots()
                continue
            if w in self._dead:
                continue
            oc = ask(w, min(timeout_s, max(1.0, self.deadline_s - waited)))
            if oc is not None:
                self._slots.put(w)
                self.status = "running"
                return oc
            with self._lock:
                self.retries += 1
                self._dead.add(w)
                self._known.discard(w)
            log.warning("worker %s gave no outcome for interaction %d; retrying elsewhere", w, det.interaction_id)
            self._refresh_slots()
            time.sleep(0.2)  # a partition: do not spin on workers whose tokens have not expired yet

    def _ask(self, worker: str, payload: bytes, timeout_s: float | None = None, *, key: str | None = None,
             kind: str = "outcome"):
        try:
            for r in self.bus.session.get(key or sim_run_key(worker), payload=payload,
                                          timeout=timeout_s or self.task_timeout_s):
                if r.ok is not None:
                    return decode_one(r.ok.payload.to_bytes(), expect_kind=kind)
                why = r.err.payload.to_bytes()[:200]
                if b"[wrong_mission]" in why:  # bound to another mission: never ask it again
                    self.foreign.add(worker)
                log.warning("worker %s refused: %s", worker, why)
        except Exception as exc:
            log.warning("query to %s failed: %s", worker, exc)
        return None

    def _ask_twin(self, worker: str, payload: bytes, timeout_s: float):
        return self._ask(worker, payload, timeout_s, key=f"{sim_twin_key(worker)}?k={self.plan.twin_k}", kind="twin")

    # ------------------------------------------------------------------ mission
    def run(self) -> dict:
        plan = self.plan
        t0 = time.perf_counter()
        self.announce()
        if plan.protocol == "live":
            self.bus.subscribe(mission_events(plan.mission_id, "prediction"),
                               lambda ev, key: self._predicted[ev.interaction_id].set())
        self._refresh_slots()
        if not self._known:
            raise BusError("no simulation worker on the bus", reason="no_workers", field="workers", value=0)
        pub = self._watched(self.bus.publisher(plan.mission_id, "detection", plan.source))
        bar = None
        if self.progress:
            from tqdm import tqdm
            bar = tqdm(total=plan.interactions, unit="int", desc=plan.mission_id, smoothing=0.05)
        self._bar = bar
        gate = threading.Semaphore(plan.in_flight)
        successes = 0
        modes: collections.Counter[str] = collections.Counter()
        errors: list[BaseException] = []

        def done(fut, det):
            nonlocal successes
            gate.release()
            exc = fut.exception()
            if exc is not None:
                errors.append(exc)
                return
            oc = fut.result()
            with self._lock:
                self.outcomes[det.interaction_id] = oc
                successes += oc.success
                modes[oc.failure_mode] += 1
                n = len(self.outcomes)
            if self.acks is not None:  # the worker published it: a recorder should acknowledge it
                self.acks.expect(event_key(plan.mission_id, "outcome", oc.source), oc.seq)
            if self.on_outcome:
                self.on_outcome(oc)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(success=f"{successes / n:.0%}", refresh=False)

        stored_dets, done_ids = self._stored() if self.resume else ({}, set())
        for o in self.outcomes.values():
            successes += o.success
            modes[o.failure_mode] += 1
        if self.resume:
            pub.next_seq = self._last_seq + 1  # the store's last seq of this stream: never one reused
            if bar is not None:
                bar.update(len(done_ids))
        self.status = "running"
        with ThreadPoolExecutor(max_workers=plan.in_flight, thread_name_prefix="task") as pool:
            for det in plan_detections(plan):
                if det.interaction_id in done_ids:
                    if det.interaction_id not in stored_dets:  # its outcome is stored, its detection was lost
                        pub.put(det)
                        self.resumed["detections_republished"] = self.resumed.get("detections_republished", 0) + 1
                    continue
                gate.acquire()
                if errors:
                    break
                if det.interaction_id in stored_dets:  # stored already: hand it over as stored, not again
                    det = stored_dets[det.interaction_id]
                    payload = encode(det)
                else:
                    (det,), payload = pub.put_payload(det)
                self._tasks[det.interaction_id] = (det, payload)
                fut = pool.submit(self._execute, det, payload)
                fut.add_done_callback(lambda f, d=det: done(f, d))
        if bar is not None:
            bar.close()
        if errors:
            self.status = "failed"
            raise errors[0]
        self.reruns_unstored = self._rerun_unstored()
        self.status = "done"
        wall = time.perf_counter() - t0
        return {"mission_id": plan.mission_id, "interactions": len(self.outcomes), "successes": successes,
                "failure_modes": dict(sorted(modes.items())), "wall_s": round(wall, 3),
                "interactions_per_s": round(len(self.outcomes) / wall, 2) if wall > 0 else None,
                "workers": len(self._known), "retries": self.retries, "perception": plan.perception,
                "worker_ids": sorted({oc.worker for oc in self.outcomes.values()}),
                "foreign_workers_skipped": sorted(self.foreign),
                "protocol": plan.protocol, "seed": plan.seed, "in_flight": plan.in_flight,
                **({"twin": {"k": plan.twin_k, "twins": self.twins, "twin_s": round(self.twin_s, 3)}}
                   if plan.twin_k else {}),
                **({"resumed": dict(self.resumed)} if self.resume else {}), **self._ack_summary()}

    def _stored(self) -> tuple[dict[int, Detection], set[int]]:
        """What the store holds of this mission (from history): its detections by
        interaction (the first stored), and the interactions that have an outcome."""
        from imrisk.schemas.transport.history import fetch_history, wait_for_history_server
        plan = self.plan
        wait_for_history_server(self.bus, plan.mission_id, self.history_timeout_s)
        dets: dict[int, Detection] = {}
        history = fetch_history(self.bus, plan.mission_id, "detection", timeout_s=self.history_timeout_s)
        self._last_seq = max((d.seq for d in history if d.source == plan.source), default=0)
        for d in sorted(history, key=lambda d: (d.t_ns, d.source, d.seq)):
            if 1 <= d.interaction_id <= plan.interactions:
                dets.setdefault(d.interaction_id, d)
        stored_ocs: dict[int, Outcome] = {}
        for o in sorted(fetch_history(self.bus, plan.mission_id, "outcome", timeout_s=self.history_timeout_s),
                        key=lambda o: (o.t_ns, o.source, o.seq)):
            if 1 <= o.interaction_id <= plan.interactions:
                stored_ocs.setdefault(o.interaction_id, o)
        done = set(stored_ocs)
        with self._lock:  # the summary covers the whole mission
            self.outcomes.update(stored_ocs)
        self.resumed = {"outcomes_stored": len(done), "detections_stored": len(dets),
                        "tasks_rerun": len(set(dets) - done), "detections_new": plan.interactions - len(set(dets) | done)}
        log.info("resuming %s: %s", plan.mission_id, self.resumed)
        return dets, done

