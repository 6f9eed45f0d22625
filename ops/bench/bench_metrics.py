"""A Metrics event's cost and memory as a model's predictions pile up: the window against the whole history.

The predictor publishes a model's Metrics every ``--metrics-every`` learned outcomes (100 by
default); each holds the ECE and Table 2, which need the predictions sorted by p. Per size
n, in one run, the cost of one event's scores (``ece`` + ``calibration_table``: what
`PredictorCore.metrics_event` asks of each of its three metrics) after 100 more outcomes:

- ``window``: ``PrequentialMetrics(window=METRICS_WINDOW)``, the predictor's (the last
  100 000 predictions);
- ``whole``: ``window=None``, every prediction (the same merged sorted arrays);
- ``sort``: the module functions sorting every prediction again (how each event was
  computed before the merged order; the baseline).

Scores are checked equal to the functions' over the same predictions (the window's over
its last 100 000) before any figure is printed; the memory is what the metrics keep.

    python -m imrisk.ops.bench.bench_metrics [--sizes 10000,100000,300000,1000000] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _event(m) -> tuple:
    return m.ece, m.calibration_table()


def _kept_bytes(m) -> int:
    return m._order.nbytes + m._sp.nbytes + m._sy.nbytes + len(m._p) * 8 + len(m._y)


def _best(fn, rounds: int = 5) -> float:
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    from imrisk.consumers.core.metrics import (
        METRICS_WINDOW, PrequentialMetrics, calibration_table, expected_calibration_error,
    )

    ap = argparse.ArgumentParser(prog="bench_metrics", description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10000,100000,300000,1000000", help="predictions per model, comma-separated")
    ap.add_argument("--quick", action="store_true", help="sizes 10000,100000,200000")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        sizes = [int(x) for x in ("10000,100000,200000" if args.quick else args.sizes).split(",")]
    except ValueError:
        ap.error(f"--sizes={args.sizes}: must be comma-separated integers")
    if not sizes or min(sizes) < 1000:
        ap.error(f"--sizes={args.sizes}: each must be >= 1000")

    rng = np.random.default_rng(0)
    rows = []
    for n in sorted(sizes):
        ps = np.round(rng.beta(4, 2, n), 4).tolist()  # ties, as real probabilities have
        ys = (rng.random(n) < np.array(ps)).tolist()
        win, whole = PrequentialMetrics(window=METRICS_WINDOW), PrequentialMetrics()
        for p, y in zip(ps[:-100], ys[:-100]):
            win.update(p, y)
            whole.update(p, y)
        _event(win), _event(whole)  # merged up to n - 100: an event then sees the last 100 arrive

        def timed(m):
            def run():
                for p, y in zip(ps[-100:], ys[-100:]):
                    m.update(p, y)
                return _event(m)
            # each round feeds the same 100 again (the sizes grow by 100 a round: negligible)
            return run
        t_win, t_whole = _best(timed(win)), _best(timed(whole))
        k = len(ps)
        ref_ps, ref_ys = ps[:-100] + ps[-100:] * 5, ys[:-100] + ys[-100:] * 5  # what the metrics hold after the rounds
        t_sort = _best(lambda: (expected_calibration_error(ref_ps, ref_ys), calibration_table(ref_ps, ref_ys)))
        last = slice(len(ref_ps) - METRICS_WINDOW, None) if len(ref_ps) > METRICS_WINDOW else slice(None)
        assert _event(whole) == (expected_calibration_error(ref_ps, ref_ys), calibration_table(ref_ps, ref_ys))
        lp, ly = ref_ps[last], ref_ys[last]
        assert win.ece == expected_calibration_error(lp, ly)
        assert win.calibration_table() == calibration_table(lp, ly, discard_first=max(0, 100 - (len(ref_ps) - len(lp))))
        rows.append({"n": k, "event_ms": {"window": round(t_win * 1e3, 3), "whole": round(t_whole * 1e3, 3),
                                          "sort": round(t_sort * 1e3, 3)},
                     "speedup_vs_sort": {"window": round(t_sort / t_win, 1), "whole": round(t_sort / t_whole, 1)},
                     "kept_mib": {"window": round(_kept_bytes(win) / 2**20, 2), "whole": round(_kept_bytes(whole) / 2**20, 2)}})
    res = {"window": METRICS_WINDOW, "sizes": rows}
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"one Metrics event's scores (ECE + Table 2) of one model, after 100 more outcomes; window = {METRICS_WINDOW}")
    print(f"  {'predictions':>11}  {'window ms':>9}  {'whole ms':>8}  {'sort ms':>8}  {'sort/window':>11}  "
          f"{'kept MiB window':>15}  {'whole':>6}")
    for r in rows:
        e, k = r["event_ms"], r["kept_mib"]
        print(f"  {r['n']:>11}  {e['window']:>9.2f}  {e['whole']:>8.2f}  {e['sort']:>8.2f}  "
              f"{r['speedup_vs_sort']['window']:>10.1f}x  {k['window']:>15.2f}  {k['whole']:>6.2f}")
    print("  (the predictor asks this of three metrics per event; at --metrics-every 100 that is per 100 outcomes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
