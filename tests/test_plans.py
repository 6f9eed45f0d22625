"""Announced interactions at the intake (issue #18, item 5; pure: no zenoh, no files).

A mission's `Plan` bounds what belongs to it: events of interactions above its count, or
Detections from sources it does not name, are held (bounded), then dead-lettered
``unannounced`` with an Alert; a wider plan releases them; a mission without a plan is
judged as before plans existed.
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from imrisk.schemas import SchemaError, decode_one, encode
from imrisk.schemas.codec import arrow_schema
from imrisk.schemas.events import Plan
from imrisk.schemas.intake import Intake
from imrisk.schemas.plans import Plans
from imrisk.schemas.testing import example_events

M = "m-test"


def _det(iid, source="perception-1", seq=None):
    return replace(example_events(M)["detection"], source=source, seq=iid if seq is None else seq, interaction_id=iid)


def _plan(n=40, sources="perception-1", seq=1):
    return Plan(mission_id=M, source="mission-1", seq=seq, interactions=n, detection_sources=sources)


def _key(ev):
    return f"imrisk/{ev.mission_id}/{ev.KIND}/{ev.source}"


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _intake(**kw):
    got, dls, alerts = [], [], []
    clock = Clock()
    it = Intake(lambda ev, key: got.append(ev), component="rec", on_reject=dls.append, on_alert=alerts.append,
                clock=clock, **kw)
    return it, got, dls, alerts, clock


def _feed(it, ev):
    return it.feed(encode(ev), _key(ev))


def test_a_plan_round_trips_and_is_a_version_2_kind_only():
    p = _plan(sources="cam-1,cam-2")
    back = decode_one(encode(p))
    assert back == p and back.sources == {"cam-1", "cam-2"}
    with pytest.raises(SchemaError) as e:
        arrow_schema("plan", 1)
    assert e.value.reason == "unknown_version"
    with pytest.raises(SchemaError) as e:
        encode(replace(p, detection_sources="cam-1,bad/src"))
    assert e.value.reason == "bad_key" and e.value.field == "detection_sources"
    assert decode_one(encode(replace(p, detection_sources=",".join(f"cam-{i}" for i in range(64))))).sources
    with pytest.raises(SchemaError) as e:  # at most 64 sources
        encode(replace(p, detection_sources=",".join(f"cam-{i}" for i in range(65))))
    assert e.value.reason == "bad_key"


def test_without_a_plan_everything_passes_as_before():
    it, got, dls, _, _ = _intake()
    for i in (1, 500, 10**6):
        _feed(it, _det(i, source="cam-9", seq=i))
    assert [e.interaction_id for e in got] == [1, 500, 10**6] and dls == [] and it.held == 0


def test_ids_beyond_the_plan_and_unknown_sources_are_held_then_dead_lettered_unannounced():
    it, got, dls, alerts, clock = _intake()
    _feed(it, _plan(40))
    _feed(it, _det(1))
    far = _det(41)
    _feed(it, far)                                 # beyond the 40 announced
    _feed(it, _det(2, source="cam-2", seq=1))      # a source the plan does not name
    assert [e.KIND for e in got] == ["plan", "detection"] and it.held == 2 and dls == []
    clock.t = it.hold_unannounced_s
    assert it.expire_held() == 2 and it.held == 0
    assert [(d.reason, d.field_name) for d in dls] == [("unannounced", "interaction_id"), ("unannounced", "source")]
    assert dls[0].payload_bytes > 0 and len(dls[0].payload) <= 256
    assert [a.alert_kind for a in alerts] == ["unannounced"] and "2 unannounced so far" in alerts[0].message
    assert it.counters["rejects.unannounced"] == 2
    # the unannounced cam-2 detection claimed nothing: the real one for interaction 2 is accepted
    _feed(it, _det(2))
    assert [e.interaction_id for e in got if e.KIND == "detection"] == [1, 2]
    # their seqs count as seen: a copy (from a cache) is a duplicate, not held again
    _feed(it, far)
    assert it.held == 0 and it.counters["duplicates"] == 1


def test_a_wider_plan_releases_what_it_now_announces():
    it, got, dls, _, _ = _intake()
    _feed(it, _plan(40))
    _feed(it, _det(41))
    _feed(it, _det(90))
    _feed(it, _plan(60, seq=2))
    assert [e.interaction_id for e in got if e.KIND == "detection"] == [41] and it.held == 1
    _feed(it, _plan(40, sources="perception-1,cam-2", seq=3))  # union of sources, the larger count stays
    assert it.plans.get(M) == (60, frozenset({"perception-1", "cam-2"}))
    assert dls == [] and it.counters["unannounced.released"] == 1


def test_require_plan_holds_a_missions_events_until_its_plan_comes():
    it, got, dls, _, clock = _intake(plans=Plans(require_plan=True))
    _feed(it, _det(1))
    _feed(it, _det(2))
    assert got == [] and it.held == 2
    _feed(it, _plan(40))
    assert [e.interaction_id for e in got if e.KIND == "detection"] == [1, 2] and dls == []
    _feed(it, replace(example_events("m-other")["detection"], source="p", seq=1))
    clock.t = 100.0
    it.expire_held()
    assert [d.reason for d in dls] == ["unannounced"] and "announced no plan" in dls[0].message


def test_the_hold_is_bounded_in_events_and_alerts_once_per_mission():
    from imrisk.schemas.intake import Admission
    frozen = Clock()
    it, got, dls, alerts, _ = _intake(max_held=50, admission=Admission(dead_letter_burst=20, clock=frozen))
    _feed(it, _plan(40))
    for i in range(41, 41 + 300):
        _feed(it, _det(i))
    assert it.held == it.held_peak == 50 and it.counters["unannounced.evicted"] == 250
    assert it.counters["rejects.unannounced"] == 250
    assert len(alerts) == 1  # one per mission per alert_every_s, whatever the number of streams
    assert len(dls) == 20    # dead letters within the source's budget; the rest are counted
    assert it.counters["dead_letters_suppressed"] == 230
    assert len([e for e in got if e.KIND == "detection"]) == 0


def test_plans_shared_by_two_intakes_release_in_both():
    plans = Plans()
    a, got_a, *_ = _intake(plans=plans)
    b, got_b, *_ = _intake(plans=plans)
    plans.add(_plan(10))
    _feed(a, _det(11))
    oc = replace(example_events(M, 11)["outcome"], source="sim-1", seq=1)
    _feed(b, oc)
    assert a.held == b.held == 1
    plans.add(_plan(20, seq=2))
    assert [e.interaction_id for e in got_a] == [11] and [e.interaction_id for e in got_b] == [11]
