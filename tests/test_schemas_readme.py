"""schemas/README.md tells the truth: every column is documented, and its client runs as written."""

from __future__ import annotations

import pytest
import re
import subprocess
import sys
from pathlib import Path

from imrisk.schemas import EVENT_KINDS, Prediction, arrow_schema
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
        proc = subprocess.run([sys.executable, str(script), endpoint, "m-demo"], capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert "status=untrained" in proc.stdout
        assert sub.counters["rejects"] == 0
        (det,) = received
        assert det.source == "vessel-perception-1" and det.sigma[4] == 0.02 and det.model_key == "pump-part/pick-place/panda-sim"
