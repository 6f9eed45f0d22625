"""`imrisk outcome`: an operator's report reaches the predictor and the store, as a real
(v2) Outcome with no simulation fields; bad flags exit 2 naming the flag."""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import replace

import pytest

from imrisk.consumers.services.predictor_service import PredictorService
from imrisk.consumers.services.recorder import Recorder
from imrisk.schemas.testing import example_events, wait_until
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.storage import connect, query

pytestmark = pytest.mark.integration

M = "m-op"


def _outcome(endpoint, *args):
    return subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "outcome", "--mission", M, "--connect", endpoint,
                           *args], capture_output=True, text=True, timeout=60)


def test_an_operator_outcome_is_learned_and_stored_with_its_note(tmp_path, endpoint):
    store = tmp_path / "store"
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="recorder") as bus:
        rec = Recorder(bus, store, flush_ms=50).start()
        pred = PredictorService(bus, mission_id=M).start()
        try:
            time.sleep(0.3)
            det = example_events(M)["detection"]
            pub = bus.publisher(M, "detection", "cam-1")
            for i in (1, 2):
                pub.put(replace(det, interaction_id=i))
            r = _outcome(endpoint, "--interaction", "1", "--failure", "--mode", "dropped", "--note", "slipped at lift",
                         "--confirm")
            assert r.returncode == 0, r.stdout + r.stderr
            assert "stored by the recorder" in r.stdout
            # an explicit source continues its own seq from the store: 1, then 2
            r = _outcome(endpoint, "--interaction", "2", "--success", "--source", "arm-ctl", "--reported-by", "arm",
                         "--confirm")
            assert r.returncode == 0 and " seq 1" in r.stdout, r.stdout + r.stderr
            r = _outcome(endpoint, "--interaction", "3", "--failure", "--source", "arm-ctl", "--confirm")
            assert r.returncode == 0 and " seq 2" in r.stdout, r.stdout + r.stderr
            assert wait_until(lambda: pred.core.counts["learned"] == 2, 10)
            rec.flush()
        finally:
            pred.close(final_metrics=False)
            rec.close()
    rows = query(connect(store), "SELECT source, seq, interaction_id, success, failure_mode, note, reported_by, "
                                 "fa_distance_m, end_x_m, sim_steps FROM outcomes ORDER BY interaction_id").to_pylist()
    assert [(r["interaction_id"], r["success"], r["failure_mode"], r["note"], r["reported_by"]) for r in rows] == [
        (1, False, "dropped", "slipped at lift", "operator"), (2, True, "none", None, "arm"),
        (3, False, "unknown", None, "operator")]
    assert rows[0]["source"].startswith("operator-") and rows[0]["seq"] == 1
    assert all(r["fa_distance_m"] is None and r["end_x_m"] is None and r["sim_steps"] is None for r in rows)


@pytest.mark.parametrize("args, flag", [
    (["--interaction", "0", "--success"], "--interaction"),
    (["--interaction", "1", "--success", "--mode", "dropped"], "--mode"),
    (["--interaction", "1", "--failure", "--seq", "3"], "--seq"),
    (["--interaction", "1", "--failure", "--source", "a/b"], "--source"),
])
def test_bad_flags_exit_2_naming_the_flag(args, flag):
    r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "outcome", "--mission", M, "--wait-s", "0", *args],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and flag in r.stderr, r.stderr


def test_a_mode_outside_the_vocabulary_is_refused():
    r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "outcome", "--mission", M, "--interaction", "1",
                        "--failure", "--mode", "failed"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "invalid choice: 'failed'" in r.stderr
