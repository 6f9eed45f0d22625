"""Benchmark of post-mission analysis (a script, not a test).

    python -m imrisk.ops.bench.bench_report [--big 1000000] [--work DIR]

- ``report`` on a synthetic 1k-interaction store (tables, 4 figures, 10 reshuffled
  river re-runs for Figure 5) and on a 1M-interaction store (tables, figures with
  Figure 5's reshuffles skipped (--shuffles 0) and Figure 4 subsampled to 20k points;
  the 1M store's predictions come from the vectorised numpy twin of river's GNB,
  river itself would need ~3 min for 1M predict_proba_one calls);
- ``.rrd`` size and write time per interaction (with and without the Panda meshes,
  60 trajectory samples per interaction), fixed cost measured with one interaction.

Timings swing up to 2x on a shared 2-core machine; compare ratios.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path


def _t(fn, *a, **kw):
    t0 = time.perf_counter()
    r = fn(*a, **kw)
    return r, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    from imrisk.consumers.analysis.rerun_log import record_mission
    from imrisk.producers.synthetic import write_mission
    from imrisk.ops.cmd_report import write_report

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--big", type=int, default=1_000_000, help="interactions of the big store")
    ap.add_argument("--work", default=None, help="scratch directory (default: a temp dir, removed)")
    ap.add_argument("--quick", action="store_true", help="--big 100000")
    args = ap.parse_args(argv)
    if args.quick:
        args.big = 100_000
    work = Path(args.work or tempfile.mkdtemp(prefix="bench-report-"))
    res: dict[str, object] = {}
    try:
        s1 = work / "s1k"
        _, res["gen_1k_s"] = _t(write_mission, s1, "m1k", 1000, 0)
        r, res["report_1k_total_s"] = _t(write_report, s1, work / "out1k", ["m1k"], shuffles=10)
        res["report_1k_breakdown_s"] = {k: round(v, 3) for k, v in r["timings_s"].items()}
        _, res["report_1k_tables_only_s"] = _t(write_report, s1, None, ["m1k"], figures=False)

        sb = work / "sbig"
        _, res["gen_big_s"] = _t(write_mission, sb, "mbig", args.big, 0, engine="numpy", segment_rows=50_000)
        _, res["report_big_tables_only_s"] = _t(write_report, sb, None, ["mbig"], figures=False)
        r, res["report_big_total_s"] = _t(write_report, sb, work / "outbig", ["mbig"], shuffles=0)
        res["report_big_breakdown_s"] = {k: round(v, 3) for k, v in r["timings_s"].items()}
        res["big_interactions"] = args.big
        res["big_note"] = "Figure 5 reshuffles skipped (--shuffles 0); Figure 4 draws a 20k random subsample"

        sr = work / "srrd"
        write_mission(sr, "mr", 100, 0, trajectories=True, samples_per_interaction=60)
        for robot in (True, False):
            one = record_mission(sr, "mr", work / f"one-{robot}.rrd", interaction=1, robot=robot)
            full = record_mission(sr, "mr", work / f"all-{robot}.rrd", robot=robot)
            k = "with_robot" if robot else "no_robot"
            res[f"rrd_{k}"] = {
                "fixed_bytes": one.bytes, "fixed_s": round(one.seconds, 3),
                "per_interaction_bytes": round((full.bytes - one.bytes) / 99),
                "per_interaction_ms": round(1000 * (full.seconds - one.seconds) / 99, 3),
                "total_100_bytes": full.bytes, "total_100_s": round(full.seconds, 3)}
        for k, v in res.items():
            if isinstance(v, float):
                res[k] = round(v, 3)
        print(json.dumps(res, indent=1))
    finally:
        if not args.work:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
