"""The predictor folds a backlog in batches: the same Predictions, bit for bit, as the core
one event at a time, published as multi-row payloads that every reader takes row by row."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pyarrow as pa
import pytest

from imrisk.consumers.core.predictor import PredictorCore
from imrisk.consumers.services.predictor_service import PredictorService
from imrisk.schemas import encode
from imrisk.schemas.keys import event_key
from imrisk.schemas.testing import example_events, wait_until
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.vocabulary import S_EQ8

pytestmark = pytest.mark.integration

M = "m-batch"
N = 300


def _events():
    ex = example_events(M)
    rng = np.random.default_rng(3)
    sig = np.abs(rng.normal(0, 1, (N, 6))) * np.array(S_EQ8)
    out = []
    for i in range(1, N + 1):
        out.append(replace(ex["detection"], source="cam-1", seq=i, interaction_id=i, covariance=None,
                           sigma=tuple(float(x) for x in sig[i - 1])))
        out.append(replace(ex["outcome"], source="sim-1", seq=i, interaction_id=i, success=bool(sig[i - 1].sum() < 0.12)))
    return out


def test_a_backlog_is_folded_in_batches_with_the_same_predictions_as_one_by_one(endpoint):
    events = _events()
    ref = PredictorCore("live")
    want = {}
    for ev in events:
        for out in ref.on_event(ev):
            if out.KIND == "prediction":
                want[out.interaction_id] = (out.p_success, out.p_failure, out.p_success_calibrated, out.model_version)
    got: dict[int, tuple] = {}
    rows_per_payload: list[int] = []

    def on_raw(sample):
        rows_per_payload.append(pa.ipc.open_stream(sample.payload.to_bytes()).read_all().num_rows)

    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="pred") as a, \
            Bus.open(BusConfig(mode="client", connect=(endpoint,)), component="reader") as b:
        b.subscribe(f"imrisk/{M}/prediction/*", lambda p, key: got.__setitem__(
            p.interaction_id, (p.p_success, p.p_failure, p.p_success_calibrated, p.model_version)))
        b.declare(b.session.declare_subscriber(f"imrisk/{M}/prediction/*", on_raw))
        svc = PredictorService(a, mission_id=M, protocol="live", recover=False)
        # the backlog a busy predictor finds: queued as zenoh's callback queues payloads
        svc._inbox.extend((encode(ev), event_key(M, ev.KIND, ev.source)) for ev in events)
        time.sleep(0.5)
        svc.start()
        assert wait_until(lambda: len(got) == N, 30), len(got)
        svc.close(final_metrics=False)
    assert got == want
    assert sum(rows_per_payload) == N and max(rows_per_payload) > 1
    c = svc.counters()
    assert c["in.detection"] == N and c["in.outcome"] == N and c["predicted"] == N
