"""Replay equals live (DESIGN "Semantics that matter", issue #5): a mission recorded,
replayed to a fresh bus and re-consumed by a fresh predictor gives the same predictions.

Real processes on loopback only: `imrisk mission run` records a real pybullet mission
(embedded router, recorder and predictor, 2 sim workers, 2 interactions in flight so
outcomes arrive out of order); then, on a new router, a fresh `imrisk predictor
--no-history` process and `imrisk replay --to-bus --kinds detection,outcome`. Every
Prediction of the fresh predictor must equal the recorded one of the same interaction
bit for bit (P(success), P(failure), calibrated P, model version, status, OOD score and
flag, expected cost, recommendation), and so must the alerts.

Why this holds, and what the test therefore also checks:

- the replayed detections and outcomes keep their original source and seq (the
  recording holds the payloads as received), so the fresh predictor's intake
  deduplicates re-deliveries exactly as the live one did;
- under the prequential protocol a prediction is a function of the mission's events
  alone (interaction i sees exactly the outcomes 1..i-1), not of arrival order;
- the old predictor's Predictions are in the recording. With ``--kinds
  detection,outcome`` they are not replayed at all; without it they are replayed under
  the old predictor's source (a bus consumer sees both, told apart by source) — the
  fresh predictor subscribes to detections and outcomes only, so it is unaffected either
  way (`test_replaying_everything_...`).
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.testing import loopback_endpoint, wait_until
from imrisk.storage import connect, query, read_mission

pytestmark = pytest.mark.integration  # real zenoh sessions or processes

MISSION = "m-replay"
FRESH = "predictor-fresh"
# every field a prediction is judged by; t_ns, source and seq are the publisher's own
COMPARED = ("detection_source", "detection_seq", "model_key", "model_version", "status", "p_success", "p_failure",
            "p_success_calibrated", "ood_score", "ood_flag", "expected_cost", "recommendation", "reason", "protocol")


def _cli(*argv: str) -> list[str]:
    return [sys.executable, "-m", "imrisk.ops.cli", *argv]


def _bits(v):
    """A value as its exact bits: floats by their IEEE-754 bytes (== would call -0.0 equal to 0.0)."""
    return struct.pack("<d", v) if isinstance(v, float) else v


def _key(row: dict) -> tuple:
    return tuple(_bits(row[f]) for f in COMPARED)


def _record_mission(store: Path, n: int) -> dict:
    proc = subprocess.run(_cli("mission", "run", "--store", str(store), "--interactions", str(n), "--workers", "2",
                               "--in-flight", "2", "--listen", loopback_endpoint(), "--mission-id", MISSION,
                               "--seed", "11", "--json", "--no-progress"),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _recorded(store: Path, kind_view: str) -> list[dict]:
    return query(connect(store), f"SELECT * FROM {kind_view} ORDER BY interaction_id, seq").to_pylist()


def _replay_into_fresh_predictor(store: Path, expected: int, *kinds_flag: str, speed: str = "50"):
    """Fresh router + fresh predictor process (no history) + `imrisk replay` process.
    Returns (fresh predictions, fresh alerts, every prediction seen on the bus, replay seconds)."""
    endpoint = loopback_endpoint()
    seen_predictions, alerts = [], []
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="observer") as bus:
        bus.subscribe(f"imrisk/{MISSION}/prediction/*", lambda ev, key: seen_predictions.append(ev))
        bus.subscribe(f"imrisk/{MISSION}/alert/*", lambda ev, key: alerts.append(ev))
        pred = subprocess.Popen(_cli("predictor", "--mission", MISSION, "--no-history", "--connect", endpoint,
                                     "--source", FRESH), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = pred.stdout.readline()
            assert "ready (0 outcomes rebuilt)" in line, line + pred.stderr.read()[-2000:]
            t0 = time.monotonic()
            rp = subprocess.run(_cli("replay", "--store", str(store), "--mission", MISSION, "--to-bus", "--speed", speed,
                                     "--connect", endpoint, *kinds_flag), capture_output=True, text=True, timeout=120)
            assert rp.returncode == 0, rp.stderr[-3000:]
            fresh = lambda: [p for p in seen_predictions if p.source == FRESH]  # noqa: E731
            assert wait_until(lambda: len(fresh()) >= expected, timeout=30), (len(fresh()), rp.stderr)
            replay_s = time.monotonic() - t0
            time.sleep(0.5)  # anything extra (a duplicate prediction) would arrive now
        finally:
            pred.terminate()
            pred.wait(timeout=30)
    return fresh(), [a for a in alerts if a.source == FRESH], list(seen_predictions), replay_s, rp.stderr


def _as_row(ev) -> dict:
    return {f: getattr(ev, f) for f in COMPARED} | {"interaction_id": ev.interaction_id}


@pytest.mark.slow
def test_a_recorded_mission_replayed_to_a_fresh_predictor_gives_the_same_predictions_bit_for_bit(tmp_path):
    n = 100
    store = tmp_path / "store"
    summary = _record_mission(store, n)
    assert summary["interactions"] == n
    recorded = _recorded(store, "predictions")
    assert len(recorded) == n and sorted(r["interaction_id"] for r in recorded) == list(range(1, n + 1))
    assert {r["status"] for r in recorded} >= {"untrained", "ok"}  # the untrained start and a trained model
    n_ood = sum(r["ood_score"] is not None for r in recorded)
    assert n_ood >= 10  # the OOD reference exists after ~80 outcomes (model warm-up + reference)
    rec_alerts = _recorded(store, "alerts")
    n_msgs = sum(1 for m in read_mission(store, MISSION))

    fresh, alerts, seen, replay_s, log = _replay_into_fresh_predictor(store, n, "--kinds", "detection,outcome")

    assert "(detection, outcome)" in log
    assert len(fresh) == n, "one prediction per interaction, none twice"
    assert [p for p in seen if p.source != FRESH] == [], "--kinds detection,outcome: no old prediction on the bus"
    by_i = {p.interaction_id: p for p in fresh}
    assert sorted(by_i) == list(range(1, n + 1))
    mismatches = [(r["interaction_id"], f, r[f], getattr(by_i[r["interaction_id"]], f))
                  for r in recorded for f in COMPARED if _bits(r[f]) != _bits(getattr(by_i[r["interaction_id"]], f))]
    assert mismatches == []
    assert all(p.p_success is None or math.isfinite(p.p_success) for p in fresh)
    key = lambda a: (a["interaction_id"], a["alert_kind"], _bits(a["value"]), a["message"])  # noqa: E731
    assert sorted(map(key, (vars(a) for a in alerts))) == sorted(map(key, rec_alerts))
    print(f"interactions={n} predictions_compared={len(recorded)} fields_each={len(COMPARED)} with_ood_score={n_ood} "
          f"alerts={len(rec_alerts)} recorded_messages={n_msgs} replay_s={replay_s:.2f}")


def test_replaying_everything_puts_the_old_predictions_beside_the_new_and_changes_none(tmp_path, endpoint):
    """A small recording made in-process (router + recorder + predictor, detections and
    outcomes with outcomes out of order and one re-delivered), replayed with every kind."""
    from dataclasses import replace

    from imrisk.consumers.services.predictor_service import PredictorService
    from imrisk.consumers.services.recorder import Recorder
    from imrisk.producers.mission import MissionPlan, plan_detections
    from imrisk.schemas.testing import example_events

    n = 16
    store = tmp_path / "store"
    outcome = example_events(MISSION)["outcome"]
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="mission") as bus, \
            Bus.open(BusConfig(mode="client", connect=(endpoint,)), component="sensors") as sensors:
        with Recorder(bus, store, flush_ms=50) as rec:
            svc = PredictorService(bus, mission_id=MISSION).start()
            time.sleep(0.5)
            dets = sensors.publisher(MISSION, "detection", "perception-1")
            outs = sensors.publisher(MISSION, "outcome", "sim-1")
            for d in plan_detections(MissionPlan(MISSION, interactions=n, seed=4)):
                dets.put(d)
            # outcomes in pairs swapped (2, 1, 4, 3, ...): the prequential core holds and reorders
            order = [i ^ 1 for i in range(n)]
            payloads = [outs.put_payload(replace(outcome, interaction_id=i + 1, success=bool((i * 7) % 3)))[1]
                        for i in order]
            sensors.session.put(outs.key, payloads[0])  # a re-delivery: same source and seq, in the recording too
            assert svc.wait_idle(20)
            assert wait_until(lambda: rec.stats().get("intake.in.prediction", 0) == n, 10)
            svc.close(final_metrics=False)
    recorded = {r["interaction_id"]: r for r in _recorded(store, "predictions")}
    assert len(recorded) == n

    fresh, _, seen, _, _ = _replay_into_fresh_predictor(store, n, speed="0")

    old = [p for p in seen if p.source != FRESH]
    assert len(old) == n and {p.source for p in old} == {svc.source}, "the old predictions, under their old source"
    assert sorted(_key(_as_row(p)) for p in old) == sorted(_key(r) for r in recorded.values())
    assert len(fresh) == n
    assert {p.interaction_id: _key(_as_row(p)) for p in fresh} == {i: _key(r) for i, r in recorded.items()}
