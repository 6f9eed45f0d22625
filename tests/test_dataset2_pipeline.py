"""The paper's Dataset 2 lesson (4.3, 5.4), end to end with real processes and pybullet.

`imrisk up` (router, recorder, predictor serving every mission, two workers); a
Dataset 1 mission (`--perception sampled`) trains the model; then a Dataset 2 mission
(`--perception candidates`: tight σ, biased mean) runs against the same model. Its
detections are flagged out of distribution by the precision test, so the
recommendation is `re-observe` although P(failure) alone looks reassuring — and the
simulated interactions do fail, as all six of the paper's did.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from imrisk.ops.supervisor import Supervisor, UpConfig
from imrisk.schemas import StoreError
from imrisk.schemas.testing import wait_until
from imrisk.storage import connect, query

pytestmark = pytest.mark.integration  # real zenoh sessions or processes


def _components_up(endpoint, names: set[str], timeout_s: float = 120) -> bool:
    """True once each component in `names` published its health on the bus."""
    import json

    from imrisk.schemas.keys import health_key
    from imrisk.schemas.transport.bus import Bus, BusConfig

    seen: set[str] = set()
    with Bus.open(BusConfig(mode="client", connect=(endpoint,)), component="test") as bus:
        bus.declare(bus.session.declare_subscriber(
            health_key(), lambda s: seen.add(str(json.loads(s.payload.to_bytes()).get("component")))))
        return wait_until(lambda: names <= seen, timeout_s)


def _stored(store, mission: str) -> int:
    try:
        return query(connect(store), f"SELECT count(*) AS n FROM predictions p JOIN outcomes o "
                                     f"USING (mission_id, interaction_id) WHERE p.mission_id = '{mission}'"
                     ).to_pylist()[0]["n"]
    except StoreError:  # no store yet
        return 0


def _mission(endpoint, mission_id, *args):
    r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--connect", endpoint,
                        "--workers", "0", "--in-flight", "2", "--mission-id", mission_id, "--json", "--no-progress",
                        *args], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]


@pytest.mark.slow
def test_a_model_trained_on_dataset1_flags_dataset2_detections_and_advises_re_observe(tmp_path, endpoint):
    store = tmp_path / "store"
    sup = Supervisor(UpConfig(listen=endpoint, store=str(store), workers=2, mission=None)).start()
    try:
        assert _components_up(endpoint, {"recorder", "predictor", "sim1", "sim2"}), "the pipeline came up"
        _mission(endpoint, "m-d1", "--interactions", "300", "--seed", "11")
        _mission(endpoint, "m-d2", "--interactions", "12", "--seed", "12", "--perception", "candidates")
        # stored: every prediction with its outcome (the recorder flushes every 0.5 s); waited on, not slept
        assert wait_until(lambda: _stored(store, "m-d1") == 300 and _stored(store, "m-d2") == 12, 120), \
            (_stored(store, "m-d1"), _stored(store, "m-d2"))
    finally:
        sup.stop()
    con = connect(store)
    rows = {m: query(con, f"""
        SELECT p.interaction_id, p.ood_flag, p.recommendation, p.reason, p.p_failure, o.success
        FROM predictions p JOIN outcomes o USING (mission_id, interaction_id)
        WHERE p.mission_id = '{m}' ORDER BY 1""").to_pylist() for m in ("m-d1", "m-d2")}
    d1 = [r for r in rows["m-d1"] if r["interaction_id"] > 100]  # both OOD tests defined by then
    d2 = rows["m-d2"]
    assert len(d1) == 200 and len(d2) == 12
    d1_rate = sum(r["ood_flag"] for r in d1) / len(d1)
    assert d1_rate <= 0.03  # in distribution: rarely flagged (measured 0.5-1.4 % in tests/test_model_ood.py)
    assert all(r["ood_flag"] and "precision test" in r["reason"] and r["recommendation"] == "re-observe" for r in d2)
    # what the flag protects against: tasks that fail although the detector looks precise
    failed = sum(not r["success"] for r in d2)
    assert failed >= 10
