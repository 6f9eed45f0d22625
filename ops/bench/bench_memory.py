"""Memory: does a long-running predictor stay flat? Python-heap bytes kept per interaction, window by window.

One process: a `PredictorService` on a zenoh router session (loopback) and a producer
session putting a Detection and its Outcome per interaction (live protocol), as fast as
the predictor folds them. ``tracemalloc`` traces from the first interaction; the heap
is read after every tenth of the run, once the predictor is idle and garbage collected.

What is meant to fill, then stay: the bounded windows of the predictor's intakes
(conflict digests: 65,536 events per subscriber; detection claims: 100,000
interactions) and its publisher's cache (64 MiB). What must not grow: the core (its
equal-count Table 2 keeps 3 x 9 B per interaction). Filling the real windows takes
~150,000 interactions (~10 minutes traced here), so they are scaled by ``--scale``
(default 0.05: 3,276 digests, 5,000 claims, 3.2 MiB of cache) and the run is long enough
to pass them all in its first half: the figure to read is the growth per interaction in
the windows after that, the core's ~27 B where a leak would show hundreds. The
producer's publishers keep no cache (``cache_bytes=0``): only the predictor is measured.

    python -m imrisk.ops.bench.bench_memory [--n 20000] [--scale 0.05] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
import tracemalloc

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_memory", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20_000, help="interactions (default 20000)")
    ap.add_argument("--scale", type=float, default=0.05, help="the bounded windows' sizes x this (default 0.05; 1 = as deployed)")
    ap.add_argument("--quick", action="store_true", help="10000 interactions")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    n = 10_000 if args.quick else args.n
    if n < 10:
        ap.error(f"--n={n}: must be >= 10")
    if not (0 < args.scale <= 1):
        ap.error(f"--scale={args.scale}: must be in (0, 1]")

    from imrisk.consumers.services.predictor_service import PredictorService
    from imrisk.schemas import Detection, Outcome
    from imrisk.schemas.transport.bus import CACHE_BYTES, Bus, BusConfig, EventPublisher
    from imrisk.schemas.testing import XI0, loopback_endpoint
    from imrisk.schemas.vocabulary import S_EQ8

    rng = np.random.default_rng(0)
    sig = np.abs(rng.normal(0, 1, (n, 6))) * np.array(S_EQ8)
    ep = loopback_endpoint()
    marks = sorted({max(1, n * k // 10) for k in range(1, 11)})
    rows = []
    t0 = time.perf_counter()
    with Bus.open(BusConfig(mode="router", listen=(ep,)), "bench-predictor") as a, \
         Bus.open(BusConfig(connect=(ep,)), "bench-producer") as b:
        svc = PredictorService(a, mission_id="m-mem", protocol="live", metrics_every=10**9).start()
        windows = {}
        for sub in svc.subscribers:  # the same windows, scaled (they are bounded _Lru dicts)
            sub._digests.limit = windows["digests"] = max(1, int(sub._digests.limit * args.scale))
            sub._claims.limit = windows["claims"] = max(1, int(sub._claims.limit * args.scale))
        windows["cache_bytes"] = int(CACHE_BYTES * args.scale)
        fill = max(windows["claims"], windows["digests"] // 2)  # interactions until every window is full
        cache_full = None  # the interaction at which the predictor's publisher cache was full
        snap, top = None, []
        dpub = EventPublisher(b, "m-mem", "detection", "cam-1", cache_bytes=0)
        opub = EventPublisher(b, "m-mem", "outcome", "sim-1", cache_bytes=0)
        tracemalloc.start(1)
        for i in range(1, n + 1):
            s = tuple(float(x) for x in sig[i - 1])
            dpub.put(Detection(mission_id="m-mem", interaction_id=i, object_key="pump", task_key="pnp",
                               config_key="sim", estimated_pose=XI0, sigma=s))
            opub.put(Outcome(mission_id="m-mem", interaction_id=i, success=bool(sum(s) < 0.12), failure_mode="none",
                             fa_distance_m=0.0, end_pose=XI0, desired_pose=XI0, true_start_pose=XI0))
            for pub in a._publishers.values():  # the predictor's own publishers, once made
                pub.cache.max_bytes = windows["cache_bytes"]
                if cache_full is None and pub.cache.bytes >= 0.9 * windows["cache_bytes"]:
                    cache_full = i
            if i % 1000 == 0 or i in marks:
                svc.wait_idle(120)  # the producer never runs far ahead: the inbox stays small
            if i in marks:
                gc.collect()
                if snap is None and cache_full is not None and i >= max(fill, cache_full):
                    snap = (i, tracemalloc.take_snapshot())  # every window full: what grows from here
                elif i == n and snap is not None:
                    grew = tracemalloc.take_snapshot().compare_to(snap[1], "lineno")[:5]
                    top = [{"where": f"{g.traceback[0].filename.rsplit('/', 2)[-1]}:{g.traceback[0].lineno}",
                            "bytes_per_interaction": round(g.size_diff / (n - snap[0]), 1)} for g in grew]
                rows.append({"interactions": i, "traced_mib": round(tracemalloc.get_traced_memory()[0] / 2**20, 2),
                             "learned": svc.core.counts["learned"]})
                print(f"  {i:>8} interactions  {rows[-1]['traced_mib']:8.1f} MiB traced", file=sys.stderr, flush=True)
        tracemalloc.stop()
        svc.close(final_metrics=False)
    for prev, r in zip(rows, rows[1:]):
        r["bytes_per_interaction"] = round((r["traced_mib"] - prev["traced_mib"]) * 2**20 / (r["interactions"] - prev["interactions"]), 1)
    fill = max(fill, cache_full if cache_full is not None else n)
    tail = [r for prev, r in zip(rows, rows[1:]) if prev["interactions"] >= fill]
    res = {"interactions": n, "scale": args.scale, "bounded": windows, "full_after": fill,
           "wall_s": round(time.perf_counter() - t0, 1), "windows": rows, "top_growth_after_fill": top,
           "after_fill_bytes_per_interaction": (round(sum(r["bytes_per_interaction"] for r in tail) / len(tail), 1)
                                                if tail else None)}
    if args.json:
        print(json.dumps(res))
    else:
        print(f"predictor memory over {n} interactions ({res['wall_s']} s)")
        for r in rows:
            print(f"  {r['interactions']:>8}  {r['traced_mib']:8.1f} MiB  "
                  f"{r.get('bytes_per_interaction', float('nan')):8.1f} B/interaction since the last line")
        print(f"  bounded windows (x{args.scale}): {windows}; all full after ~{fill} interactions")
        if tail:
            print(f"  after that: {res['after_fill_bytes_per_interaction']} B/interaction kept "
                  f"(mean of {len(tail)} lines)")
            for g in top:
                print(f"    {g['bytes_per_interaction']:7.1f} B/interaction  {g['where']}")
        else:
            print("  (the run ends before every window is full: raise --n)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
