"""The whole pipeline under faults, as `imrisk up` runs it: separate OS processes.

A router, the recorder, the predictor and two simulation workers run supervised
(`ops.supervisor.Supervisor`, the engine of `imrisk up`); `imrisk mission run --connect`
drives a 1000-interaction sampled mission through them. While it runs, the predictor,
the recorder and a worker are each SIGKILLed twice at random points, and the router
once; the supervisor restarts each. Then:

- the mission completes (all 1000 interactions, exit 0);
- the store holds every event exactly once: no (source, seq) twice, no hole in any
  stream, and each stream's last seq is the one its (living) publisher last sent;
- one detection per interaction, and every Prediction any predictor incarnation
  published equals, bit for bit, the one of an undisturbed run of the same mission
  (embedded `imrisk mission run`, same seed); the final Metrics are equal too.
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from imrisk.ops.supervisor import Supervisor, UpConfig
from imrisk.storage import connect, query

pytestmark = pytest.mark.integration  # real zenoh sessions or processes

N = 1000
SEED = 7
M = "m-faults"


def _mission(args, timeout=900):
    return subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--interactions", str(N),
                           "--seed", str(SEED), "--in-flight", "2", "--json", "--no-progress", *args],
                          capture_output=True, text=True, timeout=timeout)


def _predictions(store, mission):
    rows = query(connect(store, dedupe=False),
                 f"SELECT interaction_id, p_success, p_failure, model_version, status, source, seq FROM predictions "
                 f"WHERE mission_id = '{mission}' ORDER BY interaction_id").to_pylist()
    out: dict[int, list] = {}
    for r in rows:
        out.setdefault(r["interaction_id"], []).append(r)
    return out


def _heads(endpoint, zenoh_config=None):
    """(kind, source) → last seq each living publisher of the mission says it sent."""
    from imrisk.schemas.transport.bus import Bus, BusConfig
    cfg = BusConfig(mode=None, connect=(endpoint,), config_file=zenoh_config) if zenoh_config else \
        BusConfig(mode="client", connect=(endpoint,))
    with Bus.open(cfg, component="probe") as bus:
        out = {}
        for r in bus.session.get(f"imrisk/@cache/{M}/*/*?head", timeout=5):
            if r.ok is not None:
                _, _, _, kind, source = str(r.ok.key_expr).split("/")
                out[(kind, source)] = json.loads(r.ok.payload.to_bytes())["last"]
        return out


def _final_metrics(store, mission):
    rows = query(connect(store), f"SELECT n_outcomes, n_predicted, accuracy, brier, cm_ff, cm_fs, cm_sf, cm_ss "
                                 f"FROM metrics WHERE mission_id = '{mission}' ORDER BY n_outcomes DESC, t_ns DESC LIMIT 1"
                 ).to_pylist()
    return rows[0] if rows else None


@pytest.mark.slow
def test_kill_minus_nine_everything_once_or_twice_and_nothing_is_lost_or_learned_twice(tmp_path, endpoint):
    _kill_everything(tmp_path, endpoint, endpoint)


@pytest.mark.slow
def test_the_same_faults_on_the_locked_down_bus_give_the_same_exactly_once_result(tmp_path, endpoint):
    """TLS + mTLS + usrpwd + the default-deny ACL (ops/make_certs.sh, render_secure), each
    component its own identity: recovery from caches, history and metrics must all flow."""
    import os

    from imrisk.ops.security import render_secure
    from imrisk.schemas.testing import free_port
    users = ("perception", "sim", "sim1", "sim2", "predictor", "recorder", "mission", "vessel")
    pki = tmp_path / "pki"
    subprocess.run(["bash", str(Path(__file__).resolve().parents[1] / "ops" / "make_certs.sh"), str(pki)], check=True,
                   capture_output=True, timeout=120,
                   env={"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "ROUTERS": "router", "IDENTITIES": " ".join(users)})
    port = free_port()
    files = render_secure(tmp_path / "deploy", pki, "one-machine", ports={"router": port}, users=users)
    configs = {"router": str(files["router"]), "recorder": str(files["client-recorder"]),
               "predictor": str(files["client-predictor"]), "sim-worker-1": str(files["client-sim1"]),
               "sim-worker-2": str(files["client-sim2"]), "mission": str(files["client-mission"]),
               "probe": str(files["client-recorder"])}
    _kill_everything(tmp_path, f"tls/127.0.0.1:{port}", endpoint, configs)


def _kill_everything(tmp_path, endpoint, ref_endpoint, configs=None):
    configs = configs or {}
    rng = random.Random(20261213)
    cfg = UpConfig(listen=endpoint, store=str(tmp_path / "store"), workers=2, mission=M, restart_backoff_s=0.3,
                   zenoh_configs={k: v for k, v in configs.items() if k in ("router", "recorder", "predictor",
                                                                             "sim-worker-1", "sim-worker-2")} or None)
    sup = Supervisor(cfg).start()
    stop = threading.Event()

    def supervise():
        while not stop.wait(0.1):
            sup.check()
    guard = threading.Thread(target=supervise, daemon=True)
    guard.start()
    zc = ["--zenoh-config", configs["mission"]] if "mission" in configs else []
    mission = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--connect", endpoint,
                                *zc, "--workers", "0", "--mission-id", M, "--interactions", str(N), "--seed", str(SEED),
                                "--in-flight", "2", "--json", "--no-progress"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    faults = ["predictor", "recorder", "sim-worker-1", "router", "predictor", "recorder", "sim-worker-2"]
    rng.shuffle(faults)
    done_faults = []
    try:
        from imrisk.storage.segments import stored_streams
        end = time.monotonic() + 180  # the mission under way: outcomes are being stored
        while time.monotonic() < end and mission.poll() is None and sum(
                c.count for c in stored_streams(cfg.store, M).values() if "/outcome/" in c.stream) < 100:
            time.sleep(0.5)
        for name in faults:
            if mission.poll() is not None:
                break
            time.sleep(rng.uniform(2.0, 6.0))
            comp = next(c for c in sup.components if c.name == name)
            comp.proc.send_signal(signal.SIGKILL)
            done_faults.append(name)
        out, err = mission.communicate(timeout=900)
        assert mission.returncode == 0, err[-3000:]
        time.sleep(3)  # the last recovery sweeps and metrics
        heads = _heads(endpoint, configs.get("probe"))
    finally:
        if mission.poll() is None:
            mission.kill()
        stop.set()
        guard.join()
        sup.stop()
    assert len(done_faults) == len(faults), f"the mission ended before all faults: {done_faults}"
    assert all(c.restarts >= 1 for c in sup.components if c.name in faults)
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["interactions"] == N

    # ---- the undisturbed run of the same mission
    ref_store = tmp_path / "ref"
    ref = _mission(["--store", str(ref_store), "--mission-id", "m-ref", "--workers", "2",
                    "--listen", ref_endpoint])
    assert ref.returncode == 0, ref.stderr[-3000:]

    store = tmp_path / "store"
    con = connect(store, dedupe=False)
    # every event exactly once, no hole in any stream
    for view in ("detections", "predictions", "outcomes", "trajectories", "metrics"):
        streams = query(con, f"SELECT source, count(*) AS n, count(DISTINCT seq) AS d, min(seq) AS lo, max(seq) AS hi "
                             f"FROM {view} WHERE mission_id = '{M}' GROUP BY source").to_pylist()
        assert streams, view
        for s in streams:
            assert s["n"] == s["d"], f"{view}/{s['source']}: a (source, seq) stored twice"
            assert (s["lo"], s["hi"]) == (1, s["n"]), f"{view}/{s['source']}: a hole: {s}"
    # ... and no lost tail: each living publisher's last seq is stored
    tails = {(k, s): hi for k, s, hi in ((r["kind"], r["source"], r["hi"]) for r in query(con, f"""
        SELECT 'outcome' AS kind, source, max(seq) AS hi FROM outcomes WHERE mission_id = '{M}' GROUP BY source
        UNION ALL SELECT 'trajectory', source, max(seq) FROM trajectories WHERE mission_id = '{M}' GROUP BY source
        UNION ALL SELECT 'prediction', source, max(seq) FROM predictions WHERE mission_id = '{M}' GROUP BY source
        """).to_pylist())}
    living = {k: v for k, v in heads.items() if k[0] in ("outcome", "trajectory", "prediction")}
    assert {k[0] for k in living} == {"outcome", "trajectory", "prediction"}, heads
    assert all(tails.get(k) == v for k, v in living.items()), (living, tails)
    dets = query(con, f"SELECT interaction_id FROM detections WHERE mission_id = '{M}' ORDER BY 1").to_pylist()
    assert [d["interaction_id"] for d in dets] == list(range(1, N + 1))
    oc_ids = {r["interaction_id"] for r in query(con, f"SELECT interaction_id FROM outcomes WHERE mission_id = '{M}'").to_pylist()}
    assert oc_ids == set(range(1, N + 1))
    # outcomes of a retried task (its worker was killed) agree: the physics is deterministic
    disagree = query(con, f"SELECT interaction_id FROM outcomes WHERE mission_id = '{M}' GROUP BY 1 "
                          f"HAVING count(DISTINCT success) > 1 OR count(DISTINCT fa_distance_m) > 1").to_pylist()
    assert disagree == []

    # every prediction ever published equals the undisturbed one
    got, want = _predictions(store, M), _predictions(ref_store, "m-ref")
    assert sorted(got) == sorted(want) == list(range(1, N + 1))
    fields = ("p_success", "p_failure", "model_version", "status")
    for i, ps in got.items():
        (w,) = want[i]
        for p in ps:
            assert tuple(p[f] for f in fields) == tuple(w[f] for f in fields), f"interaction {i}"
    incarnations = {p["source"] for ps in got.values() for p in ps}
    # Predictions came from a killed predictor and from a successor: the first kill comes
    # after 100 stored outcomes and before the mission's end (asserted above), so the first
    # incarnation and a later one both published. How many of the later ones publish
    # before the next kill depends on the machine's speed (a successor may still be
    # rebuilding when it is killed: seen on TLS and under two busy loops), so it is not asserted.
    assert len(incarnations) >= 2
    final, ref_final = _final_metrics(store, M), _final_metrics(ref_store, "m-ref")
    assert final == ref_final and final["n_outcomes"] == N
    print(f"faults={done_faults} restarts={ {c.name: c.restarts for c in sup.components} } "
          f"predictor_incarnations={len(incarnations)} accuracy={final['accuracy']:.3f} "
          f"wall_s={summary['wall_s']} retries={summary['retries']}")
