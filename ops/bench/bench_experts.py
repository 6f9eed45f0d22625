"""`imrisk bench experts`: the published probability against the known truth, the choice of
aggregation, and what the experts cost.

1. **Real-like streams** (``producers/reallike.py``: correlation 0.5, exact zeros on
   one axis, a logistic truth in log σ), 5 seeds × failure rates 15/30/45/60 %, 3000
   interactions each, through the real PredictorCore: per stream the published Brier
   minus the truth's Brier over interactions 501-3000 (target <= 0.01), the worst
   cumulative Brier excess over the running base rate at the checkpoints 100, 150, …,
   3000 (target <= 0), the ECE over all 3000 (target <= 0.03), and whether ``gnb``
   equals river's GaussianNB bit for bit on the whole stream.
2. **Aggregations**, same streams (``--quick``: 2 of them): mixture, fixed share and
   stacking, calibrated or raw experts: mean Brier excess over the truth.
3. **Cost**: ``imrisk bench eval`` (``ops/bench/bench_eval.py``): the PredictorCore fold
   of ``imrisk eval`` on 10 000 rows beside the GNB alone (the paper's model and its OOD
   tests), same run, and ``imrisk eval`` end to end against the 5 s budget.
"""

from __future__ import annotations

import argparse

import numpy as np


def _stream_data(n, seed, fr):
    from imrisk.producers.reallike import reallike_stream
    s = reallike_stream(n, seed, correlation=0.5, failure_rate=fr)
    data = {"sigma": s.sigma, "success": s.success, "n": n, "keys": np.array([["o", "t", "c"]] * n, dtype=object)}
    return s, data


def real_like(seeds, rates, n=3000):
    from river import naive_bayes
    from imrisk.consumers.core.metrics import expected_calibration_error
    from imrisk.ops.cmd_eval import events_of, fold
    from imrisk.schemas.vocabulary import SIGMA_NAMES
    rows = []
    for fr in rates:
        for seed in seeds:
            s, data = _stream_data(n, seed, fr)
            preds = fold(*events_of(data))
            y = s.success.astype(float)
            p = np.array([0.5 if x.p_success is None else x.p_success for x in preds])
            base = np.array([0.5 if x.p_success_base is None else x.p_success_base for x in preds])
            sl = slice(500, n)
            d_truth = float(np.mean((p[sl] - y[sl]) ** 2) - np.mean((s.p_true[sl] - y[sl]) ** 2))
            worst = max(float(np.mean((p[:t] - y[:t]) ** 2) - np.mean((base[:t] - y[:t]) ** 2)) for t in range(100, n + 1, 50))
            ok = [i for i, x in enumerate(preds) if x.p_success is not None]
            ece = expected_calibration_error([preds[i].p_success for i in ok], [bool(s.success[i]) for i in ok])
            ref = naive_bayes.GaussianNB()
            same = True
            for i in range(n):
                x = dict(zip(SIGMA_NAMES, map(float, s.sigma[i])))
                r = ref.predict_proba_one(x)
                want = r[True] if len(r) == 2 else None
                same &= preds[i].p_success_gnb == want
                ref.learn_one(x, bool(s.success[i]))
            rows.append((seed, fr, d_truth, worst, ece, same))
            print(f"  fail {fr:.0%} seed {seed}: Brier - truth {d_truth:+.4f} (<= 0.01) | worst vs base rate "
                  f"{worst:+.4f} (<= 0) | ECE {ece:.4f} (<= 0.03) | gnb == river: {same}", flush=True)
    r = np.array([x[2:5] for x in rows])
    print(f"  over {len(rows)} streams: max Brier - truth {r[:, 0].max():+.4f}, max worst vs base {r[:, 1].max():+.4f}, "
          f"max ECE {r[:, 2].max():.4f}, gnb == river on {sum(x[5] for x in rows)}/{len(rows)}")
    return rows


def aggregations(streams, n=3000):
    from imrisk.consumers.core.aggregate import Ensemble
    for agg, cal in (("mixture", True), ("mixture", False), ("fixed_share", True), ("stack", True), ("stack", False)):
        gaps = []
        for seed, fr in streams:
            s, _ = _stream_data(n, seed, fr)
            e = Ensemble(aggregation=agg, calibrate=cal)
            p = np.empty(n)
            for i in range(n):
                xs = [float(v) for v in s.sigma[i]]
                v = e.assess_xs(xs)
                p[i] = 0.5 if v.p_success is None else v.p_success
                e.learn_xs(xs, bool(s.success[i]), v)
            y = s.success.astype(float)
            gaps.append(np.mean((p[500:] - y[500:]) ** 2) - np.mean((s.p_true[500:] - y[500:]) ** 2))
        print(f"  {agg:<11} {'calibrated' if cal else 'raw':<10}: Brier - truth over 501-{n}, mean {np.mean(gaps):+.4f}, "
              f"max {np.max(gaps):+.4f}", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m imrisk.ops.bench.bench_experts")
    p.add_argument("--quick", action="store_true")
    a = p.parse_args(argv)
    seeds = range(2) if a.quick else range(5)
    rates = (0.15, 0.6) if a.quick else (0.15, 0.3, 0.45, 0.6)
    print("real-like streams (correlation 0.5), 3000 interactions, the published probability:")
    real_like(seeds, rates)
    print("aggregations (same streams):")
    aggregations([(0, 0.15), (1, 0.6)] if a.quick else [(s, r) for r in rates for s in range(2)])
    print("cost (imrisk bench eval):")
    from imrisk.ops.bench.bench_eval import measure, render
    print(render(measure(10_000, 1 if a.quick else 3)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
