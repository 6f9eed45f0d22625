"""`imrisk sim-worker`: runs interactions' physics for any mission that asks.

A worker announces itself with a liveliness token ``imrisk/@sim/<worker>`` and answers
queries on ``imrisk/@sim/<worker>/run`` whose payload is one Detection (wire format).
A worker bound to one mission (``mission_id``; `imrisk mission run` binds the workers it
starts) first declares ``imrisk/@sim/<worker>/mission/<mission>``, so other missions'
drivers never pick it, and refuses any other mission's detection with a typed error
(``wrong_mission``), so a driver that does not look is refused, never served.
For each it runs the pick-and-place in its own pybullet world — planned from the
detection's *estimated* pose, executed on the object at the task's true start pose —
publishes the Outcome and the Trajectory as ``imrisk/<mission>/{outcome,trajectory}/<worker>-<6 hex>``
(one source per process run, so a restarted worker never reuses a seq)
(RELIABLE, BLOCK) and replies with the Outcome payload as the acknowledgement.

One query at a time per worker (one physics client); a campaign scales by adding
workers on any machine that can reach the bus. The physics is deterministic: the same
detection gives the same outcome on every worker, in any order (producers/sim.py).
If a worker dies mid-task the mission re-sends the detection elsewhere; a duplicate
Outcome that may result is dropped by the predictor (learned once per interaction).

**Physics twin** (issue #14): ``imrisk/@sim/<worker>/twin?k=<K>`` takes one Detection
too; the worker runs K simulations of the task with offsets ~ N(0, sigma^2)
(``producers/twin.py``), publishes the ``Twin`` on ``imrisk/<mission>/twin/<worker>-<6 hex>``
and replies with it. A detection of a task or configuration the simulator does not know
gets a Twin with status ``unavailable`` (published too, so a predictor waiting for it
goes on); a bad ``k`` or payload is refused with the typed error, as on ``run``.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from imrisk.schemas import Detection, Outcome, Pose, Trajectory, Twin, decode_one, encode
from imrisk.schemas.transport.bus import Bus, incarnation_id
from imrisk.schemas.errors import ConfigError, ImriskError, SchemaError
from imrisk.schemas.keys import check_id, parse_twin_parameters, sim_run_key, sim_scope_token, sim_token, sim_twin_key

from .sim import SimResult, Simulator
from .registry import config_for, task_for
from .twin import run_twin, unavailable_twin

log = logging.getLogger("imrisk.sim-worker")

__all__ = ["SimWorker", "outcome_events"]


def outcome_events(det: Detection, res: SimResult, worker: str) -> tuple[Outcome, Trajectory]:
    env = dict(mission_id=det.mission_id, interaction_id=det.interaction_id)
    oc = Outcome(**env, success=bool(res.success), failure_mode=res.failure_mode,
                 fa_distance_m=float(res.fa_distance_m), end_pose=Pose.from_array(res.end_pose),
                 desired_pose=Pose.from_array(res.desired_pose), true_start_pose=Pose.from_array(res.true_start_pose),
                 sim_steps=int(res.steps), worker=worker)
    tr = Trajectory(**env, t_s=tuple(float(t) for t in res.traj_t_s),
                    q_rad=tuple(tuple(float(x) for x in q) for q in res.traj_q_rad),
                    object_pose=tuple(tuple(float(x) for x in p) for p in res.traj_object_pose))
    return oc, tr


class SimWorker:
    def __init__(self, bus: Bus, worker_id: str | None = None, simulator_factory=Simulator,
                 mission_id: str | None = None):
        self.bus = bus
        self.mission_id = None if mission_id is None else check_id("mission_id", mission_id)
        self.worker_id = worker_id or incarnation_id("sim")
        # Events are published as this incarnation: a restarted worker with the same id
        # starts its seq at 1 again, and an old (source, seq) would read as a duplicate.
        self.source = self.worker_id if worker_id is None else incarnation_id(worker_id)
        self._factory = simulator_factory
        self._sims: dict[tuple[str, str, str], Simulator] = {}
        self.done = 0
        self.rejected = 0
        self.twins = 0
        self.twin_sims = 0

    def _sim(self, det: Detection) -> Simulator:
        key = (det.object_key, det.task_key, det.config_key)
        if key not in self._sims:
            self._sims[key] = self._factory(task_for(det.object_key, det.task_key), config_for(det.config_key))
        return self._sims[key]

    def _detection(self, payload: bytes) -> Detection:
        det = decode_one(payload, expect_kind="detection")
        assert isinstance(det, Detection)
        if self.mission_id is not None and det.mission_id != self.mission_id:
            raise SchemaError(f"this worker serves mission {self.mission_id} only", reason="wrong_mission",
                              field="mission_id", value=det.mission_id)
        return det

    def handle_twin(self, payload: bytes, parameters: str) -> Twin:
        """Run a detection's physics twin (``k`` from the query's parameters), publish it."""
        k = parse_twin_parameters(parameters)
        det = self._detection(payload)
        try:
            sim = self._sim(det)
        except ConfigError as err:
            tw = unavailable_twin(det, err, self.worker_id)
        else:
            tw = run_twin(sim, det, k, self.worker_id)
            self.twin_sims += k
        (tw,) = self.bus.publisher(det.mission_id, "twin", self.source).put(tw)
        self.twins += 1
        return tw

    def handle(self, payload: bytes) -> Outcome:
        det = self._detection(payload)
        sim = self._sim(det)
        res = sim.run(det.estimated_pose.as_array(), sim.task.start_pose)
        oc, tr = outcome_events(det, res, self.worker_id)
        (oc,) = self.bus.publisher(det.mission_id, "outcome", self.source).put(oc)
        self.bus.publisher(det.mission_id, "trajectory", self.source).put(tr)
        self.done += 1
        return oc

    def serve(self, stop: threading.Event | None = None, max_tasks: int | None = None) -> None:
        stop = stop or threading.Event()
        s = self.bus.session
        queryable = self.bus.declare(s.declare_queryable(sim_run_key(self.worker_id), zenoh.handlers.FifoChannel(64)))
        twin_q = self.bus.declare(s.declare_queryable(sim_twin_key(self.worker_id), zenoh.handlers.FifoChannel(64)))
        if self.mission_id is not None:  # the scope first: a driver never sees this worker unscoped
            self.bus.declare(s.liveliness().declare_token(sim_scope_token(self.worker_id, self.mission_id)))
        self.bus.declare(s.liveliness().declare_token(sim_token(self.worker_id)))
        log.info("worker %s ready", self.worker_id)
        while not stop.is_set() and (max_tasks is None or self.done < max_tasks):
            query, is_twin = queryable.try_recv(), False
            if query is None:
                query, is_twin = twin_q.try_recv(), True
            if query is None:
                time.sleep(0.002)
                continue
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                ev = self.handle_twin(payload, str(query.parameters)) if is_twin else self.handle(payload)
                query.reply(query.key_expr, encode(ev))
            except ImriskError as err:
                self.rejected += 1
                log.warning("rejected task: %s", err)
                query.reply_err(str(err).encode())
            finally:
                query.drop()

    def close(self) -> None:
        for sim in self._sims.values():
            sim.close()
