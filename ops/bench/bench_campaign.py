"""The paper's campaign, replicated in-process: 1000 sampled interactions per seed (issue 16).

For each seed, the detections ``imrisk mission run --seed S`` would draw
(``plan_detections``, eq. 8-10), the physics its sim workers would run
(``Simulator.run(estimate, task.start_pose)`` under the default configuration key), and
the prequential GNB (``RiskModel``; test then train, the first interaction unscored) —
without the bus, so it is cheap enough to repeat.  Prints per seed the successes, the
accuracy, Table 1 and the failure modes beside the paper's (641; 0.67; 127/231/98/543),
and whether each lies in the paper's binomial 95 % interval; writes
``results/campaign.{md,json}`` (``campaign-quick.*`` with ``--quick``).

    nice python -m imrisk.ops.bench.bench_campaign [--n 1000] [--seeds 0 1 2] [--quick]
"""

from __future__ import annotations

import argparse
import collections
import json
import multiprocessing as mp
import time
from pathlib import Path

from imrisk.consumers.analysis.report import wilson_ci95
from imrisk.ops.bench.bench_sensitivity import RESULTS, _detections, _gnb, _run_chunk

PAPER = dict(successes=641, n=1000, accuracy_k=670, accuracy_n=999, confusion={"FF": 127, "FS": 231, "SF": 98, "SS": 543})


def campaign(seed: int, n: int, pool, progress=None) -> dict:
    from imrisk.producers.task import DEFAULT_TASK
    from imrisk.producers.registry import CONFIG_KEY, CONFIGS
    task, config = DEFAULT_TASK, CONFIGS[CONFIG_KEY]
    ests, sigmas = _detections(task, n, seed)
    jobs = [(("campaign", seed), ests[i:i + 25], task.start_pose, (task, config)) for i in range(0, n, 25)]
    res = []
    for _, rs in pool.imap(_run_chunk, jobs):
        res += rs
        if progress is not None:
            progress.update(len(rs))
    ys = [s for s, _ in res]
    acc, cm = _gnb(sigmas, ys)
    k = int(sum(ys))
    lo, hi = wilson_ci95(PAPER["successes"], PAPER["n"])
    alo, ahi = wilson_ci95(PAPER["accuracy_k"], PAPER["accuracy_n"])
    return dict(seed=seed, n=n, config_key=CONFIG_KEY, successes=k, success_in_paper_ci95=lo <= k / n <= hi,
                within_30_of_641=abs(k * 1000 / n - 641) <= 30, gnb_accuracy=acc,
                accuracy_in_paper_ci95=acc is not None and alo <= acc <= ahi,
                accuracy_within_4_points=acc is not None and abs(acc - 0.67) <= 0.04, confusion=cm,
                failure_modes=dict(collections.Counter(m for _, m in res if m != "none")))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="interactions per seed (default 1000, the paper's)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="perception seeds (default 0 1 2)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="--n 200 --seeds 0, campaign-quick.* outputs")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    from tqdm import tqdm
    from imrisk.schemas.errors import ConfigError
    if args.n < 10:
        raise ConfigError("must be >= 10", field="--n", value=args.n)
    suffix = ""
    if args.quick:
        args.n, args.seeds, suffix = 200, [0], "-quick"
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(args.workers) as pool, \
            tqdm(total=args.n * len(args.seeds), unit="int", desc="campaign", disable=args.no_progress) as bar:
        rows = [campaign(s, args.n, pool, bar) for s in args.seeds]
    wall = time.perf_counter() - t0
    p = PAPER["confusion"]
    lines = [f"| seed | successes / {args.n} | within ±30 of 641 | GNB accuracy | within 0.67 ± 0.04 | FF/FS/SF/SS | failure modes |",
             "|---:|---:|:---:|---:|:---:|---|---|"]
    for r in rows:
        c = r["confusion"]
        lines.append(f"| {r['seed']} | {r['successes']} | {'yes' if r['within_30_of_641'] else 'no'} | "
                     f"{r['gnb_accuracy']:.3f} | {'yes' if r['accuracy_within_4_points'] else 'no'} | "
                     f"{c['FF']}/{c['FS']}/{c['SF']}/{c['SS']} | "
                     + ", ".join(f"{m} {v}" for m, v in sorted(r["failure_modes"].items())) + " |")
    mean_k = sum(r["successes"] for r in rows) / len(rows)
    mean_acc = sum(r["gnb_accuracy"] for r in rows) / len(rows)
    lines += [f"| paper | 641 | | 0.671 | | {p['FF']}/{p['FS']}/{p['SF']}/{p['SS']} | |", "",
              f"Mean over seeds {args.seeds}: {mean_k:.1f} successes per {args.n}, GNB accuracy {mean_acc:.3f} "
              f"({rows[0]['config_key']}; {len(rows) * args.n} interactions in {wall:.0f} s on {args.workers} workers)."]
    md = "\n".join(lines) + "\n"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"campaign{suffix}.md").write_text("# imrisk bench campaign\n\n" + md)
    (out / f"campaign{suffix}.json").write_text(json.dumps(dict(rows=rows, wall_s=round(wall, 1)), indent=1))
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
