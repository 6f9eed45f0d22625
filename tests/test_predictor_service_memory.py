"""The predictor service over the in-memory bus (no zenoh session): what it publishes is what
its pure core computes from the same events, a restart rebuilt from history publishes
nothing again and predicts the same, and the rank queryable orders alternatives.

The real-process versions of these promises are the integration tests (test_recovery,
test_predictor_crash, test_pipeline_faults); these run in the unit layer."""

from __future__ import annotations

from dataclasses import replace

import pytest

from imrisk.consumers.core.predictor import PredictorCore
from imrisk.consumers.services.predictor_service import PredictorService
from imrisk.schemas import SchemaError, decode, encode
from imrisk.schemas.memory_bus import MemoryBus
from imrisk.schemas.testing import example_events

from model_support import eq8_stream

M = "m-svc"
N = 60


def _events(n: int = N, seed: int = 11):
    ex = example_events(M)
    dets, outs = [], []
    for i, (sigma, y) in enumerate(eq8_stream(n, seed=seed), start=1):
        dets.append(replace(ex["detection"], interaction_id=i, sigma=tuple(float(s) for s in sigma)))
        outs.append(replace(ex["outcome"], interaction_id=i, success=bool(y),
                            failure_mode="none" if y else "missed_grasp"))
    return dets, outs


def _key(p):
    return (p.interaction_id, p.p_success, p.p_failure, p.model_version, p.status, p.recommendation)


def _run_mission(bus: MemoryBus, svc: PredictorService, dets, outs) -> list:
    got = []
    bus.subscribe(f"imrisk/{M}/prediction/*", lambda ev, key: got.append(ev))
    cam, sim = bus.publisher(M, "detection", "cam-1"), bus.publisher(M, "outcome", "sim-1")
    for d, o in zip(dets, outs):
        cam.put(d)
        sim.put(o)
    assert svc.wait_idle(timeout_s=120)
    return got


def test_the_service_publishes_exactly_what_its_core_computes():
    dets, outs = _events()
    core = PredictorCore("prequential")
    want = []
    for d, o in zip(dets, outs):
        for ev in core.on_event(d) + core.on_event(o):
            if ev.KIND == "prediction":
                want.append(_key(ev))
    with MemoryBus("predictor") as bus:
        svc = PredictorService(bus, mission_id=M, protocol="prequential").start()
        try:
            got = _run_mission(bus, svc, dets, outs)
        finally:
            svc.close()
    assert [_key(p) for p in got] == want
    assert sorted(p.interaction_id for p in got) == list(range(1, N + 1))
    assert {p.source for p in got} == {svc.source} and [p.seq for p in got] == list(range(1, N + 1))


def test_a_restart_rebuilt_from_history_publishes_nothing_again_and_predicts_the_same():
    dets, outs = _events()
    log: dict[str, list] = {"prediction": [], "detection": [], "alert": [], "outcome": [], "plan": []}
    with MemoryBus("predictor") as bus:
        for kind in log:  # what a recorder would have stored
            bus.subscribe(f"imrisk/{M}/{kind}/*", lambda ev, key: log[ev.KIND].append(ev))
        first = PredictorService(bus, mission_id=M).start()
        try:
            _run_mission(bus, first, dets, outs)
        finally:
            first.close(final_metrics=False)
        later = dets[-1]
        want = first.core.assess(replace(later, interaction_id=N + 1))
    with MemoryBus("predictor") as bus:
        again = PredictorService(bus, mission_id=M, history=lambda kind: list(log[kind])).start()
        try:
            assert again.wait_idle(timeout_s=120)
            assert again.published == 0  # every prediction was in the history already
            assert again.core.counts["learned"] == N
            got = again.core.assess(replace(later, interaction_id=N + 1))
        finally:
            again.close(final_metrics=False)
    assert (got.p_success, got.p_failure, got.model_version) == (want.p_success, want.p_failure, want.model_version)


def test_the_rank_queryable_orders_alternatives_best_first_and_refuses_a_bad_payload():
    dets, outs = _events()
    with MemoryBus("predictor") as bus:
        svc = PredictorService(bus, mission_id=M).start()
        try:
            _run_mission(bus, svc, dets, outs)
            tight, loose = dets[0], dets[0]
            tight = replace(tight, interaction_id=N + 1, sigma=(1e-4,) * 6)
            loose = replace(loose, interaction_id=N + 2, sigma=(0.2, 0.2, 0.2, 1.0, 1.0, 1.0))
            (reply,) = bus.ask(f"imrisk/{M}/rank", encode([loose, tight]))
            ranked = decode(reply, expect_kind="prediction")
            assert sorted(p.interaction_id for p in ranked) == [N + 1, N + 2]
            assert ranked[0].p_success >= ranked[1].p_success and "rank 1 of 2" in ranked[0].reason
            assert ranked == sorted(ranked, key=lambda p: -p.p_success)
            assert svc.core.counts["learned"] == N  # ranking learns nothing
            with pytest.raises(SchemaError):
                bus.ask(f"imrisk/{M}/rank", b"not arrow")
        finally:
            svc.close(final_metrics=False)
