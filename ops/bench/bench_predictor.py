"""Predictor throughput on one core: interactions per CPU-second, batched vs one event at a time.

In one process, a backlog of ``--n`` interactions (a Detection and its Outcome each, as
pre-encoded payloads; live protocol) is handed to the predictor as zenoh's callback
would hand it, and the clock runs until every Prediction is published (encoded, cached,
put on a zenoh session with no subscriber):

- ``one_by_one`` (the baseline: the pre-#17 path): each payload through `Intake.feed`
  (`codec.decode`), each event through `PredictorCore.on_event`, each output event
  encoded by `codec.encode` and published as its own payload;
- ``batched`` (`PredictorService` now): payloads queued, the fold thread takes up to 256
  at a time through `feed_many` (columnar), folds them in the same order and publishes
  each stream's output as one payload (`columnar.encode`).

- ``core_only``: `PredictorCore.on_event` alone over events decoded beforehand (the
  ceiling the model and its bookkeeping set, whatever the codec does).

Both fold the same events in the same order, so the published probabilities must be
equal bit for bit: checked (p_success, p_failure, p_success_calibrated, ood_score,
expected_cost, model_version per interaction) before any figure is printed.

The process settles its heap first (`ops/heap.py`: start-up state frozen out of the
collector), as `imrisk predictor` does once it is ready, so no path pays for full
collections that walk the imports.

``--rows K``: the backlog comes as payloads of K Detections then their K Outcomes (as a
farm's workers batching K send it); every path folds that same order.

``--repeat K``: the three paths run K times, alternated; each path's best run is reported
(the least disturbed one: on a shared machine the same code swings by a third from run to
run), with its median and every run's figure; bit for bit is checked on every run.

    python -m imrisk.ops.bench.bench_predictor [--n 5000] [--rows 1] [--repeat 1] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

M = "m-pbench"
FIELDS = ("p_success", "p_failure", "p_success_calibrated", "ood_score", "expected_cost", "model_version", "status")


def _payloads(n: int, seed: int = 0, rows: int = 1) -> list[tuple[bytes, str]]:
    """Per block of ``rows`` interactions: a payload of their Detections, then one of their
    Outcomes (``rows=1``: a Detection and its Outcome, one event a payload)."""
    from imrisk.schemas import encode
    from imrisk.schemas.keys import event_key
    from imrisk.schemas.testing import example_events
    from imrisk.schemas.vocabulary import S_EQ8

    ex = example_events(M)
    rng = np.random.default_rng(seed)
    sig = np.abs(rng.normal(0, 1, (n, 6))) * np.array(S_EQ8)
    out = []
    dk, ok = event_key(M, "detection", "cam-1"), event_key(M, "outcome", "sim-1")
    for lo in range(1, n + 1, rows):
        ids = range(lo, min(n, lo + rows - 1) + 1)
        ds = [replace(ex["detection"], source="cam-1", seq=i, interaction_id=i, covariance=None,
                      sigma=tuple(float(x) for x in sig[i - 1])) for i in ids]
        os_ = [replace(ex["outcome"], source="sim-1", seq=i, interaction_id=i, success=bool(sig[i - 1].sum() < 0.12))
               for i in ids]
        out += [(encode(ds if rows > 1 else ds[0]), dk), (encode(os_ if rows > 1 else os_[0]), ok)]
    return out


class _Sink:
    """Captures what a publisher puts (to compare), instead of a subscriber."""

    def __init__(self):
        self.preds: dict[int, tuple] = {}

    def take(self, payload: bytes) -> None:
        from imrisk.schemas import decode
        for e in decode(payload):
            if e.KIND == "prediction":
                self.preds[e.interaction_id] = tuple(getattr(e, f) for f in FIELDS)


def one_by_one(items, n_int: int, bus, sink: _Sink) -> dict:
    import zenoh

    from imrisk.consumers.core.predictor import PredictorCore
    from imrisk.schemas import codec
    from imrisk.schemas.intake import Intake
    from imrisk.schemas.transport.bus import PayloadCache

    core = PredictorCore("live", metrics_every=10**9)
    intake = Intake(lambda ev, key: None, component="bench")
    pubs: dict = {}
    seqs: dict = {}
    caches: dict = {}
    sent = []
    c0, t0 = time.process_time(), time.perf_counter()
    for payload, key in items:
        for ev in intake.feed(payload, key):
            for out in core.on_event(ev):
                k = f"imrisk/{out.mission_id}/{out.KIND}/gnb-bench"
                p = pubs.get(k)
                if p is None:
                    p = pubs[k] = bus.session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
                    caches[k] = PayloadCache()
                s = seqs[k] = seqs.get(k, 0) + 1
                data = codec.encode(replace(out, source="gnb-bench", seq=s))
                caches[k].add(s, s, data)
                p.put(data)
                sent.append(data)
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    for d in sent:
        sink.take(d)
    for p in pubs.values():
        p.undeclare()
    return {"interactions": n_int, "cpu_s": round(cpu, 3), "wall_s": round(wall, 3),
            "interactions_per_cpu_s": round(n_int / cpu), "payloads_published": len(sent)}


def batched(items, n_int: int, bus, sink: _Sink) -> dict:
    from imrisk.consumers.services.predictor_service import PredictorService

    svc = PredictorService(bus, mission_id=M, protocol="live", metrics_every=10**9, recover=False,
                           source="gnb-bench", metrics_interval_s=10**9)
    sent = []
    orig = svc._publish

    def capture(events):
        before = {k: len(p.cache._items) for k, p in bus._publishers.items()}
        orig(events)
        for k, p in bus._publishers.items():
            sent.extend(x[2] for x in list(p.cache._items)[before.get(k, 0):])
    svc._publish = capture
    c0, t0 = time.process_time(), time.perf_counter()
    svc.start()
    subs = {s.key_expr.split("/")[2]: s for s in svc.subscribers}
    with svc._cv:  # the backlog, as the subscribers' receive threads queue it (admitted)
        for payload, key in items:
            sub = subs[key.split("/")[2]]
            sub.admit(key, len(payload))
            svc._inbox.append((sub, payload, key))
            svc._inbox_bytes += len(payload)
        svc._cv.notify_all()
    while svc.core.counts["predicted"] < n_int or svc._inbox or svc._busy.is_set():
        time.sleep(0.01)  # (this poll is the bench's, not the service's: rarely, so it costs ~nothing)
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    svc.close(final_metrics=False)
    for d in sent:
        sink.take(d)
    return {"interactions": n_int, "cpu_s": round(cpu, 3), "wall_s": round(wall, 3),
            "interactions_per_cpu_s": round(n_int / cpu), "payloads_published": len(sent)}


def core_only(items, n_int: int) -> dict:
    """The ceiling: PredictorCore.on_event alone over events decoded beforehand."""
    from imrisk.consumers.core.predictor import PredictorCore
    from imrisk.schemas import decode

    evs = [e for p, _ in items for e in decode(p)]
    core = PredictorCore("live", metrics_every=10**9)
    c0 = time.process_time()
    for ev in evs:
        core.on_event(ev)
    cpu = time.process_time() - c0
    return {"interactions": n_int, "cpu_s": round(cpu, 3), "interactions_per_cpu_s": round(n_int / cpu)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_predictor", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000, help="interactions (default 5000)")
    ap.add_argument("--rows", type=int, default=1,
                    help="events a payload: K Detections, then their K Outcomes (default 1; a farm's workers batch)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="run the three paths this many times, alternated; report each path's best and median "
                         "(default 1; on a shared machine the best is the least disturbed run)")
    ap.add_argument("--quick", action="store_true", help="--n 1500")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    n = 1500 if args.quick else args.n
    if n < 1:
        ap.error(f"--n={n}: must be >= 1")
    if args.rows < 1:
        ap.error(f"--rows={args.rows}: must be >= 1")
    if args.repeat < 1:
        ap.error(f"--repeat={args.repeat}: must be >= 1")
    from imrisk.ops import heap
    from imrisk.schemas.transport.bus import Bus, BusConfig

    items = _payloads(n, rows=args.rows)
    heap.settle()  # as `imrisk predictor` does once started (ops/heap.py), for every path alike
    runs: dict[str, list[dict]] = {"one_by_one": [], "batched": [], "core_only": []}
    equal = True
    for _ in range(args.repeat):  # the paths alternate, so a slow spell of the machine hits them alike
        sinks = {"one_by_one": _Sink(), "batched": _Sink()}
        with Bus.open(BusConfig(), component="pbench") as bus:
            runs["one_by_one"].append(one_by_one(items, n, bus, sinks["one_by_one"]))
        with Bus.open(BusConfig(), component="pbench") as bus:
            runs["batched"].append(batched(items, n, bus, sinks["batched"]))
        runs["core_only"].append(core_only(items, n))
        a, b = sinks["one_by_one"].preds, sinks["batched"].preds
        equal = equal and len(a) == n and a == b
    res: dict = {"n": n, "rows": args.rows, "repeat": args.repeat}
    for k, rs in runs.items():
        rates = sorted(r["interactions_per_cpu_s"] for r in rs)
        res[k] = max(rs, key=lambda r: r["interactions_per_cpu_s"])  # the best run, whole
        if args.repeat > 1:
            res[k] = {**res[k], "median_interactions_per_cpu_s": rates[len(rates) // 2], "runs": rates}
    res["predictions_equal_bit_for_bit"] = equal
    res["speedup_cpu"] = round(res["one_by_one"]["cpu_s"] / res["batched"]["cpu_s"], 2)
    if args.json:
        print(json.dumps(res))
    else:
        if args.repeat > 1:
            print(f"best of {args.repeat} alternated runs (median and every run after it):")
        for k in ("one_by_one", "batched", "core_only"):
            print(f"{k:11s} {json.dumps(res[k])}")
        print(f"published probabilities equal bit for bit: {res['predictions_equal_bit_for_bit']}"
              f"{' (every run)' if args.repeat > 1 else ''}; CPU speed-up {res['speedup_cpu']}x"
              f"{' (best against best)' if args.repeat > 1 else ''}")
    return 0 if res["predictions_equal_bit_for_bit"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
