"""Soak: the highest interaction rate router + recorder + predictor hold with zero loss,
then a bounded soak at that rate. Three separate processes on loopback, as `imrisk up`
runs them; this process is perception and simulation (a detection and its outcome per
interaction) and a vessel system timing each Prediction.

1. Baseline, same run, same router: a bare zenoh ping → pong of a Detection-sized
   payload at the same rate (the bus alone).
2. Ramp: rates double from ``--start`` interactions/s (then one step halfway back after
   the first that fails); a step holds if every detection got its Prediction, the
   recorder accepted every event (its health counters), the producer kept the pace and
   p99 stayed under ``--p99-ms`` (100 ms). The last step that held is the sustained rate. "achieved"
   below the asked rate means this process (encoding two events per interaction) is
   the limit, not the pipeline.
3. Soak for ``--seconds`` at that rate; wait (up to 60 s) until the recorder has
   accepted every event (its drain time is the backlog it built), stop it cleanly and
   count the store with DuckDB: loss = sent − stored, per kind.

Reported: rate, loss, Detection → Prediction p50/p99 beside the bare round trip, and
each process's resident memory at soak start, half-way and end (sampled once a second;
the growth over the second half tells a bounded cache filling up from a leak). Beside
it, the bytes the recorder's and the predictor's publisher caches hold (their health
counter ``cache_bytes``): bounded by design (64 MiB a stream, 256 MiB a session), they
keep filling long after the soak (the predictor's Metrics and Alerts take minutes), so
the second half's growth is also given without them.

A PNG shows Detection → Prediction latency (p50, p99) per second of the soak above each
process's resident memory. ``--rows K``: perception and simulation publish K events a
payload (a batching producer, schemas/README.md); ``--start R --max-rate R`` soaks at R.

    python -m imrisk.ops.bench.bench_soak [--seconds 60] [--rows 1] [--start 50 --max-rate 3200] [--png PATH] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from imrisk.ops.bench.common import paced, pct
from imrisk.ops.procs import rss_mib, spawn_cli, stop_all
from imrisk.schemas.vocabulary import S_EQ8

M = "m-soak"


class Load:
    """Publishes interactions at a rate and times their Predictions."""

    def __init__(self, bus):
        from imrisk.schemas.testing import example_events
        ex = example_events(M)
        self.det, self.oc = ex["detection"], ex["outcome"]
        self.dpub = bus.publisher(M, "detection", "perception-soak")
        self.opub = bus.publisher(M, "outcome", "sim-soak")
        self.sent_at: dict[int, float] = {}
        self.latency: dict[int, float] = {}
        self.next_i = 1
        self.rng = np.random.default_rng(0)
        self._lock = threading.Lock()
        bus.subscribe(f"imrisk/{M}/prediction/*", self._on_prediction)

    def _on_prediction(self, p, key) -> None:
        t = time.perf_counter()
        with self._lock:
            t0 = self.sent_at.get(p.interaction_id)
            if t0 is not None and p.interaction_id not in self.latency:
                self.latency[p.interaction_id] = t - t0

    def run(self, rate: float, seconds: float, rows: int = 1) -> dict:
        """`rate` interactions/s for `seconds`; `rows` interactions per payload (a batch
        leaves as one Detection payload and one Outcome payload, timed from its put)."""
        s = np.array(S_EQ8)
        first, n = self.next_i, int(rate * seconds)
        sig = np.abs(self.rng.normal(0, 1, (n, 6))) * s
        t0 = time.perf_counter()
        for lo in paced(range(0, n, rows), rate / rows):
            ks = range(lo, min(lo + rows, n))
            dets = [replace(self.det, interaction_id=first + k, sigma=tuple(float(x) for x in sig[k])) for k in ks]
            ocs = [replace(self.oc, interaction_id=first + k, success=bool(sig[k].sum() < 0.12)) for k in ks]
            with self._lock:
                t = time.perf_counter()
                for k in ks:
                    self.sent_at[first + k] = t
            self.dpub.put(dets if rows > 1 else dets[0])
            self.opub.put(ocs if rows > 1 else ocs[0])
        elapsed = time.perf_counter() - t0
        self.next_i = first + n
        return {"first": first, "n": n, "achieved_rate": n / elapsed if elapsed > 0 else None}

    def answered(self, first: int, n: int, wait_s: float) -> list[float]:
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            with self._lock:
                got = [self.latency[i] for i in range(first, first + n) if i in self.latency]
            if len(got) == n:
                return got
            time.sleep(0.05)
        return got


def _baseline(bus_a, bus_b, rate: float, n: int) -> list[float]:
    """Bare zenoh ping → pong through the router at `rate` (payload of a Detection's size)."""
    from imrisk.schemas import encode
    from imrisk.schemas.testing import example_events
    size = len(encode(replace(example_events(M)["detection"], source="perception-soak", seq=1)))
    sent: dict[int, float] = {}
    rtt: list[float] = []
    lock = threading.Lock()

    def pong(sample):
        t = time.perf_counter()
        i = int.from_bytes(sample.payload.to_bytes()[:8], "little")
        with lock:
            if i in sent:
                rtt.append(t - sent[i])
    bus_b.declare(bus_b.session.declare_subscriber("bench/ping", lambda smp: bus_b.session.put("bench/pong", smp.payload)))
    bus_a.declare(bus_a.session.declare_subscriber("bench/pong", pong))
    time.sleep(0.5)
    pad = bytes(size - 8)
    for i in paced(range(n), rate):
        with lock:
            sent[i] = time.perf_counter()
        bus_a.session.put("bench/ping", i.to_bytes(8, "little") + pad)
    end = time.monotonic() + 5
    while time.monotonic() < end and len(rtt) < n:
        time.sleep(0.02)
    return rtt


def _plot(path: Path, load: Load, first: int, n: int, trace: list[dict], rate: float, rows: int) -> None:
    """The soak as a person reads it: Detection → Prediction latency per second of sending
    (p50, p99) above each process's resident memory, on one time axis."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with load._lock:
        pairs = [(load.sent_at[i], load.latency.get(i)) for i in range(first, first + n) if i in load.sent_at]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    if pairs:
        t0 = pairs[0][0]
        sec = np.array([int(t - t0) for t, _ in pairs])
        lat = np.array([np.nan if v is None else v * 1e3 for _, v in pairs])
        xs = np.arange(sec.max() + 1)
        for q, name in ((50, "p50"), (99, "p99")):
            ys = [np.nanpercentile(lat[sec == x], q) if np.any(~np.isnan(lat[sec == x])) else np.nan for x in xs]
            ax1.plot(xs + 0.5, ys, label=name, lw=1.2)
        ax1.set_yscale("log")
    ax1.set_ylabel("Detection → Prediction, ms (log)")
    ax1.legend(fontsize=8)
    for name in (trace[0] if trace else {}):
        ax2.plot(np.arange(len(trace)) + 1, [t[name] for t in trace], label=name, lw=1.2)
    ax2.set_ylabel("resident memory, MiB")
    ax2.set_xlabel("s since the soak started")
    ax2.legend(fontsize=8)
    ax1.set_title(f"imrisk bench soak: {rate:.0f} interactions/s, {rows} per payload")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


SERVICES = ("recorder", "predictor")
W = 15  # samples (seconds) a median is taken over: longer than a compaction pass's peak (3-5 s)


def second_half(trace: list[dict], beats: list[dict], interactions: int) -> dict:
    """Per service, the growth from half-way to the end of the soak, of its resident memory,
    of its publisher caches (bounded: they may still be filling), of the rest, and of its
    Python heap's blocks: the median of the last `W` per-second samples minus the median of
    the `W` around half-way (fewer in a soak shorter than 4 W seconds). One sample would
    catch a compaction pass's transient peak. ``interactions``: the whole soak's."""
    n = min(len(trace), len(beats))
    w = min(W, n // 4)  # a short soak: shorter windows, never overlapping
    if w < 1:
        return {}
    mid = n // 2
    out = {}
    for k in SERVICES:
        def growth(vals):
            return statistics.median(vals[-w:]) - statistics.median(vals[mid - w // 2:mid - w // 2 + w])
        rss = [t[k] for t in trace[:n]]
        cache = [b[k]["cache_mib"] for b in beats[:n]]
        blocks = [b[k]["heap_blocks"] for b in beats[:n]]
        if None in rss or None in blocks:
            continue
        g_rss, g_cache, g_blocks = growth(rss), growth(cache), int(growth(blocks))
        out[k] = {"rss_mib": round(g_rss, 1), "cache_mib": round(g_cache, 1), "cache_mib_end": round(cache[-1], 1),
                  "beyond_caches_mib": round(g_rss - g_cache, 1), "heap_blocks": g_blocks,
                  "heap_blocks_per_1000": round(1000 * g_blocks / max(1, interactions / 2), 1)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_soak", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="soak length at the sustained rate (default 60)")
    ap.add_argument("--step-seconds", type=float, default=4.0, help="length of each ramp step (default 4)")
    ap.add_argument("--start", type=float, default=50.0, help="first ramp rate, interactions/s (default 50)")
    ap.add_argument("--max-rate", type=float, default=3200.0, help="stop the ramp here (default 3200)")
    ap.add_argument("--p99-ms", type=float, default=100.0,
                    help="a ramp step holds only if Detection -> Prediction p99 stays below this (default 100 ms)")
    ap.add_argument("--rows", type=int, default=1,
                    help="interactions per payload: perception and simulation publish batches of this many "
                         "Detections / Outcomes (default 1: one payload per event)")
    ap.add_argument("--png", default=None, metavar="PATH", help="latency and memory figure (default: in the run's temp dir)")
    ap.add_argument("--quick", action="store_true", help="10 s soak, 2 s steps")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.rows < 1:
        ap.error(f"--rows={args.rows}: must be >= 1")
    if not 0 < args.start <= args.max_rate:
        ap.error(f"--start={args.start}: must be > 0 and <= --max-rate ({args.max_rate})")
    if args.quick:
        args.seconds, args.step_seconds = 10.0, 2.0

    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.schemas.testing import loopback_endpoint
    from imrisk.storage import connect, query

    ep = loopback_endpoint()
    tmp = Path(tempfile.mkdtemp(prefix="imrisk-soak-"))
    store = tmp / "store"
    png = Path(args.png) if args.png else tmp / "bench_soak.png"
    router = spawn_cli(["router", "--listen", ep])
    router.stdout.readline()
    recorder = spawn_cli(["recorder", "--store", str(store), "--mission", M, "--connect", ep])
    recorder.stdout.readline()
    predictor = spawn_cli(["predictor", "--mission", M, "--protocol", "live", "--connect", ep, "--no-history",
                        "--metrics-every", "1000"])
    predictor.stdout.readline()
    procs = {"router": router, "recorder": recorder, "predictor": predictor}
    health: dict[str, dict] = {}
    res: dict = {}
    try:
        with Bus.open(BusConfig(mode="client", connect=(ep,)), "soak-load") as bus, \
             Bus.open(BusConfig(mode="client", connect=(ep,)), "soak-echo") as echo:
            bus.declare(bus.session.declare_subscriber(
                "imrisk/@health/*", lambda s: health.__setitem__(str(s.key_expr).rsplit("/", 1)[-1],
                                                                 json.loads(s.payload.to_bytes()))))
            load = Load(bus)
            time.sleep(1.0)

            def recorder_accepted(kinds=("detection", "outcome")) -> int:
                c = health.get("recorder", {}).get("counters", {})
                return sum(c.get(f"intake.in.{k}", 0) for k in kinds)

            # ---- ramp
            steps, rate, best, bisected = [], args.start, None, False
            while rate <= args.max_rate:
                run = load.run(rate, args.step_seconds, args.rows)
                lat = load.answered(run["first"], run["n"], wait_s=5.0)
                time.sleep(1.5)  # a health beat after the step
                want = 2 * (run["first"] + run["n"] - 1)
                held = (len(lat) == run["n"] and recorder_accepted() >= want
                        and run["achieved_rate"] >= 0.95 * rate and (pct(lat, 99) or 0) < args.p99_ms)
                steps.append({"rate": rate, "achieved": round(run["achieved_rate"], 1), "answered": len(lat),
                              "n": run["n"], "recorder_accepted": recorder_accepted(), "want": want,
                              "p99_ms": pct(lat, 99), "held": held})
                if not args.json:
                    print(f"  ramp {rate:7.0f}/s: achieved {run['achieved_rate']:7.1f}/s, predictions {len(lat)}/{run['n']}, "
                          f"recorder {recorder_accepted()}/{want}, p99 {steps[-1]['p99_ms'] or float('nan'):.1f} ms"
                          f" -> {'held' if held else 'NOT held'}", flush=True)
                if held:
                    best = rate
                elif best is None or bisected:
                    break
                else:  # one more step halfway between the last that held and this one
                    bisected = True
                    time.sleep(3)  # let this step's backlog drain
                    rate = (best + rate) / 2
                    continue
                if bisected:
                    break
                rate *= 2
            if best is None:
                raise SystemExit("not even the first ramp rate held")
            # let any backlog of the failed step drain before the soak
            time.sleep(3)
            # ---- baseline at the sustained rate
            rtt = _baseline(bus, echo, best, int(best * min(args.step_seconds, 5)))
            # ---- soak
            rss0 = {k: rss_mib(p.pid) for k, p in procs.items()}
            trace: list[dict] = []  # resident memory once a second during the soak
            done = threading.Event()

            def beat() -> dict:  # from each service's last health beat: its caches (MiB), its heap's blocks
                return {k: {"cache_mib": health.get(k, {}).get("counters", {}).get("cache_bytes", 0) / 2**20,
                            "heap_blocks": health.get(k, {}).get("heap_blocks")} for k in SERVICES}

            beats: list[dict] = []

            def sample():
                while not done.wait(1.0):
                    trace.append({k: rss_mib(p.pid) for k, p in procs.items()})
                    beats.append(beat())
            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            run = load.run(best, args.seconds, args.rows)
            done.set()
            sampler.join()
            lat = load.answered(run["first"], run["n"], wait_s=10.0)
            rss1 = {k: rss_mib(p.pid) for k, p in procs.items()}
            half = trace[len(trace) // 2] if trace else rss0
            sent_total = load.next_i - 1
            answered_total = len(load.latency)
            # the recorder's backlog: how long until it has accepted all three kinds
            t_drain = time.monotonic()
            all_kinds = ("detection", "outcome", "prediction")
            while time.monotonic() - t_drain < 60 and recorder_accepted(all_kinds) < 3 * sent_total:
                time.sleep(0.2)
            drain_s = time.monotonic() - t_drain
        recorder.send_signal(signal.SIGTERM)
        recorder.wait(timeout=60)
        con = connect(store)
        stored = {v: query(con, f"SELECT count(*) AS n FROM {v} WHERE mission_id = '{M}'").to_pylist()[0]["n"]
                  for v in ("detections", "outcomes", "predictions")}
        res = {"sustained_rate_per_s": best, "rows_per_payload": args.rows, "events_per_interaction": 3, "soak_seconds": args.seconds,
               "soak_interactions": run["n"], "soak_achieved_rate": round(run["achieved_rate"], 1),
               "sent_interactions": sent_total, "stored": stored, "recorder_drain_s": round(drain_s, 2),
               "loss": {"detections": sent_total - stored["detections"], "outcomes": sent_total - stored["outcomes"],
                        "predictions_stored": sent_total - stored["predictions"],
                        "predictions_received": sent_total - answered_total},
               "soak_latency_ms": {"p50": pct(lat, 50), "p99": pct(lat, 99), "answered": len(lat)},
               "bare_zenoh_rtt_ms": {"p50": pct(rtt, 50), "p99": pct(rtt, 99), "n": len(rtt)},
               "rss_mib_start": rss0, "rss_mib_half": half, "rss_mib_end": rss1,
               "rss_mib_max": {k: max([v for v in [rss0[k], rss1[k]] + [t[k] for t in trace] if v is not None],
                                      default=None) for k in procs},
               "rss_mib_second_half_growth": {k: None if rss1[k] is None or half[k] is None else round(rss1[k] - half[k], 1)
                                              for k in procs}, "rss_mib_trace": trace,
               "second_half": second_half(trace, beats, run["n"]), "ramp": steps, "png": str(png)}
        _plot(png, load, run["first"], run["n"], trace, best, args.rows)
        if rtt and lat:
            res["ratio_p50"] = res["soak_latency_ms"]["p50"] / res["bare_zenoh_rtt_ms"]["p50"]
            res["ratio_p99"] = res["soak_latency_ms"]["p99"] / res["bare_zenoh_rtt_ms"]["p99"]
    finally:
        stop_all(procs.values())
    if args.json:
        print(json.dumps(res))
    else:
        print(f"soak: {res['soak_interactions']} interactions in {args.seconds:.0f} s at {best:.0f}/s, {args.rows} per payload "
              f"(achieved {res['soak_achieved_rate']}/s; 3 events each through router, recorder, predictor)")
        print(f"  loss: {res['loss']}  (recorder caught up {res['recorder_drain_s']} s after the last interaction)")
        sl, br = res["soak_latency_ms"], res["bare_zenoh_rtt_ms"]
        print(f"  detection -> prediction  p50 {sl['p50']:7.2f} ms  p99 {sl['p99']:7.2f} ms")
        print(f"  bare zenoh round trip    p50 {br['p50']:7.2f} ms  p99 {br['p99']:7.2f} ms   (same router, same rate)")
        print(f"  ratio (ours / bare)      p50 {res.get('ratio_p50', float('nan')):7.1f}x    p99 {res.get('ratio_p99', float('nan')):7.1f}x")
        print("  resident memory MiB, start -> half-way -> end (max): " + ", ".join(
            f"{k} {res['rss_mib_start'][k]} -> {res['rss_mib_half'][k]} -> {res['rss_mib_end'][k]} "
            f"({res['rss_mib_max'][k]})" for k in procs))
        for k, g in res["second_half"].items():
            print(f"  second half, {k}: resident {g['rss_mib']:+.1f} MiB, of it its publisher caches "
                  f"{g['cache_mib']:+.1f} (they hold {g['cache_mib_end']:.1f} MiB), {g['beyond_caches_mib']:+.1f} beside "
                  f"them; Python heap {g['heap_blocks']:+d} blocks ({g['heap_blocks_per_1000']:+.1f} a 1 000 interactions)")
        print(f"  figure: {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
