"""The predictor's pure core: a fold over Detection and Outcome events.

No zenoh, no files: `PredictorCore` takes events and returns the events to publish
(Predictions, Alerts, Metrics). The bus shell is `consumers/services/predictor_service.py`.

Semantics (docs/architecture.md):

- **One model per (object, task, configuration)** = `Detection.model_key` (paper 5.4).
- **The published probability** (``p_success``/``p_failure``) is the online aggregate
  of the model key's calibrated experts (:mod:`imrisk.consumers.core.aggregate`); the
  paper's GNB is published beside it as ``p_success_gnb``. Decisions, ranks and
  ``expected_cost`` act on the published probability.
- **Predict before learn.** An interaction is always predicted before its outcome is
  learned.
- **prequential** (the paper's protocol): interactions of a mission are learned strictly
  in mission order (interaction_id 1, 2, …), and interaction *i* is predicted exactly
  when the outcomes of 1 … i−1 are learned — its detection is held until then, however
  many tasks run at once and in whatever order their outcomes arrive. The model a
  prediction sees is therefore a function of the mission's events only, so a rebuild
  from the log reproduces every published probability bit for bit.
- **live**: a detection is predicted at once with whatever is learned; outcomes are
  learned in arrival order; an interaction that never gets an outcome blocks nothing.
- **Exactly once.** Each (mission, interaction) is learned at most once; repeated or
  replayed outcomes are ignored (counted). An outcome with ``failure_mode="aborted"``
  (task not executed) is never learned but does not block the mission order.
- **OOD.** A detection the model flags (either test of :mod:`imrisk.consumers.core.model`:
  evidence or precision) is recommended "re-observe"; the Prediction's ``reason`` ends
  with the model's words for the test that fired, and an ``ood`` Alert (value =
  ``ood_score``, message naming the test) is published with it (not when replaying).
- **No silent holds** (prequential). Time enters only as `on_tick(now_ns)` (the shell
  calls it; the core reads no clock). A detection still held ``hold_alert_s`` after the
  first tick that saw it held raises one ``held`` Alert per blocking interaction
  (``value`` = the interaction whose outcome it waits for, named in the message);
  `holds()` lists what is held and why. With ``hold_timeout_s``, a detection held that
  long is predicted with what is learned by then: every earlier interaction still
  without an outcome is *given up*, and each run of them is a ``hold_timeout`` Alert
  (``interaction_id`` = the first of the run, ``value`` = its last; one Alert per run,
  so an id gap costs one Alert, not one per missing id). A given-up interaction is never
  learned, even if its outcome arrives later (counted ``late_outcomes``), so the model a
  prediction sees stays a function of the log: folding those Alerts back
  (`on_event`, before the outcomes) reproduces every prediction. Limit: a detection
  that arrives after its own interaction was given up (it had no detection then) is
  predicted at once with what is learned at that moment (``late_detections``); only its
  logged Prediction, which a rebuild folds first, says which model that was.
- Rebuild: feed the history (predictions, twins, detections, hold_timeout alerts, outcomes)
  with ``replaying=True``: the state comes back, predictions already published are not
  repeated, and metrics/alerts of the past are not re-published.
- **Physics twin** (``twin=True``, ``imrisk predictor --twin``; off by default). Each
  model key gains the ``twin`` expert (:class:`~imrisk.consumers.core.experts.TwinExpert`).
  A detection is predicted only once its ``Twin`` event (K simulations run by a sim worker
  before the task, asked by ``mission run --twin K``) is folded, in both protocols, so
  the prediction is a function of the log: the twin's counts are events in the store,
  never recomputed, and a rebuild folds them before the detections. A Twin with status
  ``unavailable`` (the simulator does not know the task) releases the detection without
  a twin probability. With the twin the published probability exists from interaction 1
  (status ``ok`` with ``model_version`` 0: the twin needs no outcome). A twin is learned
  into its expert with its interaction's outcome (mission order). A missing twin holds
  like a missing outcome (``held`` Alert naming it; ``hold_timeout_s`` gives it up).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Mapping

from imrisk.schemas.vocabulary import PROTOCOLS
from imrisk.schemas import Alert, Detection, Event, Metrics, Outcome, Prediction, Twin
from imrisk.schemas.events import TWIN_EXPERT
from imrisk.schemas.fastinit import written_out_init

from imrisk.consumers.core.aggregate import AGGREGATIONS, Ensemble, EnsembleView
from imrisk.consumers.core.decision import CostPolicy
from imrisk.consumers.core.idranges import IdRanges
from imrisk.consumers.core.metrics import METRICS_WINDOW, PrequentialMetrics
from imrisk.consumers.core.model import Assessment, RiskModel, as_features
from imrisk.consumers.core.ood import ConformalPrecision
from imrisk.consumers.core.quality import DriftMonitor

__all__ = ["PredictorCore", "MissionState", "ModelState", "DEFAULT_POLICY", "PROTOCOLS", "HELD", "HOLD_TIMEOUT"]

_EMPTY: dict[int, "ModelState"] = {}
DEFAULT_POLICY = CostPolicy(consequence_cost=100.0, proceed_below=0.3, abort_above=0.6)
HELD, HOLD_TIMEOUT = "held", "hold_timeout"  # Alert kinds of held detections


def _windowed() -> PrequentialMetrics:
    """A model's metrics: ECE and Table 2 over its last `METRICS_WINDOW` predictions."""
    return PrequentialMetrics(window=METRICS_WINDOW)


@dataclass
class ModelState:
    """Everything learned for one model key.

    ``model`` is the paper's GNB (and the OOD tests); ``ensemble`` holds it as expert
    ``gnb`` beside the other experts, their calibrators and the aggregator, and learns
    them all (``consumers/core/aggregate.py``). ``metrics``: of the published
    probability; ``metrics_gnb``: of the raw GNB (the paper's method);
    ``metrics_calibrated``: of the GNB after its calibrator. Their ECE and Table 2 are over
    the last ``METRICS_WINDOW`` predictions (the running scores over all).
    """

    model: RiskModel = field(default_factory=RiskModel)
    metrics: PrequentialMetrics = field(default_factory=_windowed)
    metrics_gnb: PrequentialMetrics = field(default_factory=_windowed)
    metrics_calibrated: PrequentialMetrics = field(default_factory=_windowed)
    drift: DriftMonitor = field(default_factory=DriftMonitor)
    missions: set[str] = field(default_factory=set)
    unpublished: int = 0
    ensemble: Ensemble | None = None
    conformal: ConformalPrecision | None = None
    # the view of the last prediction: (mission, interaction, model version, view, features), reused
    # by the learning step when nothing was learned in between (same numbers, half the cost)
    last_view: tuple | None = None

    def __post_init__(self) -> None:
        if self.ensemble is None:
            self.ensemble = Ensemble(self.model)
        if self.conformal is None:
            self.conformal = ConformalPrecision(min_n=self.model.ood_precision_min_n)


@dataclass
class MissionState:
    """Per interaction id: what was seen. The dicts (and ``learned``) hold the interactions
    under way; once one is done (predicted and learned, or aborted: `finish`) its id leaves
    them all for ``done``, ranges of ids (a few entries for a whole mission, not a few
    hundred bytes per interaction), which still counts as seen for exactly-once. So ask
    "seen?" through the helpers (`seen_detection`, …): ``iid in ms.detections`` is False
    for a done id. ``done_twins``: the done ids that had a twin when they were done."""

    detections: dict[int, Detection] = field(default_factory=dict)
    outcomes: dict[int, Outcome] = field(default_factory=dict)
    predicted: dict[int, Prediction] = field(default_factory=dict)
    learned: set[int] = field(default_factory=set)  # learned and not yet done
    learned_through: int = 0  # prequential: outcomes 1..learned_through are learned (or given up)
    held: dict[int, int | None] = field(default_factory=dict)  # held detection → first tick that saw it held
    given_up: list[tuple[int, int]] = field(default_factory=list)  # runs lo..hi whose outcomes are not waited for
    alerted: set[int] = field(default_factory=set)  # blocking interactions a `held` Alert named
    twins: dict[int, Twin] = field(default_factory=dict)  # the physics twin per interaction (twin=True)
    done: IdRanges = field(default_factory=IdRanges)
    done_twins: IdRanges = field(default_factory=IdRanges)

    def seen_detection(self, iid: int) -> bool:
        return iid in self.detections or iid in self.done

    def seen_outcome(self, iid: int) -> bool:
        return iid in self.outcomes or iid in self.done

    def is_predicted(self, iid: int) -> bool:
        return iid in self.predicted or iid in self.done

    def is_learned(self, iid: int) -> bool:
        return iid in self.learned or iid in self.done

    def seen_twin(self, iid: int) -> bool:
        return iid in self.twins or iid in self.done_twins

    def finish(self, iid: int) -> None:
        """Interaction `iid` is done: drop its events, keep its id (in ``done``)."""
        self.detections.pop(iid, None)
        self.outcomes.pop(iid, None)
        self.predicted.pop(iid, None)
        self.learned.discard(iid)
        self.done.add(iid)
        if self.twins.pop(iid, None) is not None:
            self.done_twins.add(iid)


class PredictorCore:
    """Fold Detections and Outcomes into models; return the events to publish.

    ``aggregation``: how each model key's experts become the published probability
    (:data:`~imrisk.consumers.core.aggregate.AGGREGATIONS`, default the Bayesian mixture).
    ``policies`` maps a model key or a task key to its `CostPolicy` (model key first);
    anything else gets ``default_policy``. ``metrics_every``: publish a model's Metrics
    after this many newly learned outcomes (and on `flush_metrics`).
    """

    def __init__(self, protocol: str = "prequential", *, policies: Mapping[str, CostPolicy] | None = None,
                 default_policy: CostPolicy = DEFAULT_POLICY, metrics_every: int = 100,
                 hold_alert_s: float | None = 10.0, hold_timeout_s: float | None = None, aggregation: str = "mixture",
                 twin: bool = False):
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol={protocol!r}: must be one of {PROTOCOLS}")
        for name, v in (("hold_alert_s", hold_alert_s), ("hold_timeout_s", hold_timeout_s)):
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}={v!r}: must be a finite number of seconds >= 0, or None")
        self.hold_alert_s, self.hold_timeout_s = hold_alert_s, hold_timeout_s
        if aggregation not in AGGREGATIONS:
            raise ValueError(f"aggregation={aggregation!r}: must be one of {AGGREGATIONS}")
        self.aggregation = aggregation
        self.twin = bool(twin)
        self.protocol = protocol
        self.policies = dict(policies or {})
        self.default_policy = default_policy
        self.metrics_every = metrics_every
        self.models: dict[str, ModelState] = {}
        self.missions: dict[str, MissionState] = {}
        self.counts = {"detections": 0, "outcomes": 0, "learned": 0, "predicted": 0, "duplicate_outcomes": 0,
                       "duplicate_detections": 0, "aborted": 0, "held": 0, "given_up": 0, "late_outcomes": 0,
                       "late_detections": 0, "twins": 0, "duplicate_twins": 0}

    # ------------------------------------------------------------------ inputs
    def on_event(self, ev: Event, *, replaying: bool = False) -> list[Event]:
        if isinstance(ev, Detection):
            return self.on_detection(ev, replaying=replaying)
        if isinstance(ev, Outcome):
            return self.on_outcome(ev, replaying=replaying)
        if isinstance(ev, Prediction):
            self.on_prediction_seen(ev)
        if isinstance(ev, Alert) and ev.alert_kind == HOLD_TIMEOUT:
            return self.on_given_up(ev, replaying=replaying)
        if isinstance(ev, Twin):
            return self.on_twin(ev, replaying=replaying)
        return []

    def on_twin(self, tw: Twin, *, replaying: bool = False) -> list[Event]:
        """A detection's physics twin (``twin=True``; ignored otherwise): the first per
        (mission, interaction) is kept (repeats counted ``duplicate_twins``), and the held
        detection it releases is predicted."""
        if not self.twin:
            return []
        ms = self._mission(tw.mission_id)
        iid = tw.interaction_id
        if not self._first(ms.twins, tw, "twins", ms.seen_twin(iid)):
            return []
        if self.protocol == "live":
            det = ms.detections.get(iid)
            return self._release_live(ms, det, replaying) if det is not None else []
        return self._advance(ms, replaying)

    def _release_live(self, ms: MissionState, det: Detection, replaying: bool) -> list[Event]:
        """Live protocol, a detection free to go (its twin, if one is wanted, is folded):
        predict it unless done, and learn its outcome if that has come."""
        iid = det.interaction_id
        out = self._predict(ms, det, replaying) if not ms.is_predicted(iid) else []
        if ms.seen_outcome(iid) and not ms.is_learned(iid):
            out += self._learn(ms, iid, replaying)
        return out

    def _first(self, seen: dict, ev: Event, counter: str, already: bool) -> bool:
        """Keep the first event per interaction in ``seen`` and count it (``counter``);
        a repeat (``already``: seen, maybe done and gone from ``seen``) is counted
        ``duplicate_<counter>`` and changes nothing. → kept."""
        if already:
            self.counts["duplicate_" + counter] += 1
            return False
        seen[ev.interaction_id] = ev
        self.counts[counter] += 1
        return True

    def _waits_for_twin(self, ms: MissionState, iid: int) -> bool:
        return self.twin and not ms.seen_twin(iid)

    def on_detection(self, det: Detection, *, replaying: bool = False) -> list[Event]:
        ms = self._mission(det.mission_id)
        iid = det.interaction_id
        if not self._first(ms.detections, det, "detections", ms.seen_detection(iid)):
            return []
        self._model_state(det.model_key).missions.add(det.mission_id)
        out: list[Event] = []
        if self.protocol == "live":
            if self._waits_for_twin(ms, iid):
                return out
            out += self._release_live(ms, det, replaying)
        elif iid <= ms.learned_through:  # its turn was given up before it came: predict it now
            self.counts["late_detections"] += 1
            out += self._predict(ms, det, replaying)
        else:
            out += self._advance(ms, replaying)
            if not ms.is_predicted(iid):  # (it may be done already)
                self.counts["held"] += 1
                ms.held[iid] = None
        return out

    def on_outcome(self, oc: Outcome, *, replaying: bool = False) -> list[Event]:
        ms = self._mission(oc.mission_id)
        iid = oc.interaction_id
        if not self._first(ms.outcomes, oc, "outcomes", ms.seen_outcome(iid)):
            return []
        if not ms.is_learned(iid) and _given_up(ms, iid) is not None:  # too late: later ones were predicted without it
            self.counts["late_outcomes"] += 1
            return []
        if self.protocol == "live":
            if ms.seen_detection(iid) and not ms.is_learned(iid) and not self._waits_for_twin(ms, iid):
                return self._learn(ms, iid, replaying)
            return []
        return self._advance(ms, replaying)

    def on_given_up(self, alert: Alert, *, replaying: bool = False) -> list[Event]:
        """A ``hold_timeout`` decision from the log: the outcomes of interactions
        ``alert.interaction_id`` … ``alert.value`` are not waited for (nor learned) any more."""
        ms = self._mission(alert.mission_id)
        lo = alert.interaction_id
        hi = int(alert.value) if alert.value is not None and alert.value >= lo else lo
        if (lo, hi) in ms.given_up or hi <= ms.learned_through:
            return []
        ms.given_up.append((lo, hi))
        self.counts["given_up"] += 1
        return self._advance(ms, replaying)

    def on_tick(self, now_ns: int) -> list[Event]:
        """Time passes (UTC ns, from the shell): alert on long holds, give up on outcomes
        that keep a detection held past ``hold_timeout_s``. Prequential only."""
        if self.protocol != "prequential":
            return []
        out: list[Event] = []
        for mission, ms in self.missions.items():
            if not ms.held:
                continue
            for iid, since in ms.held.items():
                if since is None:
                    ms.held[iid] = now_ns
            blocker = ms.learned_through + 1
            oldest = min(ms.held)
            age_s = (now_ns - ms.held[oldest]) / 1e9
            det = ms.detections[oldest]
            if (self.hold_alert_s is not None and age_s >= self.hold_alert_s and blocker not in ms.alerted):
                ms.alerted.add(blocker)
                what = "outcome" if ms.detections.get(blocker) is not None or ms.is_predicted(blocker) \
                    else "detection and outcome"
                if ms.detections.get(blocker) is not None and self._waits_for_twin(ms, blocker):
                    what = "physics twin"
                out.append(Alert(mission_id=mission, interaction_id=oldest, model_key=det.model_key,
                                 alert_kind=HELD, value=float(blocker),
                                 message=f"{len(ms.held)} detection(s) held (oldest: interaction {oldest}, "
                                         f"{age_s:.1f} s): waiting for the {what} of interaction {blocker}"))
            if self.hold_timeout_s is None:
                continue
            due = [i for i, t in ms.held.items() if (now_ns - t) / 1e9 >= self.hold_timeout_s]
            if not due:
                continue
            last = max(due)
            learnable = sorted(j for j in ms.outcomes if blocker < j < last and ms.detections.get(j) is not None)
            lo = blocker
            for stop in learnable + [last]:  # runs of blocker..last-1 without a learnable outcome
                if lo <= stop - 1:
                    hi = stop - 1
                    ms.given_up.append((lo, hi))
                    self.counts["given_up"] += 1
                    ids = f"interaction {lo}" if lo == hi else f"interactions {lo}-{hi}"
                    out.append(Alert(mission_id=mission, interaction_id=lo, model_key=det.model_key,
                                     alert_kind=HOLD_TIMEOUT, value=float(hi),
                                     message=f"gave up waiting for the outcome of {ids} after "
                                             f"{self.hold_timeout_s:g} s: later interactions are predicted without "
                                             f"it, and it is not learned if it comes"))
                lo = stop + 1
            out += self._advance(ms, False)
        return out

    def holds(self) -> list[dict]:
        """What is held right now: per mission, the held interactions, the one they wait
        for, and since when (the first tick that saw each held; None before any tick)."""
        out = []
        for mission, ms in sorted(self.missions.items()):
            if ms.held:
                blocker = ms.learned_through + 1
                out.append({"mission_id": mission, "waiting_for": blocker, "held": len(ms.held),
                            "interactions": sorted(ms.held)[:20], "oldest_since_ns": min(
                                (t for t in ms.held.values() if t is not None), default=None)})
        return out

    def on_prediction_seen(self, pred: Prediction) -> None:
        """A prediction already published (from history): never publish it again."""
        ms = self._mission(pred.mission_id)
        if pred.interaction_id not in ms.done:
            ms.predicted.setdefault(pred.interaction_id, pred)

    def _mission(self, mission_id: str) -> MissionState:
        ms = self.missions.get(mission_id)
        if ms is None:  # (not setdefault: that builds a MissionState per event)
            ms = self.missions[mission_id] = MissionState()
        return ms

    def _model_state(self, key: str) -> ModelState:
        st = self.models.get(key)
        if st is None:  # (not setdefault: a ModelState is not free to build)
            m = RiskModel()
            st = self.models[key] = ModelState(model=m, ensemble=Ensemble(m, aggregation=self.aggregation,
                                                                          twin=self.twin))
        return st

    # ------------------------------------------------------------------ queries
    def policy_for(self, det: Detection) -> CostPolicy:
        return self.policies.get(det.model_key) or self.policies.get(det.task_key) or self.default_policy

    def assess(self, det: Detection, *, protocol: str | None = None) -> Prediction:
        """The Prediction the current model gives `det`, changing no state."""
        return self._assess(det, protocol)[0]

    def _twin_counts(self, det: Detection) -> tuple[int, int] | None:
        """(k, K) of the detection's folded Twin; None without one, when it is unavailable,
        or when it names another model key."""
        if not self.twin:
            return None
        mission = self.missions.get(det.mission_id)
        tw = mission.twins.get(det.interaction_id) if mission is not None else None
        if tw is None or tw.status != "ok" or tw.n_sims < 1 or tw.model_key != det.model_key:
            return None
        return tw.n_success, tw.n_sims

    def _assess(self, det: Detection, protocol: str | None = None) -> tuple[Prediction, Assessment, EnsembleView, list]:
        ms = self.models.get(det.model_key)
        if ms is None:
            ms = _EMPTY.get(0) or _EMPTY.setdefault(0, ModelState())  # an untrained model: assess changes nothing
        xs = as_features(det.sigma)
        a = _with_conformal(ms.model.assess_xs(xs), ms.conformal, ms.model, xs)
        p_conf = a.ood_conformal_p
        a = a.assessment
        v = ms.ensemble.assess_xs(xs, a.p_success, self._twin_counts(det))
        p_twin = v.raw.get(TWIN_EXPERT)
        # the twin needs no outcome: with it the published probability exists from interaction 1
        ok = (a.status == "ok" or p_twin is not None) and v.p_success is not None
        p_s = v.p_success if ok else None
        p_f = (1.0 - p_s) if ok else None
        d = self.policy_for(det).decide(p_f, a.ood_flag)
        reason = {"untrained": "no outcome learned yet for this model: re-observe or decide without it",
                  "one_class": "only one outcome class learned so far: no discriminating evidence yet"
                  }.get(a.status if p_twin is None else "ok", d.reason)
        if a.ood_flag:  # which OOD test fired, in words (the model's text)
            reason = f"{reason}; {a.ood_reason}"
        pred = Prediction(
            mission_id=det.mission_id, interaction_id=det.interaction_id, detection_source=det.source,
            detection_seq=det.seq, model_key=det.model_key, model_version=a.model_version, status="ok" if ok else a.status,
            p_success=p_s, p_failure=p_f,
            p_success_calibrated=v.calibrated["gnb"] if a.status == "ok" else None,
            ood_score=a.ood_score if a.ood_score is None or math.isfinite(a.ood_score) else None,
            ood_flag=bool(a.ood_flag), expected_cost=d.expected_cost, recommendation=d.recommendation,
            reason=reason, protocol=protocol or self.protocol,
            p_success_gnb=a.p_success, p_success_gnb_log=v.raw["gnb_log"], p_success_lr=v.raw["lr"],
            p_success_lr_log=v.raw["lr_log"], p_success_base=v.raw["base"],
            weight_gnb=v.weights["gnb"] if ok else None, weight_gnb_log=v.weights["gnb_log"] if ok else None,
            weight_lr=v.weights["lr"] if ok else None, weight_lr_log=v.weights["lr_log"] if ok else None,
            weight_base=v.weights["base"] if ok else None, aggregation=ms.ensemble.aggregation,
            ood_conformal_p=p_conf, p_success_twin=p_twin,
            weight_twin=v.weights.get(TWIN_EXPERT) if ok and p_twin is not None else None,
            p_success_tol=v.raw["tol"], weight_tol=v.weights["tol"] if ok else None)
        return pred, a, v, xs

    def metrics_event(self, model_key: str, mission_id: str, *, final: bool = False) -> Metrics:
        st = self.models[model_key]
        m = st.metrics
        s = m.snapshot()
        n_after = m.n_predicted - 100
        g = st.metrics_gnb
        extra = {"bins": m.calibration_table() if n_after >= 10 else [], "ece_calibrated": st.metrics_calibrated.ece,
                 "brier_calibrated": st.metrics_calibrated.brier,
                 "gnb": {"accuracy": g.accuracy, "brier": g.brier, "log_loss": g.log_loss, "ece": g.ece,
                         "bins": g.calibration_table() if g.n_predicted - 100 >= 10 else []},
                 "precision_success": s["precision_success"], "recall_success": s["recall_success"],
                 "window": m.window}
        return Metrics(mission_id=mission_id, model_key=model_key, n_outcomes=s["n_outcomes"],
                       n_predicted=s["n_predicted"], accuracy=_finite(s["accuracy"]), brier=_finite(s["brier"]),
                       log_loss=_finite(s["log_loss"]), ece=_finite(s["ece"]), cm_ff=s["cm_ff"], cm_fs=s["cm_fs"],
                       cm_sf=s["cm_sf"], cm_ss=s["cm_ss"], calibration_json=json.dumps(_clean(extra), allow_nan=False),
                       final=final)

    def flush_metrics(self, *, final: bool = False) -> list[Event]:
        """Metrics for every model with unpublished learning (all models if final)."""
        out: list[Event] = []
        for key, st in self.models.items():
            if st.unpublished or (final and st.metrics.n_outcomes):
                for mission in sorted(st.missions):
                    out.append(self.metrics_event(key, mission, final=final))
                st.unpublished = 0
        return out

    def idle(self) -> bool:
        """True when no detection is held and every known outcome is learned or aborted."""
        for ms in self.missions.values():
            if any(not ms.is_predicted(i) for i in ms.detections):
                return False
            if any(not ms.is_learned(i) and _given_up(ms, i) is None and ms.seen_detection(i)
                   and ms.outcomes[i].failure_mode != "aborted" for i in ms.outcomes):
                return False
        return True

    # ------------------------------------------------------------------ fold steps
    def _advance(self, ms: MissionState, replaying: bool) -> list[Event]:
        """Prequential: predict/learn as far as mission order allows (past given-up runs)."""
        out: list[Event] = []
        while True:
            j = ms.learned_through + 1
            det = ms.detections.get(j)
            if det is not None and not ms.is_predicted(j):
                if not self._waits_for_twin(ms, j):
                    out += self._predict(ms, det, replaying)
                elif _given_up(ms, j) is None:
                    break  # held for its physics twin
            hi = _given_up(ms, j)
            if hi is not None:  # jump to the next interaction we know of inside the run (done ones
                # need no visit: a visit to one would change nothing)
                nxt = min((k for k in ms.detections if j < k <= hi), default=hi + 1)
                ms.learned_through = nxt - 1
                continue
            if det is None:
                break
            if not ms.seen_outcome(j):
                break
            out += self._learn(ms, j, replaying)
            ms.learned_through = j
        return out

    def _predict(self, ms: MissionState, det: Detection, replaying: bool) -> list[Event]:
        pred, a, v, xs = self._assess(det)
        st = self.models.get(det.model_key)
        if st is not None:
            st.last_view = (det.mission_id, det.interaction_id, st.model.version, v, xs)
        ms.predicted[det.interaction_id] = pred
        ms.held.pop(det.interaction_id, None)
        self.counts["predicted"] += 1
        out: list[Event] = [pred]
        if pred.ood_flag:
            score = "undefined" if pred.ood_score is None else f"{pred.ood_score:.2f}"
            out.append(Alert(mission_id=det.mission_id, interaction_id=det.interaction_id, model_key=det.model_key,
                             alert_kind="ood", value=pred.ood_score,
                             message=f"detection unlike anything learned (ood score {score}): {a.ood_reason}"))
        return out if not replaying else out[:1]

    def _learn(self, ms: MissionState, iid: int, replaying: bool) -> list[Event]:
        if ms.is_learned(iid):
            return []
        try:
            return self._learn_once(ms, iid, replaying)
        finally:
            if iid in ms.predicted:  # done with this interaction: keep its id, drop its events
                ms.finish(iid)

    def _learn_once(self, ms: MissionState, iid: int, replaying: bool) -> list[Event]:
        oc = ms.outcomes[iid]
        ms.learned.add(iid)
        if oc.failure_mode == "aborted":
            self.counts["aborted"] += 1
            return []
        det = ms.detections[iid]
        st = self._model_state(det.model_key)
        pred = ms.predicted.get(iid)
        mine = pred is not None and pred.model_key == det.model_key
        p = pred.p_success if mine else None
        st.metrics.update(p, oc.success)
        # a version-1 prediction (from history) has p_success = the GNB's
        p_gnb = (pred.p_success_gnb if pred.schema_version >= 2 else pred.p_success) if mine else None
        st.metrics_gnb.update(p_gnb, oc.success)
        st.metrics_calibrated.update(pred.p_success_calibrated if mine else None, oc.success)
        alert = st.drift.update(p, oc.success)
        lv = st.last_view
        if lv is not None and lv[:3] == (det.mission_id, iid, st.model.version):
            view, xs = lv[3], lv[4]  # the prediction's own view and validated features
        else:
            view, xs = None, as_features(det.sigma)
        st.conformal.learn(st.model.sigma_histogram, xs, oc.success)  # before the histogram holds xs
        st.ensemble.learn_xs(xs, oc.success, view, self._twin_counts(det))  # learns the GNB (st.model) too
        st.last_view = None
        st.unpublished += 1
        self.counts["learned"] += 1
        out: list[Event] = []
        if alert and not replaying:
            out.append(Alert(mission_id=det.mission_id, interaction_id=iid, model_key=det.model_key,
                             alert_kind="drift", message=str(alert.get("message", "drift")),
                             value=_finite(alert.get("value"))))
        if st.unpublished >= self.metrics_every and not replaying:
            out.append(self.metrics_event(det.model_key, det.mission_id))
            st.unpublished = 0
        return out


@written_out_init  # one a prediction
@dataclass(frozen=True, slots=True)
class _Conformed:
    assessment: Assessment
    ood_conformal_p: float | None


def _with_conformal(a: Assessment, conf: ConformalPrecision, model: RiskModel, xs: list[float]) -> _Conformed:
    """The model's assessment with its precision test replaced by the conformal one once
    that is ready (``consumers/core/ood.py``: no independence of the axes assumed); until
    then the model's own precision test stands. The evidence test is the model's."""
    p = conf.p_value(model.sigma_histogram, xs)
    if not conf.ready:
        return _Conformed(a, p)
    fired_ev = "evidence" in a.ood_tests
    fired_pr = conf.flag(p)
    if fired_pr == ("precision" in a.ood_tests):
        if not fired_pr:
            return _Conformed(a, p)
    tests: tuple[str, ...] = ()
    words = []
    if fired_ev:
        tests += ("evidence",)
        words.append(a.ood_reason.split("; precision test:")[0])
    if fired_pr:
        tests += ("precision",)
        words.append(f"precision test (conformal): sigma is below the learned values on every axis at once, beyond "
                     f"their own joint spread (conformal p={p:.2g} <= {conf.alpha:g}, no independence assumed); "
                     f"high precision can hide a biased pose (paper 5.4)")
    flag = bool(tests)
    return _Conformed(Assessment(a.status, a.model_version, a.p_success, a.p_failure, a.log_evidence, a.ood_score,
                                 flag, a.ood_evidence_score, a.ood_precision_p, tests, "; ".join(words)), p)


def _given_up(ms: MissionState, iid: int) -> int | None:
    """The end of the given-up run holding `iid`, or None."""
    for lo, hi in ms.given_up:
        if lo <= iid <= hi:
            return hi
    return None


def _finite(x) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def _clean(x):
    """JSON-safe: NaN/inf → None, recursively."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x
