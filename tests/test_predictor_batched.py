"""The predictor's batched fold (issue #17): a backlog taken from its inbox in batches is
folded in arrival order by the same PredictorCore, so it publishes the core's predictions
bit for bit — and each stream's output of a batch as one multi-row payload."""

from __future__ import annotations

from dataclasses import fields, replace

from imrisk.consumers.core.predictor import PredictorCore
from imrisk.consumers.services.predictor_service import PredictorService
from imrisk.schemas import decode
from imrisk.schemas.memory_bus import MemoryBus
from imrisk.schemas.testing import example_events

from model_support import eq8_stream

M = "m-batch"
N = 300


def _events():
    ex = example_events(M)
    dets, outs = [], []
    for i, (sigma, y) in enumerate(eq8_stream(N, seed=5), start=1):
        dets.append(replace(ex["detection"], interaction_id=i, sigma=tuple(float(s) for s in sigma)))
        outs.append(replace(ex["outcome"], interaction_id=i, success=bool(y),
                            failure_mode="none" if y else "missed_grasp"))
    return dets, outs


def _fields(p):
    """Every field of a Prediction but the publisher's stamp (source, seq, t_ns)."""
    return tuple(getattr(p, f.name) for f in fields(p) if f.name not in ("source", "seq", "t_ns"))


def test_a_backlog_folded_in_batches_publishes_the_cores_predictions_bit_for_bit_in_multi_row_payloads():
    dets, outs = _events()
    core = PredictorCore("prequential")
    cam_src, sim_src = "cam-1", "sim-1"
    want = []
    for i, (d, o) in enumerate(zip(dets, outs), start=1):  # as the publishers stamp them
        d = replace(d, source=cam_src, seq=i)
        o = replace(o, source=sim_src, seq=i)
        want += [_fields(ev) for ev in core.on_event(d) + core.on_event(o) if ev.KIND == "prediction"]
    assert len(want) == N  # every interaction predicted once
    payloads = []
    with MemoryBus("predictor") as bus:
        bus.subscribe(f"imrisk/{M}/prediction/*", None, inbox=lambda sub, p, k: payloads.append(p))
        svc = PredictorService(bus, mission_id=M, protocol="prequential").start()
        try:
            cam, sim = bus.publisher(M, "detection", cam_src), bus.publisher(M, "outcome", sim_src)
            with svc._lock:  # the fold thread waits for the core: the backlog piles up in the inbox
                for d, o in zip(dets, outs):
                    cam.put(d)
                    sim.put(o)
            assert svc.wait_idle(timeout_s=120)
        finally:
            svc.close(final_metrics=False)
    rows = [decode(p, "prediction") for p in payloads]
    got = [p for r in rows for p in r]
    assert [_fields(p) for p in got] == want  # bit for bit: floats compared with ==
    assert [p.seq for p in got] == list(range(1, N + 1))
    assert max(len(r) for r in rows) > 1  # a batch's predictions went out as one payload
    assert sum(len(r) for r in rows) == N


def test_a_payload_that_finds_the_predictor_idle_is_folded_on_its_receive_thread_and_in_order_with_a_backlog():
    """inline (the default): an idle predictor folds a payload on the thread that received
    it (one hand-off fewer); while the core is busy payloads wait in the inbox for the fold
    thread. Both ways the core's predictions come out bit for bit, in arrival order."""
    import threading

    dets, outs = _events()
    core = PredictorCore("prequential")
    want = []
    for i, (d, o) in enumerate(zip(dets, outs), start=1):
        d, o = replace(d, source="cam-1", seq=i), replace(o, source="sim-1", seq=i)
        want += [_fields(ev) for ev in core.on_event(d) + core.on_event(o) if ev.KIND == "prediction"]
    payloads, threads = [], set()
    with MemoryBus("predictor") as bus:  # a synchronous carrier: the receive thread is the putter's
        bus.subscribe(f"imrisk/{M}/prediction/*", None, inbox=lambda sub, p, k: payloads.append(p))
        svc = PredictorService(bus, mission_id=M, protocol="prequential").start()
        fold = svc.core.on_event
        svc.core.on_event = lambda ev, **kw: (threads.add(threading.current_thread().name), fold(ev, **kw))[1]
        try:
            cam, sim = bus.publisher(M, "detection", "cam-1"), bus.publisher(M, "outcome", "sim-1")
            for k, (d, o) in enumerate(zip(dets, outs)):
                if k % 50 < 25:  # idle: folded here, on this thread (unless a tick holds the core just then)
                    cam.put(d)
                    sim.put(o)
                else:
                    with svc._lock:  # busy: into the inbox, for the fold thread
                        cam.put(d)
                        sim.put(o)
                    assert svc.wait_idle(timeout_s=60)
        finally:
            svc.close(final_metrics=False)
    got = [p for pl in payloads for p in decode(pl, "prediction")]
    assert [_fields(p) for p in got] == want
    assert [p.seq for p in got] == list(range(1, N + 1))
    assert threads == {threading.current_thread().name, "predictor-fold"}
