"""Benchmark RiskModel's fast predict path and learning against bare river.

Usage: ``python -m imrisk.ops.bench.bench_model [--n 1000] [--repeat 5] [--seed 0]``

Prints µs per ``predict_proba_one`` (river vs fast path, best of ``--repeat`` passes over
the same ``--n`` sigma vectors), their ratio, the max |Δp| between them, and learning
throughput (outcomes/s) of ``RiskModel.learn_one`` vs a bare river ``learn_one`` loop.
Data: eq.-8 sigmas (|N(0, s^2)|, s = [.015]*3 + [.04]*3) with a logistic success
probability — synthetic, for timing only. Timings swing with machine load; quote ratios.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from river import naive_bayes

from imrisk.schemas.vocabulary import S_EQ8 as _S
from imrisk.consumers.core.model import FEATURES, RiskModel

S_EQ8 = np.array(_S)


def _data(n: int, seed: int) -> tuple[list[dict[str, float]], list[bool]]:
    rng = np.random.default_rng(seed)
    sig = np.abs(rng.normal(0.0, S_EQ8, size=(n, 6)))
    u = (sig / S_EQ8).sum(axis=1)
    y = rng.random(n) < 1.0 / (1.0 + np.exp(-(3.5 - 0.6 * u)))
    return [dict(zip(FEATURES, map(float, s))) for s in sig], [bool(v) for v in y]


def _best_us_per_call(fn, xs, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        for x in xs:
            fn(x)
        best = min(best, (time.perf_counter_ns() - t0) / len(xs) / 1e3)
    return best


def _best_outcomes_per_s(make, xs, ys, repeat: int) -> float:
    best = 0.0
    for _ in range(repeat):
        m = make()
        t0 = time.perf_counter_ns()
        for x, y in zip(xs, ys):
            m.learn_one(x, y)
        best = max(best, len(xs) / ((time.perf_counter_ns() - t0) / 1e9))
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="sigma vectors (and outcomes learned)")
    ap.add_argument("--repeat", type=int, default=5, help="passes; the best is reported")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="--repeat 2")
    args = ap.parse_args(argv)
    if args.quick:
        args.repeat = 2

    train_x, train_y = _data(args.n, args.seed)
    query_x, _ = _data(args.n, args.seed + 1)
    model = RiskModel()
    for x, y in zip(train_x, train_y):
        model.learn_one(x, y)
    gnb = model._gnb  # the very river instance RiskModel learned through

    max_dp = 0.0
    n_diff = 0
    for x in query_x:
        ours, theirs = model.predict_proba_one(x), gnb.predict_proba_one(x)
        n_diff += ours != {True: theirs[True], False: theirs[False]}
        max_dp = max(max_dp, abs(ours[True] - theirs[True]), abs(ours[False] - theirs[False]))

    t_river = _best_us_per_call(gnb.predict_proba_one, query_x, args.repeat)
    t_fast = _best_us_per_call(model.predict_proba_one, query_x, args.repeat)
    tuples = [tuple(x.values()) for x in query_x]
    t_fast_tuple = _best_us_per_call(model.predict_proba_one, tuples, args.repeat)
    t_assess = _best_us_per_call(model.assess, query_x, args.repeat)

    r_ours = _best_outcomes_per_s(RiskModel, train_x, train_y, args.repeat)
    r_river = _best_outcomes_per_s(naive_bayes.GaussianNB, train_x, train_y, args.repeat)

    print(f"predict_proba_one on {args.n} sigma vectors (model trained on {args.n} outcomes)")
    print(f"  river GaussianNB      {t_river:8.2f} µs/call")
    print(f"  RiskModel fast (dict) {t_fast:8.2f} µs/call   ratio {t_river / t_fast:5.1f}x")
    print(f"  RiskModel fast (tuple){t_fast_tuple:8.2f} µs/call   ratio {t_river / t_fast_tuple:5.1f}x")
    print(f"  RiskModel.assess      {t_assess:8.2f} µs/call   (p + log evidence + both OOD tests)")
    print(f"  max |Δp| = {max_dp:.3g}; dicts differing: {n_diff}/{len(query_x)}")
    print(f"learn_one rebuild of {args.n} outcomes")
    print(f"  river GaussianNB      {r_river:10.0f} outcomes/s")
    print(f"  RiskModel             {r_ours:10.0f} outcomes/s   ({r_river / r_ours:4.1f}x slower: validation, cache, OOD references)")
    return 0 if n_diff == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
