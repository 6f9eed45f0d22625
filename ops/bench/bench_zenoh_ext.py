"""zenoh-ext AdvancedPublisher/AdvancedSubscriber against imrisk's publisher cache + Recovery.

Same run, same router (an `imrisk router` process this bench kills and restarts), same
payloads (Detection payloads with seq 1..n, pre-encoded), and in every configuration the
subscriber feeds each payload through the same `Intake` (decode, validate, dedupe by
``(stream, seq)``) — so what differs is only the reliability machinery:

- ``raw``: a plain publisher and subscriber (the baseline: no repair at all);
- ``imrisk``: the publisher's `PayloadCache` + its ``imrisk/@cache/...`` queryable (as
  `EventPublisher` does), the subscriber's `Recovery` (heads every 1 s, fetch by seq range);
- ``zenoh-ext``: ``declare_advanced_publisher(cache=CacheConfig(max_samples),
  sample_miss_detection=MissDetectionConfig(heartbeat=0.5), publisher_detection=True)`` and
  ``declare_advanced_subscriber(history=HistoryConfig(detect_late_publishers=True),
  recovery=RecoveryConfig(heartbeat=True))``.

Scenarios, each at ``--rate`` payloads/s:

1. **steady**: n payloads, no fault: CPU µs per payload (this process: both sides, so the
   decode is included, identically, in all three) and idle CPU with no traffic;
2. **subscriber down**: phase A published and received; the subscriber's session closed;
   phase B published while it is down; a new session + subscriber (the same Intake, as a
   recorder restarting from its store would be) while phase C is published. Counted:
   distinct seqs accepted, duplicates fetched again, seconds until complete;
3. **router restart**: the router is SIGKILLed while publishing, restarted after
   ``--outage-s``, publishing goes on; counted as above.

    python -m imrisk.ops.bench.bench_zenoh_ext [--rate 500] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from dataclasses import replace

from imrisk.ops.bench.common import paced

KEY = "imrisk/m-zx/detection/cam-1"


def _router(ep: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "router", "--listen", ep],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    p.stdout.readline()
    return p


def _payloads(n: int) -> list[bytes]:
    from imrisk.schemas import encode
    from imrisk.schemas.testing import example_events
    d = example_events("m-zx")["detection"]
    return [encode(replace(d, source="cam-1", seq=i, interaction_id=i)) for i in range(1, n + 1)]


class Side:
    """One configuration: a publisher on one client session, a subscriber on another."""

    def __init__(self, mode: str, ep: str, cache_samples: int):
        from imrisk.schemas.intake import Intake
        from imrisk.schemas.transport.bus import Bus, BusConfig
        self.mode, self.ep, self.cache_samples = mode, ep, cache_samples
        self.cfg = BusConfig(mode="client", connect=(ep,))
        self.Bus = Bus
        self.accepted: set[int] = set()
        self.fed = 0
        self.lock = threading.Lock()
        self.intake = Intake(self._on_event, component="zx-sub")
        self.pub_bus = Bus.open(self.cfg, "zx-pub")
        self.sub_bus = None
        self.sub = None
        self.recovery = None
        self._declare_pub()
        self.open_sub()

    def _on_event(self, ev, key) -> None:
        with self.lock:
            self.accepted.add(ev.seq)

    def _feed(self, payload: bytes, key: str) -> list:
        with self.lock:
            self.fed += 1
        return self.intake.feed(payload, key)

    def _declare_pub(self) -> None:
        import zenoh
        import zenoh.ext as zx
        from imrisk.schemas.codec import MEDIA_TYPE
        from imrisk.schemas.transport.bus import EventPublisher
        s = self.pub_bus.session
        if self.mode == "raw":
            self.pub = s.declare_publisher(KEY, encoding=zenoh.Encoding(MEDIA_TYPE),
                                           congestion_control=zenoh.CongestionControl.BLOCK,
                                           reliability=zenoh.Reliability.RELIABLE)
        elif self.mode == "imrisk":
            self.epub = EventPublisher(self.pub_bus, "m-zx", "detection", "cam-1")
            self.pub_bus._publishers[self.epub.key] = self.epub
            self.pub = self.epub._pub
        else:
            self.pub = zx.declare_advanced_publisher(
                s, KEY, encoding=zenoh.Encoding(MEDIA_TYPE), congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE, cache=zx.CacheConfig(max_samples=self.cache_samples),
                sample_miss_detection=zx.MissDetectionConfig(heartbeat=0.5, sporadic_heartbeat=None),
                publisher_detection=True)

    def put(self, seq: int, payload: bytes) -> None:
        if self.mode == "imrisk":  # EventPublisher.put_payload without the encode (payloads are pre-encoded)
            self.epub.cache.add(seq, seq, payload)
            self.pub_bus._trim_caches()
        self.pub.put(payload)

    def open_sub(self) -> None:
        import zenoh.ext as zx
        self.sub_bus = self.Bus.open(self.cfg, "zx-sub")
        s = self.sub_bus.session
        cb = lambda smp: self._feed(smp.payload.to_bytes(), str(smp.key_expr))
        if self.mode == "zenoh-ext":
            self.sub = zx.declare_advanced_subscriber(
                s, KEY, cb, history=zx.HistoryConfig(detect_late_publishers=True),
                recovery=zx.RecoveryConfig(periodic_queries=None, heartbeat=True))
        else:
            self.sub = s.declare_subscriber(KEY, cb)
        if self.mode == "imrisk":
            from imrisk.schemas.transport.recovery import Recovery
            self.recovery = Recovery(s, self.intake, KEY, self._feed, interval_s=1.0).start()

    def close_sub(self) -> None:
        if self.recovery is not None:
            self.recovery.close()
            self.recovery = None
        try:
            self.sub.undeclare()
        except Exception:
            pass
        self.sub_bus.session.close()
        self.sub_bus = None

    def close(self) -> None:
        if self.sub_bus is not None:
            self.close_sub()
        try:
            self.pub.undeclare()
        except Exception:
            pass
        self.pub_bus.close()

    def wait_for(self, n: int, timeout_s: float) -> float | None:
        """Seconds until seqs 1..n are all accepted, or None."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            with self.lock:
                if len(self.accepted) >= n:
                    return time.monotonic() - t0
            time.sleep(0.01)
        return None


def steady(mode: str, ep: str, payloads: list[bytes], rate: float, idle_s: float) -> dict:
    side = Side(mode, ep, len(payloads))
    time.sleep(1.0)
    c0, w0 = time.process_time(), time.perf_counter()
    for seq, p in paced(list(enumerate(payloads, 1)), rate):
        side.put(seq, p)
    done = side.wait_for(len(payloads), 10)
    c1, w1 = time.process_time(), time.perf_counter()
    time.sleep(0.5)
    i0 = time.process_time()
    time.sleep(idle_s)
    idle = time.process_time() - i0
    side.close()
    return {"cpu_us_per_payload": round(1e6 * (c1 - c0) / len(payloads), 1),
            "cpu_pct_while_sending": round(100 * (c1 - c0) / (w1 - w0), 1),
            "idle_cpu_pct": round(100 * idle / idle_s, 2), "complete": done is not None,
            "accepted": len(side.accepted), "fed": side.fed}


def subscriber_down(mode: str, ep: str, payloads: list[bytes], rate: float) -> dict:
    n = len(payloads)
    a, b = n // 3, 2 * n // 3
    side = Side(mode, ep, n)
    time.sleep(1.0)
    items = list(enumerate(payloads, 1))
    for seq, p in paced(items[:a], rate):
        side.put(seq, p)
    side.wait_for(a, 5)
    side.close_sub()
    for seq, p in paced(items[a:b], rate):
        side.put(seq, p)
    t_back = time.monotonic()
    side.open_sub()
    for seq, p in paced(items[b:], rate):
        side.put(seq, p)
    t = side.wait_for(n, 30)
    res = {"published": n, "down_for": b - a, "accepted_distinct": len(side.accepted),
           "lost": n - len(side.accepted), "fed": side.fed, "duplicates": side.intake.counters["duplicates"],
           "complete_s_after_restart": None if t is None else round(time.monotonic() - t_back, 2)}
    side.close()
    return res


def router_restart(mode: str, ep: str, payloads: list[bytes], rate: float, outage_s: float, router) -> tuple[dict, object]:
    n = len(payloads)
    side = Side(mode, ep, n)
    time.sleep(1.0)
    items = list(enumerate(payloads, 1))
    a = n // 3
    for seq, p in paced(items[:a], rate):
        side.put(seq, p)
    router.kill()
    router.wait()
    t_kill = time.monotonic()
    during = 0
    # publish on through the outage at the same pace (these puts have no route)
    for seq, p in paced(list(items[a:]), rate):
        side.put(seq, p)
        during += 1
        if time.monotonic() - t_kill >= outage_s:
            break
    router = _router(ep)
    t_up = time.monotonic()
    for seq, p in paced(items[a + during:], rate):
        side.put(seq, p)
    t = side.wait_for(n, 30)
    res = {"published": n, "during_outage": during, "accepted_distinct": len(side.accepted),
           "lost": n - len(side.accepted), "fed": side.fed, "duplicates": side.intake.counters["duplicates"],
           "complete_s_after_router_up": None if t is None else round(time.monotonic() - t_up, 2)}
    side.close()
    return res, router


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_zenoh_ext", description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=500.0, help="payloads/s (default 500)")
    ap.add_argument("--n", type=int, default=3000, help="payloads per scenario (default 3000)")
    ap.add_argument("--outage-s", type=float, default=2.0, help="router down this long (default 2)")
    ap.add_argument("--idle-s", type=float, default=3.0, help="idle CPU measured this long (default 3)")
    ap.add_argument("--modes", default="raw,imrisk,zenoh-ext")
    ap.add_argument("--repeats", type=int, default=3, help="rounds of every mode, interleaved (default 3)")
    ap.add_argument("--quick", action="store_true", help="--n 1500 --idle-s 2 --repeats 2")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.idle_s, args.repeats = 1500, 2.0, 2
    from imrisk.schemas.testing import loopback_endpoint
    payloads = _payloads(args.n)
    modes = args.modes.split(",")
    runs: dict = {m: [] for m in modes}
    ep = loopback_endpoint()
    router = _router(ep)
    try:
        for rep in range(args.repeats):  # modes interleaved, so a load swing on the machine hits all alike
            for mode in modes:
                r = {"steady": steady(mode, ep, payloads, args.rate, args.idle_s),
                     "subscriber_down": subscriber_down(mode, ep, payloads, args.rate)}
                r["router_restart"], router = router_restart(mode, ep, payloads, args.rate, args.outage_s, router)
                runs[mode].append(r)
                if not args.json:
                    print(f"[{rep + 1}/{args.repeats}] {mode:10s} {json.dumps(r)}", flush=True)
    finally:
        router.terminate()
        router.wait(timeout=10)
    res: dict = {"rate": args.rate, "n": args.n, "outage_s": args.outage_s, "payload_bytes": len(payloads[0]),
                 "repeats": args.repeats}
    for m, rs in runs.items():
        cpu = sorted(r["steady"]["cpu_us_per_payload"] for r in rs)
        res[m] = {"cpu_us_per_payload_median": cpu[len(cpu) // 2], "cpu_us_per_payload_min": cpu[0],
                  "idle_cpu_pct_median": sorted(r["steady"]["idle_cpu_pct"] for r in rs)[len(rs) // 2]}
        for sc, t in (("subscriber_down", "complete_s_after_restart"), ("router_restart", "complete_s_after_router_up")):
            res[m][sc] = {"lost_per_run": [r[sc]["lost"] for r in rs], "runs_complete": sum(r[sc]["lost"] == 0 for r in rs),
                          "duplicates_per_run": [r[sc]["duplicates"] for r in rs],
                          "complete_s_per_run": [r[sc][t] for r in rs]}
    base = res.get("raw", {}).get("cpu_us_per_payload_median")
    if base:
        res["cpu_ratio_to_raw_median"] = {m: round(res[m]["cpu_us_per_payload_median"] / base, 3) for m in modes}
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k}: {json.dumps(v)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
