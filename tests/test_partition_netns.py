"""A vessel/ROV partition between two network namespaces (issue #18, item 6).

Two namespaces joined by a veth link (``ip netns``, needs root; skipped with the reason
otherwise). The vessel namespace runs an embedded `imrisk mission run` (router, recorder,
predictor) listening on its veth address; the ROV namespace runs two `imrisk sim-worker`s
connected to it. While the mission runs, the link goes down for ``PARTITION_S`` seconds.

- shorter than the mission's deadline: the mission waits (its status says so in the log)
  and completes by itself;
- longer than the deadline: the mission fails naming ``--resume``; after link-up
  `mission run --resume` completes it.

Either way every interaction is stored once (one detection, one row in `outcomes`) and
every Prediction equals the undisturbed run's. The issue's 130 s partition is the same
test with ``IMRISK_PARTITION_S=130`` (default 15 s here to keep CI short; the deadline
logic is the same, scaled: the failing case uses a deadline of PARTITION_S / 2).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid

import pytest

from imrisk.ops.procs import stop_all
from imrisk.storage import connect, query
from store_support import outcomes_stored, predictions_by_interaction

pytestmark = [pytest.mark.integration, pytest.mark.slow]

N = 40
PARTITION_S = float(os.environ.get("IMRISK_PARTITION_S", "15"))
MISSION = [sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--interactions", str(N), "--seed", "11",
           "--in-flight", "2", "--json", "--no-progress"]


def _netns_reason() -> str | None:
    if os.geteuid() != 0:
        return "needs root for ip netns"
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    probe = f"imr-probe-{uuid.uuid4().hex[:6]}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"ip netns add fails here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


REASON = _netns_reason()


def _sh(*cmd):
    subprocess.run(cmd, check=True, capture_output=True, text=True)


@pytest.fixture
def link():
    if REASON:
        pytest.skip(REASON)
    tag = uuid.uuid4().hex[:5]
    v, r = f"imr-v-{tag}", f"imr-r-{tag}"
    sub = f"10.{200 + int(tag[:2], 16) % 50}.{int(tag[2:4], 16)}"
    try:
        _sh("ip", "netns", "add", v)
        _sh("ip", "netns", "add", r)
        _sh("ip", "link", "add", f"v{tag}", "type", "veth", "peer", "name", f"r{tag}")
        _sh("ip", "link", "set", f"v{tag}", "netns", v)
        _sh("ip", "link", "set", f"r{tag}", "netns", r)
        for ns, dev, ip in ((v, f"v{tag}", f"{sub}.1"), (r, f"r{tag}", f"{sub}.2")):
            _sh("ip", "-n", ns, "addr", "add", f"{ip}/24", "dev", dev)
            _sh("ip", "-n", ns, "link", "set", dev, "up")
            _sh("ip", "-n", ns, "link", "set", "lo", "up")
        yield {"vessel": v, "rov": r, "dev": f"v{tag}", "ep": f"tcp/{sub}.1:7447"}
    finally:
        for ns in (v, r):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _in(ns, argv, **kw):
    return subprocess.Popen(["ip", "netns", "exec", ns, *argv], **kw)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    from imrisk.schemas.testing import loopback_endpoint
    store = tmp_path_factory.mktemp("ref")
    ref = subprocess.run([*MISSION, "--workers", "2", "--store", str(store), "--mission-id", "m-ref",
                          "--listen", loopback_endpoint()], capture_output=True, text=True, timeout=900)
    assert ref.returncode == 0, ref.stderr[-2000:]
    return predictions_by_interaction(store, "m-ref")


@pytest.mark.parametrize("case", ["waits", "fails_then_resumes"])
def test_a_partition_ends_with_every_interaction_once_and_undisturbed_predictions(link, reference, tmp_path, case):
    store, m = tmp_path / "store", f"m-part-{case.replace('_', '-')}"
    deadline = PARTITION_S * 4 if case == "waits" else PARTITION_S / 2
    args = [*MISSION, "--workers", "0", "--store", str(store), "--mission-id", m, "--listen", link["ep"],
            "--deadline-s", str(deadline)]
    workers = []

    def worker(k):
        return _in(link["rov"], [sys.executable, "-m", "imrisk.ops.cli", "sim-worker", "--mode", "client",
                                 "--connect", link["ep"], "--id", f"rov-sim{k}"],
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        mission = _in(link["vessel"], args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        workers[:] = [worker(k) for k in (1, 2)]
        t0 = time.monotonic()
        while time.monotonic() - t0 < 40 and outcomes_stored(store, m) == 0:  # a worker started before the
            for k, w in enumerate(workers):                                   # router listened: start it again
                if w.poll() is not None:
                    workers[k] = worker(k + 1)
            time.sleep(1.0)
        end = time.monotonic() + 300
        while outcomes_stored(store, m) < 8 and time.monotonic() < end and mission.poll() is None:
            time.sleep(0.2)
        assert mission.poll() is None, mission.communicate()[1][-2000:]
        _sh("ip", "-n", link["vessel"], "link", "set", link["dev"], "down")
        time.sleep(PARTITION_S)
        _sh("ip", "-n", link["vessel"], "link", "set", link["dev"], "up")
        out, err = mission.communicate(timeout=900)
        if case == "waits":
            assert mission.returncode == 0, err[-3000:]
            assert "waiting: no worker answered" in err  # the visible status while partitioned
        else:
            assert mission.returncode != 0 and "--resume" in err, err[-3000:]
            again = _in(link["vessel"], [*MISSION, "--workers", "0", "--store", str(store), "--resume", m,
                                         "--listen", link["ep"]], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                        text=True)
            out, err = again.communicate(timeout=900)
            assert again.returncode == 0, err[-3000:]
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["interactions"] == N
    finally:
        stop_all(workers)
    con = connect(store)
    dets = query(con, f"SELECT interaction_id, count(*) AS n FROM detections WHERE mission_id = '{m}' GROUP BY 1").to_pylist()
    assert sorted(d["interaction_id"] for d in dets) == list(range(1, N + 1)) and {d["n"] for d in dets} == {1}
    ocs = query(con, f"SELECT interaction_id FROM outcomes WHERE mission_id = '{m}' ORDER BY 1").to_pylist()
    assert [o["interaction_id"] for o in ocs] == list(range(1, N + 1))
    got = predictions_by_interaction(store, m)
    assert sorted(got) == sorted(reference) == list(range(1, N + 1))
    assert all(got[i] == reference[i] for i in reference), [i for i in reference if got[i] != reference[i]]
    reruns = query(con, f"SELECT count(*) AS n FROM outcome_reruns WHERE mission_id = '{m}'").to_pylist()[0]["n"]
    print(f"{case}: partition {PARTITION_S:.0f}s, deadline {deadline:.0f}s, summary {summary}, re-run outcomes {reruns}")
