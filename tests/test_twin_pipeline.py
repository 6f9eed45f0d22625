"""The physics twin with real pybullet: the sim worker's twin, and `imrisk mission run
--twin K` end to end (real processes, zenoh on loopback), whose recorded predictions a
fresh fold of the recorded events rebuilds bit for bit (issue #14)."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from dataclasses import replace

import pytest

from imrisk.schemas import Detection, Prediction, SchemaError, Twin, decode, encode
from imrisk.schemas.memory_bus import MemoryBus
from imrisk.schemas.testing import example_events

pytestmark = pytest.mark.slow  # real pybullet episodes


def _detection(**kw) -> Detection:
    from imrisk.producers.mission import MissionPlan, plan_detections
    det = next(plan_detections(MissionPlan("m-twin", interactions=1, seed=3)))
    return replace(det, source="perception-1", seq=1, **kw)


def test_the_worker_runs_a_twin_in_real_pybullet_publishes_it_and_any_simulator_agrees():
    from imrisk.producers.sim import Simulator
    from imrisk.producers.twin import run_twin, simulate_offsets, twin_offsets, twin_seed
    from imrisk.producers.worker import SimWorker
    bus = MemoryBus()
    got: list[Twin] = []
    bus.subscribe("imrisk/m-twin/twin/*", lambda ev, key: got.append(ev))
    worker = SimWorker(bus, "w-1")
    det = _detection()
    try:
        tw = worker.handle_twin(encode(det), "k=6")
        assert (tw.status, tw.n_sims, tw.interaction_id, tw.model_key) == ("ok", 6, 1, det.model_key)
        assert (tw.detection_source, tw.detection_seq, tw.seed) == ("perception-1", 1, twin_seed(det))
        assert got == [tw] and tw.sim_s > 0
        # an unknown configuration: an unavailable twin, published, so a waiting predictor goes on
        un = worker.handle_twin(encode(replace(det, config_key="no-such-arm", seq=2, interaction_id=2)), "k=6")
        assert (un.status, un.n_sims, un.n_success) == ("unavailable", 0, 0) and "unknown_config" in un.reason
        assert len(got) == 2
        with pytest.raises(SchemaError) as e:  # a bad k: refused before any physics, nothing published
            worker.handle_twin(encode(det), "k=5000")
        assert e.value.field == "k" and len(got) == 2
    finally:
        worker.close()
    # another simulator (a fresh world) redoes the same K offsets to the same counts
    with Simulator() as sim:
        wins = simulate_offsets(sim, twin_offsets(tw.seed, det.sigma, 6))
        again = run_twin(sim, det, 6)
    assert sum(wins) == tw.n_success == again.n_success


@pytest.mark.integration
def test_mission_run_with_twin_records_twins_and_a_fresh_fold_rebuilds_every_prediction(tmp_path):
    from imrisk.consumers.core.predictor import PredictorCore
    from imrisk.storage import connect, query, read_mission
    store = tmp_path / "store"
    proc = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--store", str(store),
                           "--interactions", "6", "--twin", "4", "--workers", "2", "--mission-id", "m-twin",
                           "--listen", "tcp/127.0.0.1:0", "--json", "--no-progress"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["twin"]["twins"] == 6 and summary["predictor"]["twins"] == 6
    con = connect(store)
    tw = query(con, "SELECT interaction_id, status, n_sims, n_success FROM twins ORDER BY 1").to_pylist()
    assert [(r["interaction_id"], r["status"], r["n_sims"]) for r in tw] == [(i, "ok", 4) for i in range(1, 7)]
    pr = query(con, "SELECT * FROM predictions ORDER BY interaction_id").to_pylist()
    assert [r["interaction_id"] for r in pr] == list(range(1, 7))
    first = pr[0]
    assert (first["status"], first["model_version"]) == ("ok", 0)  # from interaction 1
    assert first["p_success_twin"] == (tw[0]["n_success"] + 1) / (4 + 2) and first["p_success"] is not None
    # a fresh core folds the recorded events (twins, detections, outcomes; in the order written)
    core = PredictorCore("prequential", metrics_every=10**9, twin=True)
    rebuilt: dict[int, Prediction] = {}
    for msg in read_mission(store, "m-twin"):
        if msg.kind in ("detection", "outcome", "twin"):
            for ev in decode(msg.payload):
                rebuilt.update({p.interaction_id: p for p in core.on_event(ev) if isinstance(p, Prediction)})
    fields = ("model_version", "status", "p_success", "p_failure", "p_success_twin", "weight_twin", "p_success_gnb",
              "expected_cost", "recommendation", "reason")

    def bits(v):
        return struct.pack("<d", v) if isinstance(v, float) else v
    assert sorted(rebuilt) == list(range(1, 7))
    for r in pr:
        p = rebuilt[r["interaction_id"]]
        assert [bits(getattr(p, f)) for f in fields] == [bits(r[f]) for f in fields], r["interaction_id"]


def test_example_twin_is_valid_on_the_wire():
    tw = example_events()["twin"]
    assert decode(encode([tw, replace(tw, seq=2, interaction_id=2)]))[1].interaction_id == 2
