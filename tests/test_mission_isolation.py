"""Two `imrisk mission run`s on one host never execute each other's tasks; a busy endpoint
fails at once; `--listen tcp/127.0.0.1:0` takes a free port and prints it."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time

import pytest

from imrisk.ops.procs import stop_all

pytestmark = pytest.mark.integration


def _cli(*args):
    return [sys.executable, "-m", "imrisk.ops.cli", *args]


def _endpoint_of(proc, timeout_s=60.0) -> str:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        line = proc.stderr.readline()
        m = re.search(r"listening on (tcp/127\.0\.0\.1:\d+)", line)
        if m:
            return m.group(1)
        if not line and proc.poll() is not None:
            break
    raise AssertionError("mission run printed no endpoint")


@pytest.mark.slow
def test_two_mission_runs_on_one_host_never_run_each_others_tasks(tmp_path):
    # No step races another: mission A waits (--workers 0) until the test starts A's worker,
    # and B's worker lives until A has ended, so each driver sees the other's worker for sure.
    a = subprocess.Popen(_cli("mission", "run", "--listen", "tcp/127.0.0.1:0", "--workers", "0", "--wait-workers-s",
                              "900", "--interactions", "30", "--mission-id", "m-a", "--store", str(tmp_path / "store-a"),
                              "--json", "--no-progress"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    workers = []
    try:
        ep = _endpoint_of(a)
        assert not ep.endswith(":0")
        # a second router on the same endpoint: refused at once, naming the flag
        busy = subprocess.run(_cli("mission", "run", "--listen", ep, "--workers", "0", "--interactions", "1",
                                   "--mission-id", "m-c", "--store", str(tmp_path / "store-c")),
                              capture_output=True, text=True, timeout=60)
        assert busy.returncode == 2 and "endpoint_busy" in busy.stderr and "--listen" in busy.stderr, busy.stderr
        # mission B on A's router, with its own bound worker; A is waiting for a worker meanwhile
        workers.append(subprocess.Popen(_cli("sim-worker", "--connect", ep, "--id", "m-b-sim1", "--mission", "m-b"),
                                        stdout=subprocess.DEVNULL))
        b = subprocess.run(_cli("mission", "run", "--connect", ep, "--workers", "0", "--wait-workers-s", "900",
                                "--interactions", "6", "--mission-id", "m-b", "--json", "--no-progress"),
                           capture_output=True, text=True, timeout=900)
        assert b.returncode == 0, b.stderr[-3000:]
        # now A's worker: A runs its 30 with it, beside B's (still alive, and not A's)
        workers.append(subprocess.Popen(_cli("sim-worker", "--connect", ep, "--id", "m-a-sim1", "--mission", "m-a"),
                                        stdout=subprocess.DEVNULL))
        out_a, err_a = a.communicate(timeout=900)
        assert a.returncode == 0, err_a[-3000:]
    finally:
        if a.poll() is None:
            a.kill()
        stop_all(workers)
    sa, sb = json.loads(out_a.strip().splitlines()[-1]), json.loads(b.stdout.strip().splitlines()[-1])
    assert sa["interactions"] == 30 and sb["interactions"] == 6
    assert sa["worker_ids"] == ["m-a-sim1"] and sb["worker_ids"] == ["m-b-sim1"]
    # A saw B's worker on the bus the whole time, and left it alone
    assert "m-b-sim1" in sa["foreign_workers_skipped"]
    from imrisk.storage import connect, query
    rows = query(connect(tmp_path / "store-a"), "SELECT DISTINCT mission_id FROM outcomes").to_pylist()
    assert rows == [{"mission_id": "m-a"}]  # the embedded recorder keeps to its mission
    got = query(connect(tmp_path / "store-a"), "SELECT count(*) AS n FROM outcomes").to_pylist()[0]["n"]
    assert got == 30


@pytest.mark.parametrize("key, want", [("imrisk/@sim/w-1", ("w-1", None)),
                                       ("imrisk/@sim/w-1/mission/m-a", ("w-1", "m-a"))])
def test_worker_tokens_parse(key, want):
    from imrisk.schemas.keys import parse_sim_token, sim_scope_token, sim_token
    assert parse_sim_token(key) == want
    assert (sim_scope_token(*want) if want[1] else sim_token(want[0])) == key


def test_a_bound_worker_refuses_another_missions_detection_with_a_typed_error():
    from imrisk.producers.worker import SimWorker
    from imrisk.schemas import SchemaError, encode
    from imrisk.schemas.testing import example_events
    w = SimWorker(bus=None, worker_id="w-1", simulator_factory=lambda task: None, mission_id="m-a")
    det = example_events("m-b")["detection"]
    with pytest.raises(SchemaError) as e:
        w.handle(encode(det))
    assert (e.value.reason, e.value.field, e.value.value) == ("wrong_mission", "mission_id", "m-b")
