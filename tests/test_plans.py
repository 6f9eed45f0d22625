"""Announced interactions at the intake (issue #18, item 5; pure: no zenoh, no files).

A mission's `Plan` bounds what belongs to it: events of interactions above its count, or
Detections from sources it does not name, are held (bounded), then dead-lettered
``unannounced`` with an Alert; the plan releases what was held before it came; a second,
different plan (or one not from the driver) is a ``conflict``; a mission without a plan
is judged as before plans existed.
"""

from __future__ import annotations

import time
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


def test_a_second_different_plan_is_a_conflict_and_widens_nothing():
    it, got, dls, alerts, clock = _intake()
    _feed(it, _plan(40))
    _feed(it, _det(41))
    _feed(it, _plan(40, seq=2))  # the same plan again (a resumed driver): nothing changes, nothing rejected
    assert dls == [] and it.held == 1
    _feed(it, _plan(10**6, sources="", seq=3))  # wider: every id, any source
    assert it.plans.get(M) == (40, frozenset({"perception-1"})) and it.held == 1
    assert [d.reason for d in dls] == ["conflict"] and dls[0].field_name == "interactions"
    assert dls[0].value == repr(10**6) and "already has a plan" in dls[0].message
    assert [a.alert_kind for a in alerts] == ["conflict"] and it.counters["conflicts"] == 1
    clock.t = 100.0
    it.expire_held()  # interaction 41 stays unannounced
    assert [d.reason for d in dls] == ["conflict", "unannounced"]
    assert [e.KIND for e in got] == ["plan", "plan"]  # the first and its repeat; never the conflicting one


def test_a_plan_from_a_source_that_is_not_the_drivers_is_a_conflict():
    it, got, dls, _, _ = _intake(plans=Plans(require_plan=True))
    forged = replace(_plan(10**6, sources=""), source="cam-2")
    _feed(it, forged)
    assert it.plans.get(M) is None and [d.reason for d in dls] == ["conflict"]
    assert dls[0].field_name == "source" and dls[0].value == repr("cam-2") and "mission[-*]" in dls[0].message
    _feed(it, _det(1))
    assert it.held == 1  # still waiting for the driver's plan
    _feed(it, replace(_plan(40), source="mission"))  # the driver's identity itself
    assert it.plans.get(M) == (40, frozenset({"perception-1"})) and it.held == 0
    assert Plans(plan_sources=("driver",)).check(_plan()).reason == "conflict"  # another driver identity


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


def test_outcomes_from_sources_the_plan_does_not_name_are_unannounced():
    it, got, dls, alerts, clock = _intake()
    _feed(it, replace(_plan(40), outcome_sources="m-test-sim"))
    ours = replace(example_events(M, 3)["outcome"], source="m-test-sim1-a1b2c3", seq=1)
    forged = replace(example_events(M, 3)["outcome"], source="cam-2", seq=1)
    tr = replace(example_events(M, 4)["trajectory"], source="cam-2", seq=1)
    for ev in (ours, forged, tr):
        _feed(it, ev)
    assert [e.source for e in got if e.KIND == "outcome"] == ["m-test-sim1-a1b2c3"] and it.held == 2
    clock.t = 100.0
    it.expire_held()
    assert [(d.reason, d.field_name) for d in dls] == [("unannounced", "source")] * 2
    assert "none of the outcome sources the mission announced (m-test-sim)" in dls[0].message
    # a plan naming none (the default, and every plan written before the field) lets any worker through
    it2, got2, *_ = _intake()
    _feed(it2, _plan(40))
    _feed(it2, forged)
    assert [e.source for e in got2 if e.KIND == "outcome"] == ["cam-2"]


def test_a_plan_written_before_outcome_sources_reads_them_as_any():
    import pyarrow as pa
    from imrisk.schemas.codec import from_table
    assert decode_one(encode(replace(_plan(40), outcome_sources="m-test-sim"))).outcome_prefixes == {"m-test-sim"}
    full = arrow_schema("plan")
    assert full.names[-1] == "outcome_sources"
    older = pa.schema(list(full)[:-1], metadata=full.metadata)  # a v2 plan from before the column
    row = {"source": "mission-1", "seq": 1, "mission_id": M, "interaction_id": 0, "t_ns": 1, "schema_version": 2,
           "interactions": 40, "detection_sources": "perception-1"}
    table = pa.Table.from_pylist([row], schema=older)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, older) as w:
        w.write_table(table)
    for back in (decode_one(sink.getvalue().to_pybytes()), from_table(table, "plan")[0]):  # wire, store
        assert back.outcome_sources is None and back.outcome_prefixes == frozenset() and back.interactions == 40


def test_a_streams_judge_is_made_once_per_plan_and_follows_a_forgotten_mission():
    plans = Plans(max_missions=1)
    assert plans.add(_plan(n=40))
    j = plans.judge("detection", M, "perception-1")
    assert plans.judge("detection", M, "perception-1") is j  # one per stream, not per payload
    assert j(40) is None and "beyond the 40" in j(41)
    assert "not one the mission announced" in plans.judge("detection", M, "rogue")(1)
    assert plans.add(Plan(mission_id="m-other", source="mission-1", seq=1, interactions=5))  # M forgotten
    assert plans.judge("detection", M, "perception-1") is None  # no plan: judged as before plans
    assert plans.add(_plan(n=7))  # announced again, other bounds: judged against those
    assert "beyond the 7" in plans.judge("detection", M, "perception-1")(8)


def test_plans_shared_by_two_intakes_release_in_both():
    plans = Plans(require_plan=True)
    a, got_a, *_ = _intake(plans=plans)
    b, got_b, *_ = _intake(plans=plans)
    _feed(a, _det(11))
    oc = replace(example_events(M, 11)["outcome"], source="sim-1", seq=1)
    _feed(b, oc)
    assert a.held == b.held == 1
    plans.add(_plan(20))
    assert [e.interaction_id for e in got_a] == [11] and [e.interaction_id for e in got_b] == [11]


@pytest.mark.integration
def test_a_standalone_recorder_with_require_plan_holds_a_mission_until_its_plan(tmp_path, endpoint):
    """`imrisk recorder --require-plan` (a real process): a detection of a mission with no
    plan yet is held (its health says so, its history is "empty, ended"); the driver's plan
    releases it into the store."""
    import json
    import subprocess
    import sys

    from imrisk.schemas.testing import wait_until
    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.schemas.transport.history import fetch_history

    proc = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "recorder", "--store", str(tmp_path / "s"),
                             "--require-plan", "--listen", endpoint, "--mode", "peer"],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert json.loads(proc.stdout.readline())["event"] == "ready"
        with Bus.open(BusConfig(connect=(endpoint,)), component="t-client") as bus:
            health = []
            bus.session.declare_subscriber("imrisk/@health/recorder",
                                           lambda s: health.append(json.loads(s.payload.to_bytes())["counters"]))
            pub = bus.publisher(M, "detection", "perception-1")
            assert wait_until(lambda: pub._pub.matching_status.matching, 20)
            pub.put(_det(1))
            assert wait_until(lambda: health and health[-1].get("unannounced_held") == 1, 30)
            assert fetch_history(bus, M, "detection", timeout_s=5) == []  # held, not stored
            bus.publisher(M, "plan", "mission-abc123").put(_plan(40))  # the driver's source: trusted
            assert wait_until(lambda: len(fetch_history(bus, M, "detection", timeout_s=5)) == 1, 30)
            assert health[-1].get("intake.rejects.unannounced", 0) == 0
    finally:
        proc.terminate()
        assert proc.wait(timeout=30) == 0


@pytest.mark.integration
def test_forged_outcomes_of_a_mission_that_names_its_workers_are_never_stored(tmp_path, endpoint):
    """`imrisk mission run --workers 1` announces its worker's source prefix: Outcomes for
    its interactions from any other source (published during the mission, valid in every
    field) are dead-lettered ``unannounced`` by its recorder and predictor; every stored
    outcome is its worker's."""
    import json
    import subprocess
    import sys

    from imrisk.schemas import BusError
    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.storage import connect, query

    m, n = "m-forged", 8
    proc = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--store", str(tmp_path / "s"),
                             "--interactions", str(n), "--workers", "1", "--mission-id", m, "--listen", endpoint,
                             "--json", "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    forged = [replace(example_events(m, i)["outcome"], success=False, failure_mode="dropped") for i in range(1, n + 1)]
    bus = None
    for _ in range(120):  # the mission's router comes up
        try:
            bus = Bus.open(BusConfig(mode="client", connect=(endpoint,)), component="attacker", require_link=True)
            break
        except BusError:
            time.sleep(0.25)
    assert bus is not None, "the mission's router never came up"
    with bus:
        pub = bus.publisher(m, "outcome", "attack-1")
        for _ in range(200):
            if pub._pub.matching_status.matching:
                break
            time.sleep(0.05)
        pub.put(forged)  # cached too: recovery finds them if the live put raced the subscriptions
        out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["interactions"] == n
    assert summary["unannounced"] == {"recorder": n, "predictor": n}
    rows = query(connect(tmp_path / "s"), "SELECT source, count(*) AS k FROM outcomes GROUP BY source").to_pylist()
    assert len(rows) == 1 and rows[0]["source"].startswith(f"{m}-sim1-") and rows[0]["k"] == n
    dls = query(connect(tmp_path / "s"), "SELECT count(*) AS k FROM deadletters WHERE reason = 'unannounced' "
                                          "AND key_expr = 'imrisk/m-forged/outcome/attack-1'").to_pylist()
    assert dls == [{"k": n}]
