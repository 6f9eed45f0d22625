"""No silent holds: a held detection raises an Alert, a hold timeout is a logged decision,
and a replay of the log (with those decisions) reproduces every prediction."""

from __future__ import annotations

import random
import time

import pytest

from imrisk.consumers.core.predictor import HELD, HOLD_TIMEOUT, PredictorCore
from imrisk.schemas import Alert, Prediction, decode_one, encode

from test_predictor_core import mission, preds, run

S_NS = 1_000_000_000


def alerts(events, kind):
    return [e for e in events if isinstance(e, Alert) and e.alert_kind == kind]


def test_a_held_detection_raises_one_alert_naming_the_interaction_it_waits_for():
    core = PredictorCore(hold_alert_s=5.0)
    pairs = mission(4)
    out = run(core, [d for d, _ in pairs])  # detections only: 1 predicted, 2..4 held
    assert sorted(preds(out)) == [1]
    assert core.on_tick(0) == []  # first tick: the holds are stamped
    assert core.on_tick(4 * S_NS) == []
    (a,) = alerts(core.on_tick(5 * S_NS), HELD)
    assert a.interaction_id == 2 and a.value == 1.0 and "interaction 1" in a.message and "3 detection(s)" in a.message
    assert core.on_tick(60 * S_NS) == []  # once per blocking interaction
    assert core.holds() == [{"mission_id": "m-1", "waiting_for": 1, "held": 3, "interactions": [2, 3, 4],
                             "oldest_since_ns": 0}]
    from dataclasses import replace
    decode_one(encode(replace(a, source="predictor-1", seq=1)))  # a valid event on the wire
    # the outcome comes: everything moves, nothing is held any more
    out = run(core, [o for _, o in pairs])
    assert sorted(preds(out)) == [2, 3, 4] and core.holds() == []


def test_detection_only_stream_gets_every_prediction_after_the_hold_timeout():
    core = PredictorCore(hold_timeout_s=2.0, hold_alert_s=None)
    pairs = mission(135)
    out = run(core, [d for d, _ in pairs])
    core.on_tick(10 * S_NS)
    assert core.on_tick(11 * S_NS) == []  # 1 s held: not yet
    out += core.on_tick(12 * S_NS)
    p = preds(out)
    assert sorted(p) == list(range(1, 136))
    assert all(x.status == "untrained" and x.model_version == 0 for x in p.values())
    (gu,) = alerts(out, HOLD_TIMEOUT)  # one run, 1..134: one Alert, not 134
    assert (gu.interaction_id, gu.value) == (1, 134.0)
    assert core.holds() == [] and core.idle()


def test_an_id_gap_costs_one_alert_and_no_loop_over_the_missing_ids():
    core = PredictorCore(hold_timeout_s=1.0, hold_alert_s=None)
    (d1, _), (d2, _) = mission(2)
    from dataclasses import replace
    far = replace(d2, interaction_id=10**15)
    out = run(core, [d1, far])
    core.on_tick(0)
    out += core.on_tick(S_NS)
    assert sorted(preds(out)) == [1, 10**15]
    assert [(a.interaction_id, a.value) for a in alerts(out, HOLD_TIMEOUT)] == [(1, float(10**15 - 1))]


def _live(pairs, seed):
    """Detections arrive in order; outcomes shuffled, some late or never; ticks in between."""
    rng = random.Random(seed)
    core = PredictorCore(hold_timeout_s=3.0, hold_alert_s=1.0)
    log, out, now = [], [], 0
    lost = {i for i in range(1, len(pairs) + 1) if rng.random() < 0.2}  # outcomes that come late or never
    pending = []
    for det, oc in pairs:
        log.append(det)
        out += core.on_event(det)
        if oc.interaction_id not in lost:
            pending.append(oc)
        rng.shuffle(pending)
        while pending and rng.random() < 0.7:
            ev = pending.pop()
            log.append(ev)
            out += core.on_event(ev)
        now += rng.randint(0, 2) * S_NS
        out += core.on_tick(now)
    for ev in pending:
        log.append(ev)
        out += core.on_event(ev)
    for _ in range(3):
        now += 2 * S_NS
        out += core.on_tick(now)
    late = [oc for det, oc in pairs if oc.interaction_id in lost][: len(lost) // 2]  # half come after all
    for oc in late:
        log.append(oc)
        out += core.on_event(oc)
    return core, log, out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_replay_with_the_logged_hold_decisions_reproduces_every_prediction(seed):
    pairs = mission(150, seed=seed)
    live, log, out = _live(pairs, seed)
    published = preds(out)
    assert sorted(published) == list(range(1, 151))
    decisions = alerts(out, HOLD_TIMEOUT)
    assert decisions and live.counts["late_outcomes"] >= 1
    # the rebuild order of the predictor service: detections, hold decisions, then outcomes
    fresh = PredictorCore(hold_timeout_s=3.0)
    dets = [e for e in log if e.KIND == "detection"]
    ocs = [e for e in log if e.KIND == "outcome"]
    replayed = preds(run(fresh, dets + decisions + ocs, replaying=True))
    assert {i: (p.p_success, p.model_version) for i, p in replayed.items()} == \
        {i: (p.p_success, p.model_version) for i, p in published.items()}
    key = pairs[0][0].model_key
    assert fresh.models[key].model.to_state() == live.models[key].model.to_state()
    assert fresh.counts["learned"] == live.counts["learned"] < 150
    # without the decisions, the replay would hold (and learn late outcomes): they matter
    blind = preds(run(PredictorCore(), dets + ocs, replaying=True))
    assert {i: p.model_version for i, p in blind.items()} != {i: p.model_version for i, p in published.items()}


def test_a_detection_after_its_turn_was_given_up_is_predicted_at_once():
    core = PredictorCore(hold_timeout_s=1.0, hold_alert_s=None)
    (d1, _), (d2, _), (d3, o3) = mission(3)
    out = run(core, [d1, d3])  # 2 never detected (yet): 3 held
    core.on_tick(0)
    out += core.on_tick(S_NS)
    assert sorted(preds(out)) == [1, 3]
    assert [(a.interaction_id, a.value) for a in alerts(out, HOLD_TIMEOUT)] == [(1, 2.0)]
    assert sorted(preds(core.on_event(d2))) == [2] and core.counts["late_detections"] == 1


def test_hold_settings_are_checked():
    for bad in (-1.0, float("nan"), "5"):
        with pytest.raises(ValueError):
            PredictorCore(hold_timeout_s=bad)


@pytest.mark.integration
def test_status_lists_the_held_detections_and_the_alert_reaches_the_bus(endpoint):
    """Real zenoh: the held Alert is published, and `imrisk status` shows what is held."""
    import json
    import subprocess
    import sys

    from imrisk.consumers.services.predictor_service import PredictorService
    from imrisk.schemas.testing import wait_until
    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.schemas.transport.health import HealthPublisher

    seen = []
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="predictor") as bus, \
            Bus.open(BusConfig(mode="client", connect=(endpoint,)), component="cam") as cam:
        svc = PredictorService(bus, mission_id="m-1", hold_alert_s=0.3).start()
        health = HealthPublisher(bus, "predictor", svc.counters, interval_s=0.2).start()
        try:
            cam.subscribe("imrisk/m-1/alert/*", lambda ev, key: seen.append(ev))
            pub = cam.publisher("m-1", "detection", "perception-1")
            for d, _ in mission(3):
                pub.put(d)
            assert wait_until(lambda: [a for a in seen if a.alert_kind == HELD], 10)
            (a,) = [a for a in seen if a.alert_kind == HELD]
            assert a.value == 1.0 and "waiting for the outcome of interaction 1" in a.message
            r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "status", "--once", "--wait", "1.5",
                                "--connect", endpoint], capture_output=True, text=True, timeout=60)
            counters = json.loads(r.stdout)["components"]["predictor"]["counters"]  # status --once: {"healthy", "components", ...}
            assert counters["holding"] == 2
            assert counters["held.m-1"] == "2 waiting for the outcome of interaction 1"
        finally:
            health.close()
            svc.close(final_metrics=False)


@pytest.mark.integration
def test_a_recording_with_hold_decisions_replayed_to_the_bus_gives_the_same_predictions(tmp_path, endpoint):
    """Live: outcome 3 never comes in time, the predictor gives it up after 1 s and predicts
    4..6 without it; the outcome of 3 comes late (not learned). Replayed to a fresh bus with
    `imrisk replay --kinds detection,outcome,alert`, a fresh predictor with no hold timeout
    of its own folds the logged decision and publishes the same predictions."""
    import subprocess
    import sys

    from imrisk.consumers.services.predictor_service import PredictorService
    from imrisk.consumers.services.recorder import Recorder
    from imrisk.schemas.testing import loopback_endpoint, wait_until
    from imrisk.schemas.transport.bus import Bus, BusConfig

    pairs = mission(8, seed=5)
    store = tmp_path / "store"
    alerts = []
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="recorder") as bus, \
            Bus.open(BusConfig(mode="client", connect=(endpoint,)), component="ops") as ops:
        rec = Recorder(bus, store, flush_ms=50).start()
        svc = PredictorService(bus, mission_id="m-1", hold_timeout_s=1.0, hold_alert_s=None, source="pred-live").start()
        try:
            ops.subscribe("imrisk/m-1/alert/*", lambda ev, key: alerts.append(ev))
            dpub, opub = ops.publisher("m-1", "detection", "perception-1"), ops.publisher("m-1", "outcome", "sim-1")
            time.sleep(0.3)
            for det, oc in pairs:
                dpub.put(det)
                if det.interaction_id != 3:
                    opub.put(oc)
            assert wait_until(lambda: [a for a in alerts if a.alert_kind == HOLD_TIMEOUT], 10)
            assert wait_until(lambda: rec.stats().get("intake.in.prediction", 0) == 8, 10)
            time.sleep(0.3)
            opub.put(pairs[2][1])  # the outcome of 3, too late
            assert wait_until(lambda: svc.core.counts["late_outcomes"] == 1, 10)
            rec.flush()
        finally:
            svc.close(final_metrics=False)
            rec.close()
    from imrisk.storage import connect, query
    live = {r["interaction_id"]: (r["model_version"], r["p_success"]) for r in
            query(connect(store), "SELECT * FROM predictions").to_pylist()}
    assert [(a.interaction_id, a.value) for a in alerts if a.alert_kind == HOLD_TIMEOUT] == [(3, 3.0)]
    assert live[4][0] == 2 and live[8][0] == 6  # 3 was never learned

    ep2 = loopback_endpoint()
    with Bus.open(BusConfig(mode="router", listen=(ep2,)), component="replay-target") as bus2:
        replayed = {}
        bus2.subscribe("imrisk/m-1/prediction/*", lambda ev, key: replayed.__setitem__(ev.interaction_id, ev)
                       if ev.source == "pred-fresh" else None)
        fresh = PredictorService(bus2, mission_id="m-1", source="pred-fresh").start()  # no timeout of its own
        try:
            time.sleep(0.3)
            r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "replay", "--store", str(store), "--mission",
                                "m-1", "--to-bus", "--speed", "1", "--kinds", "detection,outcome,alert",
                                "--connect", ep2], capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, r.stderr[-2000:]
            assert wait_until(lambda: len(replayed) == 8, 20), fresh.counters()
            assert fresh.wait_idle(10)
        finally:
            fresh.close(final_metrics=False)
    assert fresh.core.counts["learned"] == 7 and fresh.core.counts["late_outcomes"] == 1
    assert {i: (p.model_version, p.p_success) for i, p in replayed.items()} == live
