"""Farm: how many simulation workers one router + recorder + predictor hold, and who gives first.

A farm worker adds about ``--rate`` (15) interactions/s; each interaction is three events
on the bus: a Detection and an Outcome from the worker (synthetic values, no physics:
the payloads are encoded before each step so the load itself costs only the puts) and the
Prediction the predictor answers with. Router, recorder and predictor are separate
processes on loopback, as `imrisk up` runs them (the predictor with ``--protocol live``,
the recorder with its defaults: MCAP, compaction, history); ``--loaders`` processes
simulate the workers (worker *w* publishes ``imrisk/m-farm/{detection,outcome}/{det,sim}-wNNN``,
seq gap-free per stream, continuing from step to step: workers join and stay).

The ladder: N workers for ``--step-seconds`` each (``--workers``, default
10,25,50,100,150,200). Per step it reports:

- offered and achieved interactions/s (BLOCK congestion control: a saturated receiver
  slows the senders, so "achieved" < offered is back-pressure, not loss);
- Detection → Prediction latency p50/p99 (sent by a loader, Prediction received by it);
- the backlog: seconds after the step until the recorder has accepted all three kinds and
  every Prediction has arrived (a component that keeps up drains within a health beat);
- CPU (% of one core) and RSS (MiB) of every process over the step, sampled from /proc;
- per component its work per CPU-second, and the workers that rate would hold at one full
  core (recorder: 3 events per interaction; predictor: one interaction = 2 in, 1 out;
  router: 4 + 1 + loaders deliveries per interaction).

The limit named at the top step is the component with the highest load / one-core
capacity; if none is past its own core but all the processes together keep 85 % of the
machine's cores busy (and the step did not hold), the limit is the machine's cores.

A step *holds* when every event sent so far is accepted by the recorder and predicted,
the backlog drained within ``--drain-ok-s``, the loaders kept 95 % of the pace, and p99
< ``--p99-ms``. At the end every backlog is given ``--final-drain-s`` to drain, then the
recorder is stopped (SIGTERM: flush, compaction) and the store counted with DuckDB: loss
per kind = sent − stored (distinct). (The loaders publish without a cache, so what is
still queued when the recorder stops cannot be recovered: hence the final drain.) A PNG shows CPU and
RSS over time with the steps marked.

``--rows K``: each worker sends its Detections and Outcomes K to a payload (a worker running
K simulations side by side; latency is then timed from the batch's put).

    python -m imrisk.ops.bench.bench_farm [--workers 10,25,...] [--rows 1] [--step-seconds 10] [--quick] [--json] [--png PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from imrisk.ops.procs import cpu_s, rss_mib, spawn_cli, stop_all
from imrisk.ops.bench.common import pct

M = "m-farm"


# ----------------------------------------------------------------------------- /proc

class Sampler:
    """CPU seconds and RSS of named processes every `period_s` (a thread)."""

    def __init__(self, pids: dict[str, int], period_s: float = 0.5):
        self.pids, self.period_s = pids, period_s
        self.rows: list[tuple[float, dict[str, float | None], dict[str, float | None]]] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "Sampler":
        self._t.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.sample()
            self._stop.wait(self.period_s)

    def sample(self):
        row = (time.monotonic(), {k: cpu_s(p) for k, p in self.pids.items()},
               {k: rss_mib(p) for k, p in self.pids.items()})
        self.rows.append(row)
        return row

    def close(self) -> None:
        self._stop.set()
        self._t.join(timeout=2)

    def cpu_between(self, t0: float, t1: float) -> dict[str, float]:
        """% of one core each process used between t0 and t1 (nearest samples)."""
        a = min(self.rows, key=lambda r: abs(r[0] - t0))
        b = min(self.rows, key=lambda r: abs(r[0] - t1))
        dt = b[0] - a[0]
        out = {}
        for k in self.pids:
            if dt > 0 and a[1].get(k) is not None and b[1].get(k) is not None:
                out[k] = round(100.0 * (b[1][k] - a[1][k]) / dt, 1)
        return out

    def cpu_seconds_between(self, t0: float, t1: float) -> dict[str, float]:
        a = min(self.rows, key=lambda r: abs(r[0] - t0))
        b = min(self.rows, key=lambda r: abs(r[0] - t1))
        return {k: b[1][k] - a[1][k] for k in self.pids if a[1].get(k) is not None and b[1].get(k) is not None}


# ----------------------------------------------------------------------------- loader (child)

def _loader(endpoint: str) -> int:
    """A child process simulating some workers; commands are JSON lines on stdin."""
    import pyarrow as pa
    import zenoh

    from imrisk.schemas.codec import MEDIA_TYPE, to_table
    from imrisk.schemas.keys import event_key
    from imrisk.schemas.testing import example_events
    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.schemas.vocabulary import S_EQ8

    ex = example_events(M)
    templates = {k: to_table([ex[k]]) for k in ("detection", "outcome")}
    bus = Bus.open(BusConfig(mode="client", connect=(endpoint,)), "farm-loader")
    pubs: dict[str, object] = {}
    next_k: dict[int, int] = {}
    sent_at: dict[int, float] = {}
    latency: dict[int, float] = {}
    lock = threading.Lock()
    rng = np.random.default_rng(os.getpid())
    s = np.array(S_EQ8)

    def on_pred(sample) -> None:
        t = time.perf_counter()
        try:  # a Prediction payload holds one row per Prediction the predictor's batch made
            iids = pa.ipc.open_stream(sample.payload.to_bytes()).read_all().column("interaction_id").to_pylist()
        except Exception:
            return
        with lock:
            for iid in iids:
                t0 = sent_at.get(iid)
                if t0 is not None and iid not in latency:
                    latency[iid] = t - t0
    bus.declare(bus.session.declare_subscriber(f"imrisk/{M}/prediction/*", on_pred))

    def pub(key: str):
        p = pubs.get(key)
        if p is None:
            p = pubs[key] = bus.session.declare_publisher(
                key, encoding=zenoh.Encoding(MEDIA_TYPE), congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE)
        return p

    def payloads(kind: str, w: int, k0: int, m: int, rows: int) -> list[bytes]:
        """Worker w's m events, seqs k0..k0+m-1, built column-wise then split into
        payloads of `rows` rows (the last may hold fewer)."""
        t = templates[kind]
        tab = t.take(np.zeros(m, dtype=np.int64))
        src = f"{'det' if kind == 'detection' else 'sim'}-w{w:03d}"
        seq = np.arange(k0, k0 + m, dtype=np.uint64)
        cols = {"source": pa.array([src] * m, pa.string()), "seq": pa.array(seq, pa.uint64()),
                "interaction_id": pa.array(seq + np.uint64(w * 1_000_000), pa.uint64()),
                "t_ns": pa.array(np.full(m, time.time_ns(), dtype=np.int64), pa.int64())}
        if kind == "detection":
            sig = np.abs(rng.normal(0, 1, (m, 6))) * s
            from imrisk.schemas.vocabulary import SIGMA_NAMES
            for j, name in enumerate(SIGMA_NAMES):
                cols[name] = pa.array(sig[:, j], pa.float64())
            cols["covariance"] = pa.nulls(m, t.schema.field("covariance").type)
        else:
            cols["success"] = pa.array(rng.random(m) < 0.7, pa.bool_())
        for name, col in cols.items():
            i = tab.schema.get_field_index(name)
            tab = tab.set_column(i, tab.schema.field(i), col)
        batch = tab.combine_chunks().to_batches()[0]
        out = []
        for i in range(0, m, rows):
            sink = pa.BufferOutputStream()
            with pa.ipc.new_stream(sink, batch.schema) as wr:
                wr.write_batch(batch.slice(i, rows))
            out.append(sink.getvalue().to_pybytes())
        return out

    # (worker, its interaction ids in the payload, detection publisher, payload, outcome publisher, payload)
    plan: list[tuple[int, list[int], object, bytes, object, bytes]] = []
    for line in sys.stdin:
        cmd = json.loads(line)
        op = cmd["op"]
        if op == "prepare":
            t0 = time.perf_counter()
            plan = []
            per_w = {}
            m, rows = cmd["per_worker"], cmd["rows"]
            for w in cmd["workers"]:
                k0 = next_k.get(w, 1)
                per_w[w] = (k0, payloads("detection", w, k0, m, rows), payloads("outcome", w, k0, m, rows))
                next_k[w] = k0 + m
            for j, lo in enumerate(range(0, m, rows)):
                for w, (k0, dets, ocs) in per_w.items():
                    iids = [w * 1_000_000 + k0 + i for i in range(lo, min(lo + rows, m))]
                    plan.append((w, iids, pub(event_key(M, "detection", f"det-w{w:03d}")), dets[j],
                                 pub(event_key(M, "outcome", f"sim-w{w:03d}")), ocs[j]))
            with lock:
                sent_at.clear()
                latency.clear()
            print(json.dumps({"ready": sum(len(e[1]) for e in plan), "prepare_s": round(time.perf_counter() - t0, 2)}),
                  flush=True)
        elif op == "go":
            rate = cmd["rate"]
            t0 = time.perf_counter()
            done = 0  # interactions sent so far
            for w, iids, dp, d, op_, o in plan:
                due = t0 + (done + len(iids) - 1) / rate  # a batch leaves once its last interaction is done
                now = time.perf_counter()
                if due > now:
                    time.sleep(due - now)
                with lock:
                    t = time.perf_counter()
                    for iid in iids:
                        sent_at[iid] = t
                dp.put(d)
                op_.put(o)
                done += len(iids)
            dt = time.perf_counter() - t0
            print(json.dumps({"sent": done, "seconds": round(dt, 3), "achieved": done / dt if dt else None}),
                  flush=True)
        elif op == "latency":
            end = time.monotonic() + cmd["wait_s"]
            while time.monotonic() < end:
                with lock:
                    if len(latency) >= len(sent_at):
                        break
                time.sleep(0.05)
            with lock:
                lat = [latency[i] for i in sent_at if i in latency]
            print(json.dumps({"answered": len(lat), "sent": len(sent_at), "latency_s": lat}), flush=True)
        elif op == "quit":
            break
    for p in pubs.values():
        p.undeclare()
    bus.close()
    return 0


# ----------------------------------------------------------------------------- main

class Child:
    def __init__(self, endpoint: str):
        self.p = subprocess.Popen([sys.executable, "-m", "imrisk.ops.bench.bench_farm", "--loader", endpoint],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def send(self, **cmd) -> None:
        self.p.stdin.write(json.dumps(cmd) + "\n")
        self.p.stdin.flush()

    def reply(self) -> dict:
        line = self.p.stdout.readline()
        if not line:
            raise SystemExit(f"loader {self.p.pid} died (rc {self.p.poll()})")
        return json.loads(line)


def _plot(path: Path, sampler: Sampler, steps: list[dict], t_origin: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(sampler.rows)  # the sampler thread may still append
    t = np.array([r[0] - t_origin for r in rows])
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for name in sampler.pids:
        cpu = np.array([np.nan if r[1].get(name) is None else r[1][name] for r in rows], dtype=float)
        pct = np.full_like(cpu, np.nan)
        pct[1:] = 100 * np.diff(cpu) / np.maximum(np.diff(t), 1e-9)
        ax1.plot(t, pct, label=name, lw=1)
        ax2.plot(t, [np.nan if r[2].get(name) is None else r[2][name] for r in rows], label=name, lw=1)
    for s in steps:
        for ax in (ax1, ax2):
            ax.axvspan(s["t0"] - t_origin, s["t1"] - t_origin, color="0.9", zorder=0)
        ax1.text(s["t0"] - t_origin, ax1.get_ylim()[1] * 0.97 if ax1.get_ylim()[1] > 0 else 100, f"N={s['workers']}",
                 fontsize=8, va="top")
    ax1.set_ylabel("CPU, % of one core")
    ax2.set_ylabel("RSS, MiB")
    ax2.set_xlabel("s since start (grey: load steps)")
    ax2.legend(fontsize=8, ncol=5, loc="lower right")  # the same lines; above, it covered the steps' labels
    ax1.set_title("imrisk bench farm: router, recorder, predictor and loaders under N workers")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_farm", description=__doc__.splitlines()[0])
    ap.add_argument("--workers", default="10,25,50,100,150,200", help="ladder of worker counts (default 10,25,50,100,150,200)")
    ap.add_argument("--rate", type=float, default=15.0, help="interactions/s per worker (default 15)")
    ap.add_argument("--step-seconds", type=float, default=10.0, help="seconds per ladder step (default 10)")
    ap.add_argument("--rows", type=int, default=1,
                    help="interactions per payload: each worker sends its Detections and Outcomes in batches of "
                         "this many rows (default 1: one payload per event)")
    ap.add_argument("--loaders", type=int, default=2, help="processes simulating the workers (default 2)")
    ap.add_argument("--p99-ms", type=float, default=100.0, help="a step holds only with p99 below this (default 100)")
    ap.add_argument("--drain-ok-s", type=float, default=2.5,
                    help="a step holds only if its backlog drains within this (default 2.5 s: two health beats)")
    ap.add_argument("--drain-max-s", type=float, default=60.0, help="wait at most this for a backlog (default 60)")
    ap.add_argument("--flush-ms", type=float, default=None,
                    help="the recorder's --flush-ms (default: the recorder's own, 500); a segment per stream per flush")
    ap.add_argument("--max-segments-per-s", type=float, default=None, metavar="R",
                    help="the recorder's --max-segments-per-s (default: the recorder's own, 200; 0: a segment per "
                         "stream every --flush-ms, as before it)")
    ap.add_argument("--final-drain-s", type=float, default=300.0,
                    help="after the ladder, wait up to this for every backlog before stopping anything (default 300)")
    ap.add_argument("--stop-after-fail", action="store_true", help="stop the ladder at the first step that fails")
    ap.add_argument("--png", default=None, metavar="PATH", help="CPU/RSS figure (default: in the run's temp dir)")
    ap.add_argument("--quick", action="store_true", help="--workers 20,50,100,200 --step-seconds 4")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--loader", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.loader:
        return _loader(args.loader)
    if args.quick:
        args.workers, args.step_seconds = "20,50,100,200", 4.0
    try:
        ladder = [int(x) for x in args.workers.split(",")]
    except ValueError:
        ap.error(f"--workers={args.workers}: must be comma-separated counts")
    if not ladder or min(ladder) < 1:
        ap.error(f"--workers={args.workers}: must be positive counts")
    if args.loaders < 1:
        ap.error(f"--loaders={args.loaders}: must be >= 1")
    if args.rows < 1:
        ap.error(f"--rows={args.rows}: must be >= 1")

    from tqdm import tqdm

    from imrisk.schemas.testing import loopback_endpoint
    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.storage import connect, query

    ep = loopback_endpoint()
    tmp = Path(tempfile.mkdtemp(prefix="imrisk-farm-"))
    store = tmp / "store"
    png = Path(args.png) if args.png else tmp / "bench_farm.png"
    t_origin = time.monotonic()
    router = spawn_cli(["router", "--listen", ep])
    router.stdout.readline()
    recorder = spawn_cli(["recorder", "--store", str(store), "--connect", ep, "--mode", "client"]
                      + ([] if args.flush_ms is None else ["--flush-ms", str(args.flush_ms)])
                      + ([] if args.max_segments_per_s is None else ["--max-segments-per-s", str(args.max_segments_per_s)]))
    recorder.stdout.readline()
    predictor = spawn_cli(["predictor", "--protocol", "live", "--connect", ep, "--mode", "client", "--no-history",
                        "--metrics-every", "1000"])
    predictor.stdout.readline()
    children = [Child(ep) for _ in range(args.loaders)]
    procs = {"router": router, "recorder": recorder, "predictor": predictor}
    pids = {**{k: p.pid for k, p in procs.items()}, **{f"loader{i}": c.p.pid for i, c in enumerate(children)}}
    sampler = Sampler(pids).start()
    health: dict[str, dict] = {}
    steps: list[dict] = []
    res: dict = {}
    try:
        with Bus.open(BusConfig(mode="client", connect=(ep,)), "farm-watch") as bus:
            bus.declare(bus.session.declare_subscriber(
                "imrisk/@health/*", lambda s: health.__setitem__(str(s.key_expr).rsplit("/", 1)[-1],
                                                                 json.loads(s.payload.to_bytes()))))
            time.sleep(1.5)

            def rec_c(kind: str) -> int:
                return health.get("recorder", {}).get("counters", {}).get(f"intake.in.{kind}", 0)

            def pred_c(name: str) -> int:
                return health.get("predictor", {}).get("counters", {}).get(name, 0)

            sent_total = 0
            answered_total = 0
            bar = tqdm(ladder, desc="farm", unit="step", disable=args.json, file=sys.stderr)
            for n in bar:
                bar.set_postfix(workers=n)
                per_worker = max(1, int(round(args.rate * args.step_seconds)))
                for i, c in enumerate(children):
                    c.send(op="prepare", workers=[w for w in range(n) if w % len(children) == i], per_worker=per_worker,
                           rows=args.rows)
                preps = [c.reply() for c in children]
                time.sleep(1.2)  # a quiet health beat between preparation and load
                rss_before = sampler.sample()[2]
                rates = [p["ready"] / args.step_seconds for p in preps]
                t0 = time.monotonic()
                for c, r in zip(children, rates):
                    if r > 0:
                        c.send(op="go", rate=r)
                gos = [c.reply() if r > 0 else {"sent": 0, "seconds": 0, "achieved": 0} for c, r in zip(children, rates)]
                t1 = time.monotonic()
                sent = sum(g["sent"] for g in gos)
                sent_total += sent
                # backlog: until the recorder has accepted all three kinds and the predictor predicted all
                while time.monotonic() - t1 < args.drain_max_s:
                    if (rec_c("detection") >= sent_total and rec_c("outcome") >= sent_total
                            and rec_c("prediction") >= sent_total and pred_c("predicted") >= sent_total
                            and health.get("recorder", {}).get("t_ns", 0) > time.time_ns() - 1.5e9):
                        break
                    time.sleep(0.1)
                t_drained = time.monotonic()
                lats = []
                for c in children:
                    c.send(op="latency", wait_s=5.0)
                for c in children:
                    r = c.reply()
                    lats += r["latency_s"]
                    answered_total += r["answered"]
                rss_after = sampler.sample()[2]
                window = t1 - t0
                achieved = sent / window if window > 0 else 0.0
                cpu = sampler.cpu_between(t0, t1)
                cpu_used = sampler.cpu_seconds_between(t0, t_drained)
                drain_s = round(t_drained - t1, 2)
                rec_ok = all(rec_c(k) >= sent_total for k in ("detection", "outcome", "prediction"))
                deliveries = sent * (4 + 1 + len(children))
                work = {"recorder_events_per_cpu_s": 3 * sent / cpu_used["recorder"] if cpu_used.get("recorder") else None,
                        "predictor_interactions_per_cpu_s": sent / cpu_used["predictor"] if cpu_used.get("predictor") else None,
                        "router_deliveries_per_cpu_s": deliveries / cpu_used["router"] if cpu_used.get("router") else None}
                holds_at_one_core = {
                    "recorder": work["recorder_events_per_cpu_s"] and work["recorder_events_per_cpu_s"] / (3 * args.rate),
                    "predictor": work["predictor_interactions_per_cpu_s"] and work["predictor_interactions_per_cpu_s"] / args.rate,
                    "router": work["router_deliveries_per_cpu_s"] and work["router_deliveries_per_cpu_s"] / ((5 + len(children)) * args.rate)}
                step = {"workers": n, "offered_per_s": round(n * args.rate, 1), "achieved_per_s": round(achieved, 1),
                        "sent": sent, "answered": len(lats), "drain_s": drain_s, "recorder_all_accepted": rec_ok,
                        "predicted_all": pred_c("predicted") >= sent_total,
                        "latency_ms": {"p50": pct(lats, 50), "p99": pct(lats, 99), "max": pct(lats, 100)},
                        "cpu_pct": cpu, "rss_mib": {k: round(v, 1) for k, v in rss_after.items() if v is not None},
                        "rss_growth_mib": {k: round(rss_after[k] - rss_before[k], 1) for k in rss_after
                                           if rss_after.get(k) is not None and rss_before.get(k) is not None},
                        "work_per_cpu_s": {k: v and round(v) for k, v in work.items()},
                        "workers_at_one_core": {k: v and round(v) for k, v in holds_at_one_core.items()},
                        "prepare_s": max(p["prepare_s"] for p in preps), "t0": t0, "t1": t_drained}
                step["held"] = bool(rec_ok and step["predicted_all"] and len(lats) == sent
                                    and drain_s <= args.drain_ok_s and achieved >= 0.95 * n * args.rate
                                    and (step["latency_ms"]["p99"] or 0) < args.p99_ms)
                steps.append(step)
                if not args.json:
                    tqdm.write(f"  N={n:4d}: offered {n * args.rate:6.0f}/s achieved {achieved:7.1f}/s, drain {drain_s:5.2f} s, "
                               f"p50 {step['latency_ms']['p50']} ms p99 {step['latency_ms']['p99']} ms, "
                               f"cpu {cpu} -> {'held' if step['held'] else 'NOT held'}", file=sys.stderr)
                if not step["held"] and args.stop_after_fail:
                    break
            # before anything stops: let every backlog drain (BLOCK: a slow component holds
            # events in flight, it does not drop them), so loss is loss, not an unread queue
            t_fin = time.monotonic()
            while time.monotonic() - t_fin < args.final_drain_s:
                if all(rec_c(k) >= sent_total for k in ("detection", "outcome", "prediction")) \
                        and pred_c("predicted") >= sent_total:
                    break
                time.sleep(0.5)
            final_drain_s = round(time.monotonic() - t_fin, 1)
            late = 0
            for c in children:
                c.send(op="latency", wait_s=10.0)
            for c in children:
                late += c.reply()["answered"]  # the last step's, answered by now
            answered_total += late - len(lats)
            for c in children:
                c.send(op="quit")
            health_end = {k: v.get("counters", {}) for k, v in health.items()}
        recorder.send_signal(signal.SIGTERM)
        recorder.wait(timeout=120)
        con = connect(store)
        stored = {v: query(con, f"SELECT count(DISTINCT (source, seq)) AS n FROM {v} WHERE mission_id = '{M}'"
                              ).to_pylist()[0]["n"] for v in ("detections", "outcomes", "predictions")}
        held = [s["workers"] for s in steps if s["held"]]
        last = steps[-1]
        need = {k: (None if not v else round(ladder[-1] / v, 2)) for k, v in last["workers_at_one_core"].items()}
        limiting = max((k for k in need if need[k] is not None), key=lambda k: need[k], default=None)
        cores = len(os.sched_getaffinity(0))
        busy = round(sum(v for v in last["cpu_pct"].values() if v is not None) / 100.0, 2)  # every process, loaders too
        if not last["held"] and limiting is not None and need[limiting] < 1.0 and busy >= 0.85 * cores:
            # no component is past its own core, but together they fill the machine
            limiting = f"the machine's {cores} cores ({busy} busy; no component past its own core)"
        res = {"rate_per_worker": args.rate, "rows_per_payload": args.rows, "recorder_flush_ms": args.flush_ms, "final_drain_s": final_drain_s, "step_seconds": args.step_seconds, "loaders": args.loaders,
               "sent_interactions": sent_total, "stored": stored,
               "loss": {"detections": sent_total - stored["detections"], "outcomes": sent_total - stored["outcomes"],
                        "predictions_stored": sent_total - stored["predictions"],
                        "predictions_received": sent_total - answered_total},
               "max_workers_held": max(held) if held else 0,
               "limiting_component": limiting,
               "load_vs_capacity_at_top_step": need,
               "machine_cores": cores, "busy_cores_at_top_step": busy,
               "steps": [{k: v for k, v in s.items() if k not in ("t0", "t1")} for s in steps],
               "health_counters_end": {k: {c: v for c, v in d.items() if not isinstance(v, dict)} for k, d in health_end.items()
                                       if k in ("recorder", "predictor")},
               "png": str(png)}
        _plot(png, sampler, steps, t_origin)
    finally:
        sampler.close()
        for c in children:
            if c.p.poll() is None:
                try:
                    c.p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    c.p.kill()
        stop_all(procs.values(), timeout=30)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"farm: {res['sent_interactions']} interactions ({args.rate:.0f}/s per worker, {args.rows} per payload), "
              f"loss {res['loss']}")
        print(f"  held with zero loss and drained backlog up to N = {res['max_workers_held']} workers")
        print(f"  at N = {ladder[-1]}: load / one-core capacity = {res['load_vs_capacity_at_top_step']}, "
              f"{res['busy_cores_at_top_step']} of the machine's {res['machine_cores']} cores busy"
              f"  -> limiting: {res['limiting_component']}")
        for s in res["steps"]:
            print(f"  N={s['workers']:4d} {'held' if s['held'] else 'NOT held':8s} achieved {s['achieved_per_s']:7.1f}/s "
                  f"drain {s['drain_s']:5.2f}s p50 {s['latency_ms']['p50']} p99 {s['latency_ms']['p99']} ms "
                  f"cpu% {s['cpu_pct']} rss {s['rss_mib']}")
        print(f"  figure: {png}")
    return 0 if all(v == 0 for v in res["loss"].values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
