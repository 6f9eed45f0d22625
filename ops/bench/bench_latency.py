"""Benchmark: Detection → Prediction latency on loopback, beside a raw zenoh round trip.

Two sessions in one process linked over tcp/127.0.0.1 (the predictor's session and a
"vessel" session). Blocks of 100 Detections alternate between the predictor's default
(a payload that finds it idle is folded on its receive thread) and ``inline=False`` (every
payload handed to the fold thread), so the gain is a same-run comparison. Baseline: the vessel puts a payload of a Detection's size and an
echo on the other session puts it back — the bus's own round trip. Ours: the vessel
publishes a Detection (encode + validate) and waits for its Prediction (decode,
validate, GNB predict, decision, encode) — the same two hops plus imrisk's work.
The model is trained on 200 outcomes first (live protocol: predict at once), after the
predictor has started and settled its heap as `imrisk predictor` does (`ops/heap.py`; the
pause of a full collection is measured before and after).

``cpu_us_per_event``: the CPU each stage of the inline round trips took on its own thread
(``time.thread_time`` around the vessel's put, the predictor's intake, core and publish,
and the vessel's intake of the Prediction), beside the same core's CPU an event in a warm
loop over events decoded beforehand (``core_warm_loop``) and with 0.5 ms idle between
them (``core_idle_between``): on the latency path an event finds the caches cold, and the
same Python costs about twice what a throughput loop measures.

    python -m imrisk.ops.bench.bench_latency [--n 2000] [--json]
"""

from __future__ import annotations

import argparse
import json
import threading
import time

import numpy as np

from imrisk.ops.bench.common import pct
from imrisk.schemas.vocabulary import S_EQ8

STAGES = ("vessel put", "predictor intake", "predictor core", "predictor publish", "vessel intake")


class _StageCpu:
    """CPU seconds a stage took on its own thread, summed while ``on`` (bench-only wrappers)."""

    def __init__(self):
        self.on = False
        self.cpu = dict.fromkeys(STAGES, 0.0)
        self.calls = dict.fromkeys(STAGES, 0)
        self._undo = []

    def wrap(self, owner, name: str, stage: str, only=None) -> None:
        f = getattr(owner, name)

        def timed(*a, **kw):
            if not self.on or (only is not None and not only(*a)):
                return f(*a, **kw)
            c = time.thread_time()
            try:
                return f(*a, **kw)
            finally:
                self.cpu[stage] += time.thread_time() - c
                self.calls[stage] += 1
        setattr(owner, name, timed)
        self._undo.append((owner, name, f))

    def restore(self) -> None:
        for owner, name, f in reversed(self._undo):
            setattr(owner, name, f)

    def per_event_us(self, n: int) -> dict:
        return {k: round(v / n * 1e6, 1) for k, v in self.cpu.items()}


def _full_collection_ms() -> float:
    """The pause of one full collection (`gc.collect()`) in this process now, in ms."""
    import gc
    t0 = time.perf_counter()
    gc.collect()
    return (time.perf_counter() - t0) * 1e3


def _core_cpu_us(events, idle_s: float) -> float:
    """CPU a Detection of `PredictorCore.on_event` (its prediction; the outcomes between are
    learned, untimed) over decoded events, after a warm-up of half of them, with ``idle_s``
    of sleep before each Detection (the cold-cache effect)."""
    from imrisk.consumers.core.predictor import PredictorCore
    core = PredictorCore("live", metrics_every=10**9)
    half = len(events) // 2
    for ev in events[:half]:
        core.on_event(ev)
    total, n = 0.0, 0
    for ev in events[half:]:
        if ev.KIND != "detection":
            core.on_event(ev)
            continue
        if idle_s:
            time.sleep(idle_s)
        c = time.thread_time()
        core.on_event(ev)
        total += time.thread_time() - c
        n += 1
    return round(total / n * 1e6, 1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_latency", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="round trips per side (default 2000; ours: n inline, n handed over)")
    ap.add_argument("--quick", action="store_true", help="300 round trips")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    n = 300 if args.quick else args.n

    from imrisk.consumers.services.predictor_service import PredictorService
    from imrisk.ops import heap
    from imrisk.schemas import Detection, Outcome, encode
    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.schemas.testing import XI0, loopback_endpoint

    ep = loopback_endpoint()
    rng = np.random.default_rng(0)
    s = np.array(S_EQ8)

    def det(i):
        return Detection(mission_id="m-bench", interaction_id=i, object_key="pump", task_key="pnp", config_key="sim",
                         estimated_pose=XI0, sigma=tuple(float(x) for x in np.abs(rng.normal(0, s))))

    with Bus.open(BusConfig(mode="router", listen=(ep,)), "bench-pred") as a, \
         Bus.open(BusConfig(connect=(ep,)), "bench-vessel") as b:
        # --- baseline: raw zenoh echo of a Detection-sized payload
        from dataclasses import replace
        size = len(encode(replace(det(1), source="perception-bench", seq=1)))
        got = threading.Event()
        a.declare(a.session.declare_subscriber("bench/ping", lambda smp: a.session.put("bench/pong", smp.payload)))
        b.declare(b.session.declare_subscriber("bench/pong", lambda smp: got.set()))
        time.sleep(0.5)
        raw = []
        payload = bytes(size)
        for _ in range(n):
            got.clear()
            t0 = time.perf_counter()
            b.session.put("bench/ping", payload)
            got.wait(5)
            raw.append(time.perf_counter() - t0)
        # --- ours: detection -> prediction through the predictor
        svc = PredictorService(a, mission_id="m-bench", protocol="live", metrics_every=10**9).start()
        gc_ms = {"before": _full_collection_ms()}  # what a full collection costs this process
        heap.settle()  # as `imrisk predictor` does once started (ops/heap.py)
        opub = b.publisher("m-bench", "outcome", "sim-bench")
        dpub = b.publisher("m-bench", "detection", "perception-bench")
        for i in range(1, 201):
            dpub.put(det(i))
            opub.put(Outcome(mission_id="m-bench", interaction_id=i, success=bool(rng.random() < 0.6),
                             failure_mode="none", fa_distance_m=0.0, end_pose=XI0, desired_pose=XI0, true_start_pose=XI0))
        svc.wait_idle(30)
        arrived: dict[int, float] = {}
        ev = threading.Event()
        b.subscribe("imrisk/m-bench/prediction/*", lambda p, key: (arrived.__setitem__(p.interaction_id, time.perf_counter()), ev.set()))
        time.sleep(0.5)
        # blocks of 100 round trips alternate: folded on the receive thread (the default) or
        # handed to the fold thread (inline=False, the path before) -- a same-run comparison
        from imrisk.consumers.core.predictor import PredictorCore
        from imrisk.schemas.intake import Intake
        stages = _StageCpu()
        stages.wrap(dpub, "put", "vessel put")
        stages.wrap(svc, "_take", "predictor intake")
        stages.wrap(svc, "_publish", "predictor publish")
        stages.wrap(PredictorCore, "on_event", "predictor core", only=lambda core, e: core is svc.core)
        stages.wrap(Intake, "ingest", "vessel intake", only=lambda intake, payload, key: "/prediction/" in key)
        ours, handed = [], []
        try:
            for b0 in range(0, 2 * n, 100):
                svc.inline = (b0 // 100) % 2 == 0
                stages.on = svc.inline
                into = ours if svc.inline else handed
                for i in range(201 + b0, 201 + b0 + 100):
                    ev.clear()
                    d = det(i)
                    t0 = time.perf_counter()
                    dpub.put(d)
                    while i not in arrived and ev.wait(5):
                        ev.clear()
                    into.append(arrived[i] - t0)
        finally:
            stages.on = False
            stages.restore()
        gc_ms["after"] = _full_collection_ms()  # settled, with the training and every round trip's state since
        svc.close(final_metrics=False)
    from imrisk.schemas import decode
    from imrisk.ops.bench.bench_predictor import _payloads
    evs = [e for p, _ in _payloads(2000) for e in decode(p)]  # a Detection and its Outcome each
    warm, idle = _core_cpu_us(evs, 0.0), _core_cpu_us(evs, 0.0005)
    res = {"n": len(ours), "payload_bytes": size,
           "raw_rtt_us": {"p50": pct(raw, 50, 1e6, None), "p99": pct(raw, 99, 1e6, None)},
           "detection_to_prediction_us": {"p50": pct(ours, 50, 1e6, None), "p99": pct(ours, 99, 1e6, None)},
           "handed_to_fold_thread_us": {"p50": pct(handed, 50, 1e6, None), "p99": pct(handed, 99, 1e6, None)}}
    res["cpu_us_per_event"] = {**stages.per_event_us(len(ours)), "core_warm_loop": warm, "core_idle_between": idle}
    res["full_collection_ms"] = {k: round(v, 2) for k, v in gc_ms.items()}
    res["max_us"] = {"raw": round(max(raw) * 1e6), "detection_to_prediction": round(max(ours) * 1e6)}
    res["ratio_p50"] = res["detection_to_prediction_us"]["p50"] / res["raw_rtt_us"]["p50"]
    res["ratio_p99"] = res["detection_to_prediction_us"]["p99"] / res["raw_rtt_us"]["p99"]
    if args.json:
        print(json.dumps(res))
    else:
        print(f"latency over loopback, {n} round trips, {size} B payloads")
        print(f"  raw zenoh round trip       p50 {res['raw_rtt_us']['p50']:8.0f} µs   p99 {res['raw_rtt_us']['p99']:8.0f} µs")
        print(f"  detection -> prediction    p50 {res['detection_to_prediction_us']['p50']:8.0f} µs   "
              f"p99 {res['detection_to_prediction_us']['p99']:8.0f} µs")
        print(f"  ratio (ours / raw)         p50 {res['ratio_p50']:8.2f}x     p99 {res['ratio_p99']:8.2f}x")
        c = res["cpu_us_per_event"]
        print("  CPU an event, each stage on its own thread (inline round trips): "
              + ", ".join(f"{k} {c[k]:.0f} µs" for k in STAGES))
        print(f"  the core's CPU an event in a loop: warm {c['core_warm_loop']:.0f} µs, "
              f"0.5 ms idle between events {c['core_idle_between']:.0f} µs (cold caches)")
        g = res["full_collection_ms"]
        print(f"  slowest round trip: raw {res['max_us']['raw']} µs, ours {res['max_us']['detection_to_prediction']} µs; "
              f"a full collection of this process's heap pauses {g['before']:.1f} ms, "
              f"{g['after']:.1f} ms settled, after the run (ops/heap.py)")
        h = res["handed_to_fold_thread_us"]
        print(f"  (inline=False, same run    p50 {h['p50']:8.0f} µs   p99 {h['p99']:8.0f} µs: the hand-off to the fold thread)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
