"""A forged seq 2**62 changes nothing, with real processes (issue #18, item 1).

A router, `imrisk recorder` and `imrisk predictor` run as processes on loopback; a
perception source publishes 40 Detections (and a worker their Outcomes) while an
attacker session puts one valid Detection with seq 2**62 on the same key. Then a
recorder restarts on a store that holds such a seq (recorded before the seq window
existed), in bounded memory, and `imrisk check` reports the stream as poisoned.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace

import pytest

from imrisk.schemas.testing import example_events, wait_until
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.storage import connect, query
from imrisk.storage.segments import SegmentWriter

pytestmark = pytest.mark.integration

M = "m-hijack"
N = 40
CLI = [sys.executable, "-m", "imrisk.ops.cli"]


def _spawn(*args):
    return subprocess.Popen([*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _line(proc, needle, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        if needle in line:
            return line
    raise AssertionError(f"{needle!r} not printed; stderr: {proc.stderr.read()[-2000:] if proc.poll() is not None else ''}")


def _stop(proc):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


def _hwm_kib(pid: int) -> int:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise AssertionError("no VmHWM")


def test_a_seq_2_to_the_62_detection_is_dead_lettered_and_every_real_one_is_stored_and_predicted(tmp_path, endpoint):
    store = tmp_path / "store"
    router = _spawn("router", "--listen", endpoint)
    procs = [router]
    try:
        _line(router, "listening on")
        rec = _spawn("recorder", "--store", str(store), "--mode", "client", "--connect", endpoint, "--flush-ms", "50")
        procs.append(rec)
        _line(rec, '"ready"')
        pred = _spawn("predictor", "--mission", M, "--mode", "client", "--connect", endpoint, "--no-history",
                      "--source", "gnb-1")
        procs.append(pred)
        _line(pred, "ready")
        cfg = BusConfig(mode="client", connect=(endpoint,))
        with Bus.open(cfg, component="perc") as perc, Bus.open(cfg, component="mallory") as evil:
            preds = []
            perc.subscribe(f"imrisk/{M}/prediction/*", lambda ev, key: preds.append(ev.interaction_id))
            time.sleep(1.0)
            ex = example_events(M)
            det = perc.publisher(M, "detection", "perception-1")
            oc = perc.publisher(M, "outcome", "sim-1")
            forged = evil.publisher(M, "detection", "perception-1", first_seq=2**62)
            for i in range(1, N + 1):
                det.put(replace(ex["detection"], interaction_id=i))
                if i == 12:  # valid in every field but its seq
                    forged.put(replace(ex["detection"], interaction_id=13))
                    time.sleep(0.2)
                oc.put(replace(ex["outcome"], interaction_id=i, success=i % 3 != 0))
                time.sleep(0.01)
            assert wait_until(lambda: len(set(preds)) >= N, 30), sorted(set(preds))
    finally:
        for p in reversed(procs):
            _stop(p)
    assert sorted(set(preds)) == list(range(1, N + 1))
    con = connect(store)
    dets = query(con, f"SELECT seq, interaction_id FROM detections WHERE mission_id = '{M}' ORDER BY seq").to_pylist()
    assert [d["seq"] for d in dets] == list(range(1, N + 1))
    dls = query(con, f"SELECT reason, field_name, value, payload_bytes FROM deadletters WHERE mission_id = '{M}'").to_pylist()
    assert [(d["reason"], d["value"]) for d in dls] == [("seq_jump", str(2**62))]
    alerts = query(con, f"SELECT alert_kind FROM alerts WHERE mission_id = '{M}' AND alert_kind = 'seq_jump'").to_pylist()
    assert len(alerts) >= 1  # the recorder's (and the predictor's intake raised its own on the bus)
    assert query(con, f"SELECT count(*) AS n FROM gaps WHERE mission_id = '{M}'").to_pylist() == [{"n": 0}]


def _poisoned_store(path, poisoned: bool):
    ex = example_events(M)
    w = SegmentWriter(path)
    for s in range(1, 13):
        w.add(replace(ex["detection"], source="perception-1", seq=s, interaction_id=s))
    if poisoned:  # what a recorder without the seq window stored
        w.add(replace(ex["detection"], source="perception-1", seq=2**62, interaction_id=13))
    w.flush()


def test_a_recorder_restarts_on_a_poisoned_store_in_bounded_memory_and_check_reports_it(tmp_path, endpoint):
    measured = {}
    for name in ("clean", "poisoned"):
        store = tmp_path / name
        _poisoned_store(store, name == "poisoned")
        t0 = time.perf_counter()
        rec = _spawn("recorder", "--store", str(store), "--listen", endpoint, "--flush-ms", "50", "--no-compact")
        try:
            _line(rec, '"ready"')
            ready_s = time.perf_counter() - t0
            hwm = _hwm_kib(rec.pid)
            with Bus.open(BusConfig(mode="client", connect=(endpoint,)), component="perc") as perc:
                time.sleep(1.0)
                pub = perc.publisher(M, "detection", "perception-1", first_seq=13)
                for s in range(13, 16):
                    pub.put(replace(example_events(M)["detection"], interaction_id=s + 1))
                time.sleep(1.0)
        finally:
            _stop(rec)
        assert rec.returncode == 0
        seqs = [r["seq"] for r in query(connect(store), "SELECT seq FROM detections ORDER BY seq").to_pylist()]
        measured[name] = (ready_s, hwm, seqs)
    print({k: f"ready {v[0]:.2f}s, VmHWM {v[1] / 1024:.0f} MiB" for k, v in measured.items()})
    # the real stream continues after the poisoned seq: 13..15 are new, not "duplicates below 2**62"
    assert measured["poisoned"][2] == list(range(1, 16)) + [2**62]
    assert measured["clean"][2] == list(range(1, 16))
    # bounded memory: within 32 MiB of a recorder on the clean store (a set of the missing
    # seqs would need ~10**20 bytes)
    assert measured["poisoned"][1] - measured["clean"][1] < 32 * 1024
    chk = subprocess.run([*CLI, "check", "--store", str(tmp_path / "poisoned"), "--json"], capture_output=True, text=True)
    assert chk.returncode == 1, chk.stderr
    rep = json.loads(chk.stdout)["coverage"]
    assert rep["problems"] == [{"stream": f"{M}/detection/perception-1", "problem": "poisoned",
                                "ranges": [[2**62, 2**62]], "segments": 1}]
    ok = subprocess.run([*CLI, "check", "--store", str(tmp_path / "clean")], capture_output=True, text=True)
    assert ok.returncode == 0 and "0 seqs missing" in ok.stdout
