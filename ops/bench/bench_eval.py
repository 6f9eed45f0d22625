"""`imrisk bench eval`: what `imrisk eval` costs on 10 000 generated rows, beside the GNB alone.

The baseline, same run, same rows: the paper's GNB alone, folded prequentially
(``RiskModel.assess`` + ``learn_one`` per row: the model and both of its OOD tests, the
predictor core's work before issue #14). Measured against it:

1. **fold**: the PredictorCore fold that ``imrisk eval`` runs (the rows' Detections and
   Outcomes, one mission, prequential: five experts, their calibrators, the mixture, the
   conformal OOD test, metrics, Predictions), in µs per row and as a ratio to the baseline;
2. **scores**: every model's five scores with 200 bootstrap resamples (``evaluate``
   without the fold);
3. **process**: ``imrisk eval --data FILE --json`` as a process, start to exit, against the
   issue's budget of 5 s: wall and CPU seconds, with the load average (what the machine's
   other work costs shows as the gap between the two).

The in-process figures are CPU seconds, best of ``--repeat``; the process figure is the
best wall time of ``--repeat`` runs with its own CPU time. The rows are
:func:`~imrisk.producers.reallike.reallike_stream` (seed 0, 30 % failures).

    python -m imrisk.ops.bench.bench_eval [--rows 10000] [--repeat 3] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

BUDGET_S = 5.0


def _cpu(fn) -> float:
    t = time.process_time()
    fn()
    return time.process_time() - t


def gnb_alone(rows: list[list[float]], ys: list[bool]) -> None:
    """The baseline: the paper's GNB (and its OOD tests) alone, prequentially."""
    from imrisk.consumers.core.model import RiskModel
    m = RiskModel()
    for x, y in zip(rows, ys):
        m.assess(x)
        m.learn_one(x, y)


def measure(n: int = 10_000, repeat: int = 3) -> dict:
    from imrisk.ops.cmd_eval import evaluate, events_of, fold, read_data
    from imrisk.producers.reallike import reallike_stream, write_csv
    s = reallike_stream(n, 0, failure_rate=0.3)
    rows = [[float(v) for v in r] for r in s.sigma]
    ys = [bool(v) for v in s.success]
    res: dict = {"rows": n, "repeat": repeat}
    with tempfile.TemporaryDirectory() as d:
        f = os.path.join(d, "reallike.csv")
        write_csv(f, s)
        data = read_data(f)
        base = fold_s = events_s = eval_s = float("inf")
        for _ in range(repeat):  # interleaved, so a burst of load hits every figure alike
            base = min(base, _cpu(lambda: gnb_alone(rows, ys)))
            events_s = min(events_s, _cpu(lambda: events_of(data)))
            dets, outs = events_of(data)
            fold_s = min(fold_s, _cpu(lambda: fold(dets, outs)))
            eval_s = min(eval_s, _cpu(lambda: evaluate(data, bootstrap=200)))
        res.update({"gnb_alone_cpu_s": base, "events_cpu_s": events_s, "fold_cpu_s": fold_s,
                    "evaluate_cpu_s": eval_s, "scores_cpu_s": max(0.0, eval_s - events_s - fold_s)})
        wall = cpu = float("inf")
        for _ in range(repeat):
            c0, t0 = os.times(), time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "eval", "--data", f, "--json"],
                               capture_output=True, text=True)
            dt, c1 = time.perf_counter() - t0, os.times()
            if r.returncode != 0:
                raise SystemExit(f"imrisk eval failed: {r.stderr[-2000:]}")
            if dt < wall:
                wall = dt
                cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
        res.update({"process_wall_s": wall, "process_cpu_s": cpu, "loadavg": list(os.getloadavg())})
    return res


def render(r: dict) -> str:
    n = r["rows"]
    us = lambda s: 1e6 * s / n  # noqa: E731
    return "\n".join([
        f"imrisk eval on {n} generated rows (CPU, best of {r['repeat']}; baseline: the paper's GNB alone, same run):",
        f"  GNB alone (assess + learn)       {us(r['gnb_alone_cpu_s']):7.1f} us/row  = 1.00x",
        f"  PredictorCore fold (eval's)      {us(r['fold_cpu_s']):7.1f} us/row  = {r['fold_cpu_s'] / r['gnb_alone_cpu_s']:.2f}x",
        f"  building the events              {us(r['events_cpu_s']):7.1f} us/row  = {r['events_cpu_s'] / r['gnb_alone_cpu_s']:.2f}x",
        f"  scores + 200 bootstrap resamples {us(r['scores_cpu_s']):7.1f} us/row  = {r['scores_cpu_s'] / r['gnb_alone_cpu_s']:.2f}x",
        f"  evaluate() in all                {r['evaluate_cpu_s']:7.2f} s CPU   = {r['evaluate_cpu_s'] / r['gnb_alone_cpu_s']:.2f}x",
        f"  `imrisk eval --json` as a process: {r['process_wall_s']:.2f} s wall ({r['process_wall_s'] / BUDGET_S:.2f} x the "
        f"{BUDGET_S:g} s budget), {r['process_cpu_s']:.2f} s CPU; load average "
        f"{' '.join(f'{x:.1f}' for x in r['loadavg'])} on {os.cpu_count()} cores",
    ])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m imrisk.ops.bench.bench_eval", description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=10_000)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--quick", action="store_true", help="--repeat 1")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None, metavar="FILE", help="also write the figures to FILE (markdown)")
    a = p.parse_args(argv)
    if a.rows < 100 or a.repeat < 1:
        p.error("--rows >= 100 and --repeat >= 1")
    r = measure(a.rows, 1 if a.quick else a.repeat)
    print(json.dumps(r) if a.json else render(r))
    if a.out:
        with open(a.out, "w") as f:
            f.write(f"# imrisk bench eval\n\n```\n{render(r)}\n```\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
