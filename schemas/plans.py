"""Mission plans: which interaction ids and detection sources a mission announced.

A mission driver publishes a `Plan` before its first Detection (``imrisk/<m>/plan/<src>``).
`Plans` is what a consumer knows of them; `Intake` asks it about every event that
belongs to one interaction (detection, prediction, outcome, trajectory):

- a mission with a plan: an event whose ``interaction_id`` is above the plan's
  ``interactions``, a Detection from a source the plan does not name, or an Outcome or
  Trajectory whose source starts with none of the plan's ``outcome_sources``, is
  **unannounced** — the intake holds it (bounded), then dead-letters it with reason
  ``unannounced``;
- a mission without a plan: everything passes, as before plans existed (``imrisk eval``,
  ROS ingest, third-party clients) — unless ``require_plan`` is set (the embedded
  ``imrisk mission run``, whose driver always announces): then its events are held until
  its plan comes, and dead-lettered ``unannounced`` if none comes in time.

**One plan per mission, from the driver** (issue #18). A plan is trusted only from a
source of the mission driver's identity: ``mission`` or ``mission-<anything>``
(`PLAN_SOURCES`; the driver publishes as ``mission-<6 hex>``, and under the ACL only
the ``mission`` user may put plans). The first trusted plan of a mission is its plan; the
same plan again (a resumed driver re-announcing) changes nothing; a plan that differs, or
one from another source, is a ``conflict`` (`check`: the intake dead-letters it with an
Alert) and changes nothing, so nobody can widen a mission's bounds after the fact.
Pure code: no zenoh, no clock.
"""

from __future__ import annotations

import threading
from typing import Callable

from .errors import SchemaError
from .events import Event, Plan

__all__ = ["Plans", "INTERACTION_KINDS", "UNANNOUNCED", "PLAN_SOURCES"]

#: The identities whose plans are trusted: a source ``U`` or ``U-<anything>`` for U listed.
PLAN_SOURCES = ("mission",)

#: Kinds whose events are about one interaction, and so must be within the plan.
INTERACTION_KINDS = frozenset({"detection", "prediction", "outcome", "trajectory"})
UNANNOUNCED = "unannounced"


class Plans:
    """The announced plan per mission (at most ``max_missions``, oldest forgotten).

    ``listeners`` are called with the mission id when its plan is learned (an `Intake`
    then releases what it held for that mission waiting for it).
    """

    def __init__(self, *, require_plan: bool = False, max_missions: int = 10_000,
                 plan_sources: tuple[str, ...] = PLAN_SOURCES):
        self.require_plan = require_plan
        self.plan_sources = tuple(plan_sources)
        self.max_missions = max_missions
        # mission -> (interactions, detection sources, outcome source prefixes); None: any source
        self._plans: dict[str, tuple[int, frozenset[str] | None, frozenset[str] | None]] = {}
        self._lock = threading.Lock()
        self.listeners: list[Callable[[str], None]] = []
        # (kind, mission, source) -> (the plan it was judged against, its judge): a mission's
        # plan never changes once learned, so a stream's judge is made once, not per payload
        self._judges: dict[tuple[str, str, str], tuple[tuple, Callable[[int], str | None]]] = {}

    def check(self, plan: Plan) -> SchemaError | None:
        """None if `plan` may be learned (trusted, and the mission's first or the same again),
        else the ``conflict`` it is."""
        if not any(plan.source == u or plan.source.startswith(u + "-") for u in self.plan_sources):
            return SchemaError(f"plans are trusted only from {', '.join(u + '[-*]' for u in self.plan_sources)} "
                               "(the mission driver)", reason="conflict", field="source", value=plan.source)
        with self._lock:
            old = self._plans.get(plan.mission_id)
        if old is not None and old != _bounds(plan):
            n, srcs, _ = old
            return SchemaError(f"mission {plan.mission_id} already has a plan (interactions 1..{n}, detections from "
                               f"{', '.join(sorted(srcs)) if srcs else 'any source'}): a second, different one changes "
                               "nothing", reason="conflict", field="interactions", value=plan.interactions)
        return None

    def add(self, plan: Plan) -> bool:
        """Learn `plan` if `check` allows it; True if it is new (listeners are told: an
        intake releases what it held for that mission)."""
        if self.check(plan) is not None:
            return False
        with self._lock:
            if plan.mission_id in self._plans:
                return False
            self._plans[plan.mission_id] = _bounds(plan)
            while len(self._plans) > self.max_missions:
                self._plans.pop(next(iter(self._plans)))
        for f in list(self.listeners):
            f(plan.mission_id)
        return True

    def get(self, mission_id: str) -> tuple[int, frozenset[str] | None] | None:
        """(interactions, detection sources or None for any) announced for `mission_id`, or None."""
        with self._lock:
            p = self._plans.get(mission_id)
        return None if p is None else p[:2]

    def outcome_prefixes(self, mission_id: str) -> frozenset[str] | None:
        """The outcome source prefixes announced for `mission_id` (None: any, or no plan)."""
        with self._lock:
            p = self._plans.get(mission_id)
        return None if p is None else p[2]

    def __len__(self) -> int:
        return len(self._plans)

    def unannounced(self, ev: Event) -> str | None:
        """None if `ev` is within its mission's plan (or needs none), else why it is not."""
        judge = self.judge(ev.KIND, ev.mission_id, ev.source)
        return None if judge is None else judge(ev.interaction_id)

    def judge(self, kind: str, mission_id: str, source: str) -> Callable[[int], str | None] | None:
        """`unannounced` for the events of one payload (one kind, mission and source, as its
        key says): None if none of them can be unannounced, else ``interaction_id -> why``
        (None: announced). The plan is read once for the payload."""
        if kind not in INTERACTION_KINDS:
            return None
        p = self._plans.get(mission_id)  # one dict read (atomic); `add` changes the dict under the lock
        if p is None:
            if not self.require_plan:
                return None
            no_plan = f"mission {mission_id} announced no plan yet"
            return lambda iid: no_plan
        stream = (kind, mission_id, source)
        made = self._judges.get(stream)
        if made is not None and made[0] is p:  # judged against this very plan before
            return made[1]
        judge = self._judge(kind, source, p)
        if len(self._judges) >= 4 * self.max_missions:  # bounded: made again when next asked
            self._judges.clear()
        self._judges[stream] = (p, judge)
        return judge

    @staticmethod
    def _judge(kind: str, source: str, p: tuple) -> Callable[[int], str | None]:
        n, srcs, prefixes = p
        why = None
        if kind == "detection" and srcs is not None and source not in srcs:
            why = f"source {source} is not one the mission announced ({', '.join(sorted(srcs))})"
        elif kind in ("outcome", "trajectory") and prefixes is not None and not any(source.startswith(x) for x in prefixes):
            why = (f"source {source} starts with none of the outcome sources the mission announced "
                   f"({', '.join(sorted(prefixes))})")
        return lambda iid: f"interaction {iid} is beyond the {n} the mission announced" if iid > n else why


def _bounds(plan: Plan) -> tuple[int, frozenset[str] | None, frozenset[str] | None]:
    return plan.interactions, plan.sources or None, plan.outcome_prefixes or None
