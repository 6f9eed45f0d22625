"""Profile: where the recorder's and the predictor's time goes, per event (cProfile).

In one process, no network in the timed part (a zenoh session is opened, but payloads
are handed to the receive paths directly, as zenoh's callback would):

- **recorder**: `Recorder._ingest` (intake decode + validate + dedupe, segment buffer,
  MCAP append) for pre-encoded Detection, Outcome and Prediction payloads, then the
  Parquet flush;
- **predictor**: the predictor service's path per interaction: a Detection payload
  through its subscriber's intake, `PredictorCore.on_event`, the Prediction published
  (encode + put + cache), and the Outcome payload through intake and learning.

Prints µs per event for the whole path (wall, without the profiler) and the top
functions by cumulative and own time (with the profiler).

    python -m imrisk.ops.bench.bench_profile [--n 3000] [--quick] [--json] [--top 25]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from imrisk.schemas.vocabulary import S_EQ8

M = "m-prof"


def _payloads(n: int) -> dict[str, list[tuple[bytes, str]]]:
    from imrisk.schemas import encode
    from imrisk.schemas.keys import event_key
    from imrisk.schemas.testing import example_events

    ex = example_events(M)
    rng = np.random.default_rng(0)
    sig = np.abs(rng.normal(0, 1, (n, 6))) * np.array(S_EQ8)
    out: dict[str, list[tuple[bytes, str]]] = {"detection": [], "outcome": [], "prediction": []}
    for i in range(1, n + 1):
        d = replace(ex["detection"], source="cam-1", seq=i, interaction_id=i, covariance=None,
                    sigma=tuple(float(x) for x in sig[i - 1]))
        o = replace(ex["outcome"], source="sim-1", seq=i, interaction_id=i, success=bool(sig[i - 1].sum() < 0.12))
        p = replace(ex["prediction"], source="gnb-1", seq=i, interaction_id=i, detection_seq=i)
        out["detection"].append((encode(d), event_key(M, "detection", "cam-1")))
        out["outcome"].append((encode(o), event_key(M, "outcome", "sim-1")))
        out["prediction"].append((encode(p), event_key(M, "prediction", "gnb-1")))
    return out


def _stats(prof: cProfile.Profile, top: int, events: int) -> dict:
    s = io.StringIO()
    st = pstats.Stats(prof, stream=s)
    rows = []
    for (file, line, fn), (cc, nc, tt, ct, _callers) in st.stats.items():
        short = f"{Path(file).parent.name}/{Path(file).name}:{line}({fn})" if file != "~" else fn
        rows.append({"fn": short, "calls": nc, "own_us_per_event": 1e6 * tt / events,
                     "cum_us_per_event": 1e6 * ct / events})
    by_own = sorted(rows, key=lambda r: -r["own_us_per_event"])[:top]
    by_cum = sorted(rows, key=lambda r: -r["cum_us_per_event"])[:top]
    r = lambda xs: [{**x, "own_us_per_event": round(x["own_us_per_event"], 2),
                     "cum_us_per_event": round(x["cum_us_per_event"], 2)} for x in xs]
    return {"top_own": r(by_own), "top_cumulative": r(by_cum)}


def profile_recorder(payloads, top: int) -> dict:
    from imrisk.consumers.services.recorder import Recorder
    from imrisk.schemas.transport.bus import Bus, BusConfig

    items = [x for kind in ("detection", "outcome", "prediction") for x in payloads[kind]]
    res = {}
    for label, profiled in (("wall", False), ("profiled", True)):
        store = Path(tempfile.mkdtemp(prefix="prof-rec-"))
        with Bus.open(BusConfig(), component="recorder") as bus:
            rec = Recorder(bus, store, flush_events=10**9, flush_ms=10**9, serve_history=False, recover=False)
            rec.start()
            prof = cProfile.Profile() if profiled else None
            t0 = time.perf_counter()
            if prof:
                prof.enable()
            for payload, key in items:
                rec._ingest(payload, key)
            t_ingest = time.perf_counter() - t0
            rec.flush()
            if prof:
                prof.disable()
            t_all = time.perf_counter() - t0
            rec.close()
            stored = rec.stats().get("stored", 0)
        if stored != len(items):
            raise SystemExit(f"recorder stored {stored} of {len(items)}")
        res[label] = {"events": len(items), "ingest_us_per_event": round(1e6 * t_ingest / len(items), 1),
                      "with_flush_us_per_event": round(1e6 * t_all / len(items), 1)}
        if prof:
            res.update(_stats(prof, top, len(items)))
    return res


def profile_predictor(payloads, top: int, train: int) -> dict:
    from imrisk.consumers.services.predictor_service import PredictorService
    from imrisk.schemas.transport.bus import Bus, BusConfig

    dets, ocs = payloads["detection"], payloads["outcome"]
    res = {}
    for label, profiled in (("wall", False), ("profiled", True)):
        with Bus.open(BusConfig(), component="predictor") as bus:
            svc = PredictorService(bus, mission_id=M, protocol="live", metrics_every=10**9, recover=False)
            from imrisk.schemas.intake import Intake
            core_out = []

            def handle(ev, key):
                core_out.extend(svc.core.on_event(ev))
            intake = Intake(handle, component="predictor")
            for i in range(train):  # a trained model: the timed part predicts with 200 outcomes learned
                intake.feed(*dets[i])
                intake.feed(*ocs[i])
            svc._publish(core_out)
            core_out.clear()
            prof = cProfile.Profile() if profiled else None
            n = len(dets) - train
            t0 = time.perf_counter()
            if prof:
                prof.enable()
            for i in range(train, len(dets)):
                intake.feed(*dets[i])
                svc._publish(core_out)
                core_out.clear()
                intake.feed(*ocs[i])
                svc._publish(core_out)
                core_out.clear()
            if prof:
                prof.disable()
            dt = time.perf_counter() - t0
            pc = svc.core.counts["predicted"]
        if pc != len(dets):
            raise SystemExit(f"predicted {pc} of {len(dets)}")
        res[label] = {"interactions": n, "us_per_interaction": round(1e6 * dt / n, 1),
                      "interactions_per_s": round(n / dt)}
        if prof:
            res.update(_stats(prof, top, n))
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_profile", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=3000, help="interactions (default 3000)")
    ap.add_argument("--top", type=int, default=20, help="functions listed (default 20)")
    ap.add_argument("--quick", action="store_true", help="--n 800")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    n = 800 if args.quick else args.n
    payloads = _payloads(n)
    res = {"recorder": profile_recorder(payloads, args.top), "predictor": profile_predictor(payloads, args.top, 200)}
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    for name, r in res.items():
        print(f"== {name}: {json.dumps(r['wall'])}")
        print(f"   (profiled: {json.dumps(r['profiled'])})")
        print(f"   {'own µs/ev':>10} {'cum µs/ev':>10} {'calls':>9}  function   [top by own time]")
        for row in r["top_own"]:
            print(f"   {row['own_us_per_event']:10.2f} {row['cum_us_per_event']:10.2f} {row['calls']:9d}  {row['fn']}")
        print(f"   {'own µs/ev':>10} {'cum µs/ev':>10} {'calls':>9}  function   [top by cumulative time]")
        for row in r["top_cumulative"]:
            print(f"   {row['own_us_per_event']:10.2f} {row['cum_us_per_event']:10.2f} {row['calls']:9d}  {row['fn']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
