"""Detections → predictions → simulated outcomes over real zenoh, real worker processes, real pybullet."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from imrisk.consumers.services.predictor_service import PredictorService
from imrisk.producers.mission import MissionDriver, MissionPlan, plan_detections
from imrisk.schemas.transport.bus import Bus, BusConfig

pytestmark = pytest.mark.integration  # real zenoh sessions or processes


def start_workers(endpoint, n, prefix="w"):
    procs = [subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "sim-worker", "--connect", endpoint,
                               "--id", f"{prefix}{k}"], stdout=subprocess.DEVNULL) for k in range(n)]
    return procs


def stop(procs):
    for p in procs:
        p.terminate()
    for p in procs:
        p.wait(timeout=20)


def test_a_few_interactions_flow_detection_prediction_outcome(endpoint):
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="mission") as bus:
        predictions, outcomes = [], []
        bus.subscribe("imrisk/m-e2e/prediction/*", lambda ev, key: predictions.append(ev))
        bus.subscribe("imrisk/m-e2e/outcome/*", lambda ev, key: outcomes.append(ev))
        trajectories = []
        bus.subscribe("imrisk/m-e2e/trajectory/*", lambda ev, key: trajectories.append(ev))
        svc = PredictorService(bus, mission_id="m-e2e").start()
        procs = start_workers(endpoint, 2)
        try:
            driver = MissionDriver(bus, MissionPlan("m-e2e", interactions=12, seed=3, in_flight=2), progress=False,
                                   ack_deadline_s=None)  # no recorder here: nothing would acknowledge
            driver.wait_for_workers(2)
            summary = driver.run()
            assert svc.wait_idle(20)
            time.sleep(0.3)
        finally:
            stop(procs)
            svc.close()
    assert summary["interactions"] == 12 and summary["workers"] == 2
    assert sorted(p.interaction_id for p in predictions) == list(range(1, 13))
    assert sorted(o.interaction_id for o in outcomes) == list(range(1, 13))
    assert len(trajectories) == 12 and all(len(t.t_s) > 10 for t in trajectories)
    by_i = {p.interaction_id: p for p in predictions}
    assert by_i[1].status == "untrained"
    assert all(by_i[i].model_version == i - 1 for i in by_i)  # prequential: exactly the earlier outcomes
    assert {o.worker for o in outcomes} == {"w0", "w1"}
    assert summary["successes"] == sum(o.success for o in outcomes)


def test_same_seed_same_detections():
    a = list(plan_detections(MissionPlan("m-a", interactions=20, seed=5)))
    b = list(plan_detections(MissionPlan("m-a", interactions=20, seed=5)))
    assert [d.sigma for d in a] == [d.sigma for d in b]
    assert [d.estimated_pose for d in a] == [d.estimated_pose for d in b]
    c = list(plan_detections(MissionPlan("m-a", interactions=20, seed=6)))
    assert [d.sigma for d in a] != [d.sigma for d in c]


@pytest.mark.parametrize("field,kw", [("interactions", dict(interactions=0)), ("perception", dict(perception="lidar")),
                                      ("protocol", dict(protocol="batch")), ("in_flight", dict(in_flight=0)),
                                      ("mission_id", dict(mission_id="bad/id"))])
def test_bad_plan_is_a_typed_error_naming_the_field(field, kw):
    args = dict(mission_id="m-ok") | kw
    mission = args.pop("mission_id")
    with pytest.raises(Exception) as e:
        MissionPlan(mission, **args)
    assert getattr(e.value, "field", None) == field


def test_mission_run_cli_stores_the_mission_and_streams_it_to_rerun(tmp_path, endpoint):
    import json as _json
    from rerun.chunk import RrdReader
    from imrisk.storage.catalog import connect
    rrd = tmp_path / "live.rrd"
    proc = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--store", str(tmp_path / "s"),
                           "--interactions", "6", "--workers", "1", "--listen", endpoint, "--mission-id", "m-cli",
                           "--rerun", f"save:{rrd}", "--json"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = _json.loads(proc.stdout.strip().splitlines()[-1])
    for k in ("mission_id", "interactions", "successes", "failure_modes", "wall_s", "interactions_per_s"):
        assert k in summary
    assert summary["interactions"] == 6
    assert summary["unacknowledged"] == {} and summary["unacknowledged_alerts"] == 0  # the recorder acked every put
    con = connect(tmp_path / "s")
    n, npred, nout = con.sql("SELECT count(*), count(prediction_status), count(success) FROM interactions").fetchall()[0]
    assert (n, npred, nout) == (6, 6, 6)
    entities = {str(c.entity_path) for c in RrdReader(str(rrd)).stream().to_chunks()}
    assert "/log/interactions" in entities and any(e.startswith("/metrics/") for e in entities)
