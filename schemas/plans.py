"""Mission plans: which interaction ids and detection sources a mission announced.

A mission driver publishes a `Plan` before its first Detection (``imrisk/<m>/plan/<src>``).
`Plans` is what a consumer knows of them; `Intake` asks it about every event that
belongs to one interaction (detection, prediction, outcome, trajectory):

- a mission with a plan: an event whose ``interaction_id`` is above the plan's
  ``interactions``, or a Detection from a source the plan does not name, is
  **unannounced** — the intake holds it (bounded) in case a wider plan arrives, then
  dead-letters it with reason ``unannounced``;
- a mission without a plan: everything passes, as before plans existed (``imrisk eval``,
  ROS ingest, third-party clients) — unless ``require_plan`` is set (the embedded
  ``imrisk mission run``, whose driver always announces): then its events are held until
  its plan comes, and dead-lettered ``unannounced`` if none comes in time.

Several plans of one mission combine: the largest ``interactions`` and the union of the
sources (any plan naming no source: any source). Pure code: no zenoh, no clock.
"""

from __future__ import annotations

import threading
from typing import Callable

from .events import Detection, Event, Plan

__all__ = ["Plans", "INTERACTION_KINDS", "UNANNOUNCED"]

#: Kinds whose events are about one interaction, and so must be within the plan.
INTERACTION_KINDS = frozenset({"detection", "prediction", "outcome", "trajectory"})
UNANNOUNCED = "unannounced"


class Plans:
    """The announced plan per mission (at most ``max_missions``, oldest forgotten).

    ``listeners`` are called with the mission id after a plan widened what it announces
    (an `Intake` then releases what it held for that mission).
    """

    def __init__(self, *, require_plan: bool = False, max_missions: int = 10_000):
        self.require_plan = require_plan
        self.max_missions = max_missions
        self._plans: dict[str, tuple[int, frozenset[str] | None]] = {}  # None: any source
        self._lock = threading.Lock()
        self.listeners: list[Callable[[str], None]] = []

    def add(self, plan: Plan) -> bool:
        """Learn `plan`; True if it announced more than was known (listeners are told)."""
        srcs = plan.sources or None
        with self._lock:
            old = self._plans.get(plan.mission_id)
            if old is None:
                new = (plan.interactions, srcs)
            else:
                n, have = old
                new = (max(n, plan.interactions), None if have is None or srcs is None else have | srcs)
            if new == old:
                return False
            self._plans.pop(plan.mission_id, None)
            self._plans[plan.mission_id] = new
            while len(self._plans) > self.max_missions:
                self._plans.pop(next(iter(self._plans)))
        for f in list(self.listeners):
            f(plan.mission_id)
        return True

    def get(self, mission_id: str) -> tuple[int, frozenset[str] | None] | None:
        """(interactions, sources or None for any) announced for `mission_id`, or None."""
        with self._lock:
            return self._plans.get(mission_id)

    def __len__(self) -> int:
        return len(self._plans)

    def unannounced(self, ev: Event) -> str | None:
        """None if `ev` is within its mission's plan (or needs none), else why it is not."""
        if ev.KIND not in INTERACTION_KINDS:
            return None
        p = self.get(ev.mission_id)
        if p is None:
            return f"mission {ev.mission_id} announced no plan yet" if self.require_plan else None
        n, srcs = p
        if ev.interaction_id > n:
            return f"interaction {ev.interaction_id} is beyond the {n} the mission announced"
        if isinstance(ev, Detection) and srcs is not None and ev.source not in srcs:
            return f"source {ev.source} is not one the mission announced ({', '.join(sorted(srcs))})"
        return None
