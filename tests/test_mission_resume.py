"""`imrisk mission run --resume` after the mission process is killed (issue #18, item 5).

An embedded mission (router, recorder, predictor in one process; two pybullet workers) is
SIGKILLed with its whole process group once some outcomes are stored; `--resume` on the
same store finishes it. Then every interaction is stored once (one detection, one
outcome row in `outcomes`), and every Prediction equals the one of an undisturbed run of
the same mission.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from imrisk.storage import connect, query
from store_support import outcomes_stored, predictions_by_interaction

pytestmark = [pytest.mark.integration, pytest.mark.slow]

N = 30
CLI = [sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--interactions", str(N), "--seed", "5",
       "--workers", "2", "--json", "--no-progress"]


def test_a_killed_mission_resumes_and_every_interaction_is_stored_once_with_undisturbed_predictions(tmp_path, endpoint):
    ref = subprocess.run([*CLI, "--store", str(tmp_path / "ref"), "--mission-id", "m-ref", "--listen", endpoint],
                         capture_output=True, text=True, timeout=600)
    assert ref.returncode == 0, ref.stderr[-2000:]
    store, m = tmp_path / "store", "m-resume"
    first = subprocess.Popen([*CLI, "--store", str(store), "--mission-id", m, "--listen", endpoint],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        end = time.monotonic() + 300
        while outcomes_stored(store, m) < 10 and time.monotonic() < end and first.poll() is None:
            time.sleep(0.2)
        assert first.poll() is None, "the first run ended before it could be killed"
        os.killpg(first.pid, signal.SIGKILL)  # the mission process and its workers
    finally:
        first.wait(timeout=30)
    killed_at = outcomes_stored(store, m)
    assert 10 <= killed_at < N
    again = subprocess.run([*CLI, "--store", str(store), "--resume", m, "--listen", endpoint],
                           capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    summary = json.loads(again.stdout.strip().splitlines()[-1])
    assert summary["interactions"] == N
    assert summary["resumed"]["outcomes_stored"] >= killed_at - 2  # (a compaction may lag)
    con = connect(store)
    dets = query(con, f"SELECT interaction_id, count(*) AS n FROM detections WHERE mission_id = '{m}' GROUP BY 1").to_pylist()
    assert sorted(d["interaction_id"] for d in dets) == list(range(1, N + 1)) and {d["n"] for d in dets} == {1}
    ocs = query(con, f"SELECT interaction_id FROM outcomes WHERE mission_id = '{m}' ORDER BY 1").to_pylist()
    assert [o["interaction_id"] for o in ocs] == list(range(1, N + 1))
    got, want = predictions_by_interaction(store, m), predictions_by_interaction(tmp_path / "ref", "m-ref")
    assert sorted(got) == sorted(want) == list(range(1, N + 1))
    assert all(got[i] == want[i] and len(want[i]) == 1 for i in want), {i: (got[i], want[i]) for i in want if got[i] != want[i]}
    print(f"killed with {killed_at} outcomes stored; resumed: {summary['resumed']}")
