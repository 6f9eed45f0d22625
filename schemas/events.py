"""Events: frozen values of the domain, one class per kind.

Every event carries this envelope (docs/architecture.md):

- ``source``: producer id (a key chunk); ``seq``: uint64 starting at 1, gap-free per
  stream = key expression (mission, kind, source) (0 = "not yet assigned": the
  publisher assigns it);
- ``mission_id``; ``interaction_id``: uint64, the interaction's ordinal in its mission
  (mission order = interaction_id order; 0 for events not about one interaction);
- ``t_ns``: UTC wall time in integer nanoseconds at creation/publication (never a
  sensor's or a simulator's clock: a sensor stamp has its own field,
  ``Detection.sensor_t_ns``); ``schema_version``.

``(mission, kind, source, seq)`` is an event's identity (DESIGN's ``(source, seq)``
per stream). Units are in the names (``_m``, ``_rad``,
``_ns``, ``_s``); poses are in the world frame, quaternions scipy-style (x, y, z, w).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields
from typing import ClassVar, Sequence

import numpy as np

from .errors import SchemaError
from .fastinit import slot as _slot, twin as _twin, written_out_init
from .vocabulary import POSE_NAMES, SIGMA_NAMES

SCHEMA_VERSION = 2
"""Version 2 (additive over 1): Outcome's simulation fields are nullable and it gains
``reported_by`` and ``note``; Detection gains ``sensor_t_ns``; Prediction gains the
experts' probabilities and weights, ``aggregation`` and ``ood_conformal_p``, and its
``p_success``/``p_failure`` are the published aggregate (issue #14); DeadLetter keeps a
bounded payload prefix plus the payload's length and SHA-256. Version-1 payloads and
segments still decode (the new fields are null). ``plan`` (`Plan`) is a kind of version 2
only (issue #18)."""

#: The experts behind a Prediction's published probability, in column order
#: (``p_success_<name>``, ``weight_<name>``); see ``consumers/core/experts.py``.
#: The first five have had their columns since version 2 began; ``tol`` (the grasp-tolerance
#: model) was added later, and its two columns come at the very end of a Prediction.
EXPERT_NAMES: tuple[str, ...] = ("gnb", "gnb_log", "lr", "lr_log", "base", "tol")
#: The grasp-tolerance expert (``consumers/core/experts.py`` ``ToleranceExpert``).
TOL_EXPERT = "tol"
#: The optional physics twin expert (``mission run --twin K``): its columns
#: ``p_success_twin``, ``weight_twin`` follow the first five experts' in a version-2
#: Prediction, before ``tol``'s.
TWIN_EXPERT = "twin"
#: Twin statuses: ``ok`` (``n_sims`` simulations ran), ``unavailable`` (the simulator does
#: not know the task or configuration: no probability, the prediction goes ahead without it).
TWIN_STATUSES: tuple[str, ...] = ("ok", "unavailable")

JOINTS = 9  # Panda: 7 arm joints + 2 fingers

__all__ = [
    "SCHEMA_VERSION", "EXPERT_NAMES", "TOL_EXPERT", "TWIN_EXPERT", "TWIN_STATUSES", "Twin", "SIGMA_NAMES", "POSE_NAMES", "JOINTS", "Pose", "Event",
    "Detection", "Prediction", "Outcome", "Trajectory", "Metrics", "Alert", "DeadLetter", "Gap",
    "Plan", "EVENT_TYPES", "now_ns", "stamp_events",
]


def now_ns() -> int:
    """UTC wall clock, integer nanoseconds."""
    return time.time_ns()


@dataclass(frozen=True, slots=True)
class Pose:
    """A 6-DOF pose: position in metres, orientation as a unit quaternion (x, y, z, w)."""

    x_m: float
    y_m: float
    z_m: float
    qx: float = 0.0
    qy: float = 0.0
    qz: float = 0.0
    qw: float = 1.0

    def as_array(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m, self.z_m, self.qx, self.qy, self.qz, self.qw], dtype=np.float64)

    @classmethod
    def from_array(cls, a) -> "Pose":
        v = [float(x) for x in a]
        if len(v) != 7:
            raise ValueError(f"a pose has 7 values (x y z qx qy qz qw), got {len(v)}")
        return cls(*v)

    def position_distance_m(self, other: "Pose") -> float:
        return math.dist((self.x_m, self.y_m, self.z_m), (other.x_m, other.y_m, other.z_m))


@dataclass(frozen=True, slots=True, kw_only=True)
class Event:
    """The envelope. Subclasses add the payload; all fields are keyword-only."""

    KIND: ClassVar[str] = ""

    mission_id: str
    interaction_id: int = 0
    source: str = ""
    seq: int = 0
    t_ns: int = field(default_factory=now_ns)
    schema_version: int = SCHEMA_VERSION

    @property
    def identity(self) -> tuple[str, str, str, int]:
        return (self.mission_id, self.KIND, self.source, self.seq)


@dataclass(frozen=True, slots=True, kw_only=True)
class Detection(Event):
    """Perception's estimate of an object's pose and its uncertainty, before the task.

    ``sigma``: 6 standard deviations (x y z in m, roll pitch yaw in rad; eq. 2), the
    classifier's features. ``covariance``: optional full 6x6 row-major (36 values, same
    axis order). ``n_candidates``: pose candidates behind the estimate (0 = not a set).
    ``sensor_t_ns``: the sensor's own stamp of the estimate (e.g. a ROS header.stamp, which
    may be sim time), integer ns on the sensor's clock, or None; ``t_ns`` stays the UTC
    wall time of publication.
    """

    KIND: ClassVar[str] = "detection"

    object_key: str
    task_key: str
    config_key: str
    estimated_pose: Pose
    sigma: tuple[float, float, float, float, float, float]
    covariance: tuple[float, ...] | None = None
    n_candidates: int = 0
    perception: str = "sampled"
    frame_id: str = "world"
    sensor_t_ns: int | None = None

    @property
    def model_key(self) -> str:
        """One model per (object, task, configuration) — paper 5.4."""
        return f"{self.object_key}/{self.task_key}/{self.config_key}"


@dataclass(frozen=True, slots=True, kw_only=True)
class Prediction(Event):
    """The predictor's answer for one Detection, published before the task runs.

    ``status``: "ok"; "untrained" (no outcome learned yet for this model key: the
    probabilities are null, not invented); "one_class" (only one outcome class seen so
    far: river's GNB would answer 1.0 for it; we publish null probabilities instead).
    ``model_version``: outcomes learned into this model before this prediction.

    ``p_success``/``p_failure``: the **published** probability (schema version 2: the
    online aggregate of the calibrated experts; version 1: the GNB). ``p_success_<e>``:
    expert ``e``'s raw P(success) (``gnb`` = the paper's GNB, bit-identical to river);
    ``weight_<e>``: its weight in the aggregate (``aggregation`` names the rule);
    ``ood_conformal_p``: the conformal p-value of the joint OOD score (null until defined).
    ``p_success_twin``/``weight_twin``: the physics twin expert (the predictor runs with
    ``--twin``), null otherwise. ``p_success_tol``/``weight_tol``: the grasp-tolerance
    expert (the last two columns; null in predictions written before it).
    Version-1 events decode with these fields null.
    """

    KIND: ClassVar[str] = "prediction"

    detection_source: str
    detection_seq: int
    model_key: str
    model_version: int
    status: str
    p_success: float | None = None
    p_failure: float | None = None
    p_success_calibrated: float | None = None
    ood_score: float | None = None
    ood_flag: bool = False
    expected_cost: float | None = None
    recommendation: str = "re-observe"
    reason: str = ""
    protocol: str = "prequential"
    p_success_gnb: float | None = None
    p_success_gnb_log: float | None = None
    p_success_lr: float | None = None
    p_success_lr_log: float | None = None
    p_success_base: float | None = None
    weight_gnb: float | None = None
    weight_gnb_log: float | None = None
    weight_lr: float | None = None
    weight_lr_log: float | None = None
    weight_base: float | None = None
    aggregation: str | None = None
    ood_conformal_p: float | None = None
    p_success_twin: float | None = None
    weight_twin: float | None = None
    p_success_tol: float | None = None
    weight_tol: float | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class Outcome(Event):
    """What happened: f_a (eq. 5-6) applied to the end pose, and how it failed.

    ``failure_mode``: one of `vocabulary.FAILURE_MODES`: "none" (success), the
    simulator's "missed_grasp", "dropped", "inaccurate", "tipped", or "aborted" (the task
    was not executed: never learned) and "unknown" (it failed, nobody can tell how).

    The simulation fields are None for a real operation (schema v2): ``fa_distance_m``
    (the acceptance distance), the end/desired/true start poses and ``sim_steps``.
    ``worker``: who executed it; ``reported_by``: who reported it (an operator, a vessel
    system); ``note``: free text. A real Outcome needs only the envelope, ``success`` and
    ``failure_mode``.
    """

    KIND: ClassVar[str] = "outcome"

    success: bool
    failure_mode: str
    fa_distance_m: float | None = None
    end_pose: Pose | None = None
    desired_pose: Pose | None = None
    true_start_pose: Pose | None = None
    sim_steps: int | None = None
    worker: str = ""
    reported_by: str | None = None
    note: str | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class Trajectory(Event):
    """Robot joint states and object poses of one interaction, batched for replay.

    ``t_s``: sim time since the task started (s); ``q_rad``: per sample 9 joint
    positions (7 arm + 2 finger joints, fingers in m); ``object_pose``: per sample 7
    values (x y z qx qy qz qw), world frame.
    """

    KIND: ClassVar[str] = "trajectory"

    t_s: tuple[float, ...]
    q_rad: tuple[tuple[float, ...], ...]
    object_pose: tuple[tuple[float, ...], ...]


@dataclass(frozen=True, slots=True, kw_only=True)
class Metrics(Event):
    """Online prequential metrics of one model; ``calibration_json`` holds Table 2 bins."""

    KIND: ClassVar[str] = "metrics"

    model_key: str
    n_outcomes: int
    n_predicted: int
    accuracy: float | None = None
    brier: float | None = None
    log_loss: float | None = None
    ece: float | None = None
    cm_ff: int = 0
    cm_fs: int = 0
    cm_sf: int = 0
    cm_ss: int = 0
    calibration_json: str = "[]"
    final: bool = False


@dataclass(frozen=True, slots=True, kw_only=True)
class Alert(Event):
    """Something an operator should see.

    ``alert_kind``: "drift" in the prediction error; "ood" detection (``value`` = its
    ood score); "held" — detections held waiting for an earlier outcome (``value`` = the
    interaction waited for, ``interaction_id`` = the oldest held); "hold_timeout" — the
    predictor gave up waiting for the outcomes of interactions ``interaction_id`` …
    ``value`` (a decision in the log: a replay folds it back).
    """

    KIND: ClassVar[str] = "alert"

    model_key: str
    alert_kind: str
    message: str
    value: float | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class DeadLetter(Event):
    """A payload a component rejected, and why (never learned from).

    ``payload``: the first bytes of the payload as received (at most
    `intake.DEAD_LETTER_PREFIX_BYTES`: an outsider's payload is never kept whole);
    ``payload_bytes`` its full length and ``payload_sha256`` the hex SHA-256 of all of it
    (schema v2; a v1 DeadLetter kept the whole payload and reads these as None).
    """

    KIND: ClassVar[str] = "deadletter"

    key_expr: str
    reason: str
    field_name: str
    value: str
    message: str
    payload: bytes
    payload_bytes: int | None = None
    payload_sha256: str | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class Gap(Event):
    """A subscriber saw ``observed_source`` jump: seqs [expected_seq, received_seq) are missing."""

    KIND: ClassVar[str] = "gap"

    observed_source: str
    observed_kind: str
    expected_seq: int
    received_seq: int


@dataclass(frozen=True, slots=True, kw_only=True)
class Twin(Event):
    """The physics twin of one Detection (schema version 2; issue #14): before the task,
    a simulation worker ran ``n_sims`` pick-and-places of the task's part at its nominal
    pose, each planned from that pose composed with an offset drawn from N(0, sigma^2)
    (eq. 9-10 with the detection's sigma; the offsets are ``numpy.random.default_rng(seed)``
    normals times sigma, so anyone can redo them), and ``n_success`` of them succeeded.

    ``interaction_id``, ``detection_source``/``detection_seq``: the Detection it answers;
    ``status``: ``ok`` or ``unavailable`` (the simulator does not know the task or the
    configuration: ``n_sims = n_success = 0``, ``reason`` says why); ``sim_s``: wall
    seconds the simulations took on ``worker`` (a cost measurement: no fold reads it).
    """

    KIND: ClassVar[str] = "twin"

    detection_source: str
    detection_seq: int
    model_key: str
    status: str
    n_sims: int
    n_success: int
    seed: int
    sim_s: float | None = None
    worker: str = ""
    reason: str = ""


@dataclass(frozen=True, slots=True, kw_only=True)
class Plan(Event):
    """What a mission driver announces before its first Detection (schema v2, issue #18).

    ``interactions``: the mission's interaction ids are 1 … ``interactions``;
    ``detection_sources``: the comma-separated sources its Detections come from ("" =
    any source). Consumers that know a mission's plan hold a Detection, Prediction,
    Outcome or Trajectory with an id above it, or a Detection from another source, and
    dead-letter it as ``unannounced`` (`plans.Plans`). A mission has one plan, from the
    driver's source (``mission[-*]``): the same plan again (a resumed driver) changes
    nothing, a different one is a ``conflict``. ``outcome_sources`` (None or "" = any):
    comma-separated source *prefixes*; an Outcome or Trajectory whose source starts with
    none of them is unannounced too (the workers a driver starts, e.g. ``m-1-sim`` for
    ``m-1-sim1-3fa2c1``). ``interaction_id`` is 0.
    """

    KIND: ClassVar[str] = "plan"

    interactions: int
    detection_sources: str = ""
    outcome_sources: str | None = None

    @property
    def sources(self) -> frozenset[str]:
        return frozenset(s for s in self.detection_sources.split(",") if s)

    @property
    def outcome_prefixes(self) -> frozenset[str]:
        """The source prefixes an Outcome or Trajectory must start with (empty: any source)."""
        return frozenset(s for s in (self.outcome_sources or "").split(",") if s)


EVENT_TYPES: dict[str, type[Event]] = {
    c.KIND: c for c in (Detection, Prediction, Outcome, Trajectory, Metrics, Alert, DeadLetter, Gap, Plan, Twin)
}


for _cls in (Pose, *EVENT_TYPES.values()):
    written_out_init(_cls)  # built on every decode, prediction and stamp


def stamp_events(events: "Event | Sequence[Event]", *, kind: str, mission_id: str, source: str,
                 first_seq: int) -> "list[Event]":
    """What a publisher of one stream sends: `events` with its mission, source and
    consecutive seqs from `first_seq`. SchemaError(reason="wrong_type") if one is not of
    the stream's `kind` (nothing stamped, so no seq is used)."""
    evs = [events] if isinstance(events, Event) else list(events)
    for e in evs:
        if e.KIND != kind:
            raise SchemaError(f"this publisher sends {kind}", reason="wrong_type", field="kind", value=e.KIND)
    return [_stamped(e, mission_id, source, first_seq + i) for i, e in enumerate(evs)]


_RESTAMPERS: dict[type, object] = {}


def _restamper(cls: type):
    """``(e, mission_id, source, seq) -> a copy of e with them``, written out for ``cls``:
    each slot set from ``e``'s attribute (no ``__init__``, no loop), as the class's twin
    (`fastinit.twin`: one STORE_ATTR a slot) or, without one, through its descriptor."""
    tw = _twin(cls)
    scope, body = {"_new": object.__new__, "_cls": cls, "_twin": tw}, []
    for i, f in enumerate(fields(cls)):
        scope[f"_s{i}"] = _slot(cls, f.name).__set__
        value = f.name if f.name in ("mission_id", "source", "seq") else f"e.{f.name}"
        body.append(f"    o.{f.name} = {value}" if tw is not None else f"    _s{i}(o, {value})")
    if tw is not None:
        body.append("    o.__class__ = _cls")
    src = (f"def restamp(e, mission_id, source, seq):\n    o = _new({'_twin' if tw is not None else '_cls'})\n"
           + "\n".join(body) + "\n    return o\n")
    exec(compile(src, f"<{cls.__name__} restamp>", "exec"), scope)
    return scope["restamp"]


def _stamped(e: Event, mission_id: str, source: str, seq: int) -> Event:
    """``dataclasses.replace(e, mission_id=..., source=..., seq=...)`` without running
    ``__init__`` again (the events have no ``__post_init__`` and every field is an init
    field): a third of the cost, on every publisher's put."""
    cls = type(e)
    restamp = _RESTAMPERS.get(cls)
    if restamp is None:
        restamp = _RESTAMPERS[cls] = _restamper(cls)
    return restamp(e, mission_id, source, seq)
