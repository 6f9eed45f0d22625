"""schemas/README.md tells the truth: every column is documented, and its client runs as written."""

from __future__ import annotations

import pytest
import re
import subprocess
import sys
from pathlib import Path

from imrisk.schemas import EVENT_KINDS, Prediction, arrow_schema
from imrisk.schemas.testing import wait_until
from imrisk.schemas.transport.bus import Bus, BusConfig

pytestmark = pytest.mark.integration  # real zenoh sessions or processes

README = Path(__file__).resolve().parents[1] / "schemas" / "README.md"


def _client_code() -> str:
    text = README.read_text()
    return re.search(r"## A complete client.*?```python\n(.*?)```", text, re.S).group(1)


def test_every_column_of_every_kind_is_documented():
    text = README.read_text()
    for kind in EVENT_KINDS:
        assert f"`{kind}`" in text, kind
        for name in arrow_schema(kind).names:
            base = name
            for prefix in ("est_", "end_", "desired_", "true_"):
                if name.startswith(prefix) and kind in ("detection", "outcome"):
                    base = None if prefix != "est_" else name
            if base is None:
                continue  # end_*/desired_*/true_* documented as a group
            assert base in text, (kind, name)


def _rejections_code() -> str:
    text = README.read_text()
    return re.search(r"## Seeing your own rejections.*?```python\n(.*?)```", text, re.S).group(1)


@pytest.mark.slow
def test_readme_clients_run_300_loops_see_their_dead_letter_and_the_held_alert(tmp_path, endpoint):
    """The README's two clients, run as written (zenoh + pyarrow only) against a real
    recorder and predictor: 300 Detection → Prediction → Outcome loops with real-style
    Outcomes, then a malformed Outcome (its DeadLetter comes back), the next Detection
    held (its Alert names the awaited interaction), the Outcome sent right. The store then
    holds every event exactly once."""
    from imrisk.consumers.services.predictor_service import PredictorService
    from imrisk.consumers.services.recorder import Recorder
    from imrisk.storage import connect, query

    client, rejections = tmp_path / "client.py", tmp_path / "rejections.py"
    client.write_text(_client_code())
    rejections.write_text(_rejections_code())
    store = tmp_path / "store"
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="recorder") as bus:
        rec = Recorder(bus, store, flush_ms=100).start()
        pred = PredictorService(bus, mission_id="m-demo", hold_alert_s=1.0).start()
        try:
            proc = subprocess.run([sys.executable, str(client), endpoint, "m-demo", "300"], capture_output=True,
                                  text=True, timeout=600)
            assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
            lines = proc.stdout.splitlines()
            assert len(lines) == 300 and lines[0].startswith("interaction 1: status=untrained")
            assert "status=ok" in lines[-1]
            proc = subprocess.run([sys.executable, str(rejections), endpoint, "m-demo", "301"], capture_output=True,
                                  text=True, timeout=300)
            assert proc.returncode == 0, proc.stdout + proc.stderr
            out = proc.stdout
            assert "rejected: reason=out_of_range field=failure_mode value='failed'" in out
            assert "waiting for the outcome of interaction 301" in out
            assert pred.wait_idle(30)
            rec.flush()
            assert wait_until(lambda: rec.stats().get("intake.in.outcome", 0) == 302, 20)
            rec.flush()
        finally:
            pred.close(final_metrics=False)
            rec.close()
    print(out)
    con = connect(store, dedupe=False)  # raw rows: a duplicate would show
    n = {v: query(con, f"SELECT count(*) AS n, count(DISTINCT (source, seq)) AS d FROM {v} "
                       "WHERE mission_id = 'm-demo'").to_pylist()[0] for v in ("detections", "outcomes", "predictions")}
    assert n == {"detections": {"n": 302, "d": 302}, "outcomes": {"n": 302, "d": 302},
                 "predictions": {"n": 302, "d": 302}}, n
    assert query(con, "SELECT count(*) AS n FROM outcomes WHERE fa_distance_m IS NULL AND end_x_m IS NULL "
                      "AND sim_steps IS NULL AND reported_by = 'operator'").to_pylist()[0]["n"] == 302
    dl = query(con, "SELECT reason, field_name, key_expr FROM deadletters").to_pylist()
    assert dl == [{"reason": "out_of_range", "field_name": "failure_mode",
                   "key_expr": "imrisk/m-demo/outcome/vessel-ops-1"}]
    held = query(con, "SELECT interaction_id, value FROM alerts WHERE alert_kind = 'held'").to_pylist()
    assert held == [{"interaction_id": 302, "value": 301.0}]
    # exactly the outcomes before each interaction were learned for its prediction
    versions = query(con, "SELECT interaction_id, model_version FROM predictions ORDER BY interaction_id").to_pylist()
    assert [r["model_version"] for r in versions] == list(range(302))


def test_readme_client_publishes_a_detection_and_reads_its_prediction(tmp_path, endpoint):
    """The example, run as written, against a subscriber built with imrisk that answers."""
    script = tmp_path / "client.py"
    script.write_text(_client_code())
    received = []
    with Bus.open(BusConfig(listen=(endpoint,)), component="answerer") as bus:
        pub = bus.publisher("m-demo", "prediction", "predictor-test")

        def answer(det, key):
            received.append(det)
            pub.put(Prediction(mission_id=det.mission_id, interaction_id=det.interaction_id,
                               detection_source=det.source, detection_seq=det.seq, model_key=det.model_key,
                               model_version=0, status="untrained", recommendation="re-observe",
                               reason="no outcome learned yet"))

        sub = bus.subscribe("imrisk/m-demo/detection/*", answer)
        proc = subprocess.run([sys.executable, str(script), endpoint, "m-demo", "1"], capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert "status=untrained" in proc.stdout
        assert sub.counters["rejects"] == 0
        (det,) = received
        assert det.source == "vessel-perception-1" and det.sigma[4] == 0.02 and det.model_key == "pump-part/pick-place/rov-arm-1"
        assert det.schema_version == 2 and det.sensor_t_ns is None
