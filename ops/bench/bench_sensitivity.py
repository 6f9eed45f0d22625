"""Sensitivity of the simulated campaign to the grasp's free parameters (issue 16).

The paper fixes the task (ξ₀, ⁰T_d, f_a with 5 cm and 10 cm/rad) and says the Panda
grasps the part "by its extended flange"; it does not give the geometry that decides how
much estimation offset a grasp tolerates.  This bench varies each free parameter of the
grasp one at a time around the default (:data:`imrisk.producers.registry.CONFIG_KEY`),
over a physically plausible range (the reason for each range is next to it in
:data:`KNOBS`), and reports for every value, on the *same* sampled detections (the
mission's own sampler, eq. 8-10, ``plan_detections`` with a fixed seed):

* the success rate (with a Wilson 95 % interval) beside the paper's 641/1000;
* the prequential GNB accuracy (river GaussianNB via ``RiskModel``, test-then-train in
  interaction order, the first interaction unscored — the paper's 670 of 999);
* the failure-mode mix (``missed_grasp``, ``dropped``, ``tipped``, ``inaccurate``).

Outputs (``--out``, default ``ops/bench/results/``): ``sensitivity.png`` (one panel per
parameter), ``sensitivity.json`` and ``sensitivity.md`` (``sensitivity-quick.*`` with
``--quick``).  The default configuration is the named baseline: every point also prints
its success rate as a ratio to it (same run, same detections).

    nice python -m imrisk.ops.bench.bench_sensitivity [--n 300] [--seed 7] [--quick] [--workers 2]

Physics runs in-process (``producers.sim.Simulator``, one per worker process), no bus:
the outcomes are the ones a mission with the same plan would get (the worker runs the
same ``Simulator.run(estimate, task.start_pose)``).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PAPER_SUCCESS, PAPER_N, PAPER_ACCURACY = 641, 1000, 0.67
MODES = ("missed_grasp", "dropped", "tipped", "inaccurate")
RESULTS = Path(__file__).resolve().parent / "results"


@dataclass(frozen=True)
class Knob:
    """One swept parameter: ``where`` is ``"part"`` (FlangePart) or ``"config"`` (SimConfig)."""

    name: str
    where: str
    label: str
    unit: str
    scale: float  # SI value × scale = the plotted number
    values: tuple[float, ...]
    reason: str


# Ranges: what a real Panda-and-part setup could plausibly have.  The part is a stand-in
# (the paper's Fig. 3 gives no dimensions); the flange is 7 cm long (u 3..10 cm),
# 3.5 cm tall.
KNOBS: tuple[Knob, ...] = (
    Knob("grasp_u_m", "part", "grasp centre along flange", "cm", 100.0,
         (0.065, 0.080, 0.0895, 0.095),
         "from the flange's middle (6.5 cm) to the rim: at 8.95 cm (default) the 21 mm pad's outer "
         "edge is flush with the rim (10 cm); 9.5 cm puts 5.5 mm of pad past it (a grasp aimed at "
         "the end face)"),
    Knob("grasp_tip_h_m", "part", "fingertip height (depth = 3.5 cm - h)", "cm", 100.0,
         (0.005, 0.010, 0.015, 0.017, 0.020, 0.025),
         "tips 5 mm above the ground (a deep grasp: clearance for a real arm's ~mm repeatability) "
         "to 2.5 cm (1 cm of pad on the 3.5 cm flange: a shallow grasp); default 1.7 cm (v2: 1.5)"),
    Knob("pad_width_m", "config", "finger pad width", "mm", 1000.0,
         (0.012, 0.021, 0.030),
         "stock Franka fingertip 21 mm (collision mesh); custom/printed fingertips 12-30 mm"),
    Knob("flange_width_m", "part", "flange width across the grip", "cm", 100.0,
         (0.025, 0.035, 0.045, 0.055),
         "a cast flange 2.5-5.5 cm thick (v1 had 2.5); the Panda opens 8 cm, so the lateral "
         "clearance per side is (8 cm - width)/2"),
    Knob("lateral_friction", "part", "part friction μ (× finger 1.0)", "", 1.0,
         (0.3, 0.5, 0.8, 1.0),
         "brass on steel/aluminium fingertips ≈ 0.3-0.5 (dry), on rubber pads 0.6-1.0; "
         "Bullet multiplies the pair's coefficients (finger 1.0 from the URDF)"),
    Knob("open_width_m", "config", "pre-grasp opening", "cm", 100.0,
         (0.060, 0.070, 0.080),
         "flange + 1.5 cm (a tight pre-grasp posture of a grasp planner) to the Panda's 8 cm "
         "maximum (pymoveit2's Panda open position, the paper's stack; default)"),
    Knob("pre_grasp_m", "config", "approach height", "cm", 100.0,
         (0.04, 0.08, 0.12),
         "pre-grasp stand-off of MoveIt-style pick pipelines: 3-12 cm above the grasp"),
    Knob("descend_s", "config", "descent time (8 cm)", "s", 1.0,
         (0.15, 0.30, 0.60),
         "default 0.60 s (v2: 0.30); smoothstep peak 0.8 / 0.4 / 0.2 m/s: Panda max Cartesian speed 1.7 m/s; MoveIt "
         "pick demos scale velocity to 0.1-0.5"),
    Knob("stop_force_n", "config", "descent guard", "N", 1.0,
         (5.0, 20.0, 100.0),
         "libfranka's collision behaviour thresholds are 10-100 N (default ~20 N); "
         "100 N stands for 'no reflex' within the contacts seen"),
    Knob("grip_force_n", "config", "grip force per finger", "N", 1.0,
         (10.0, 40.0, 70.0),
         "Franka Hand: 70 N continuous, 140 N peak; 10 N is a gentle grasp of a 0.5 kg part"),
)


def _point(knob: Knob | None, value: float | None):
    """(task, config) for one point: the defaults with one field replaced."""
    from imrisk.producers.task import DEFAULT_TASK
    from imrisk.producers.registry import CONFIG_KEY, CONFIGS
    task, config = DEFAULT_TASK, CONFIGS[CONFIG_KEY]
    if knob is None:
        return task, config
    if knob.where == "part":
        task = task.with_part(dataclasses.replace(task.part, **{knob.name: value}))
    else:
        config = dataclasses.replace(config, **{knob.name: value})
    return task, config


# ---------------------------------------------------------------- worker side
_SIMS: "collections.OrderedDict" = collections.OrderedDict()


def _run_chunk(job):
    """Run detections ``idx`` of point ``key``; one Simulator per point, two cached."""
    from imrisk.producers.sim import Simulator
    key, ests, true_pose, (task, config) = job
    if key not in _SIMS:
        if len(_SIMS) >= 2:
            _SIMS.popitem(last=False)[1].close()
        _SIMS[key] = Simulator(task, config)
    sim = _SIMS[key]
    return key, [(r.success, r.failure_mode) for r in (sim.run(e, true_pose) for e in ests)]


# ---------------------------------------------------------------- parent side
def _detections(task, n: int, seed: int):
    from imrisk.producers.mission import MissionPlan, plan_detections
    plan = MissionPlan("bench-sensitivity", interactions=n, seed=seed, task=task)
    dets = list(plan_detections(plan))
    return [d.estimated_pose.as_array() for d in dets], [list(d.sigma) for d in dets]


def _gnb(sigmas, successes) -> tuple[float | None, dict[str, int]]:
    from imrisk.consumers.core.metrics import PrequentialMetrics
    from imrisk.consumers.core.model import RiskModel
    model, metrics = RiskModel(), PrequentialMetrics()
    for s, y in zip(sigmas, successes):
        p = model.predict_proba_one(s)
        metrics.update(None if p is None else p[True], bool(y))
        model.learn_one(s, bool(y))
    return metrics.accuracy, metrics.confusion


def sweep(knobs, n: int, seed: int, workers: int, chunk: int = 25, progress: bool = True) -> list[dict]:
    """Every (knob, value) point plus the baseline, on the same ``n`` detections each."""
    from tqdm import tqdm

    from imrisk.consumers.analysis.report import wilson_ci95
    points = [("baseline", None, None)] + [(k.name, k, v) for k in knobs for v in k.values]
    jobs, meta = [], {}
    for name, knob, value in points:
        key = f"{name}={value}"
        task, config = _point(knob, value)
        ests, sigmas = _detections(task, n, seed)
        meta[key] = dict(knob=name, value=value, sigmas=sigmas, results={})
        for i in range(0, n, chunk):
            jobs.append((key, i, ests[i:i + chunk], task.start_pose, (task, config)))
    done = collections.defaultdict(dict)
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool, tqdm(total=len(points) * n, unit="int", desc="sensitivity",
                                        disable=not progress, smoothing=0.05) as bar:
        for (key, i), (_, res) in zip(((j[0], j[1]) for j in jobs),
                                      pool.imap(_run_chunk, [(j[0], j[2], j[3], j[4]) for j in jobs])):
            done[key][i] = res
            bar.update(len(res))
    out = []
    for name, knob, value in points:
        key = f"{name}={value}"
        res = [r for i in sorted(done[key]) for r in done[key][i]]
        ys = [s for s, _ in res]
        k = int(sum(ys))
        acc, cm = _gnb(meta[key]["sigmas"], ys)
        modes = collections.Counter(m for _, m in res)
        out.append(dict(knob=name, value=value, n=n, successes=k, success_rate=k / n,
                        success_ci95=wilson_ci95(k, n), gnb_accuracy=acc, confusion=cm,
                        majority_baseline=max(k, n - k) / n,
                        failure_modes={m: modes.get(m, 0) for m in MODES}))
    return out


def _default_value(knob: Knob) -> float:
    task, config = _point(None, None)
    return getattr(task.part if knob.where == "part" else config, knob.name)


def plot(rows: list[dict], knobs, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    base = next(r for r in rows if r["knob"] == "baseline")
    ncol = min(4, len(knobs) + 1)
    nrow = -(-len(knobs) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.4 * nrow), squeeze=False)
    colors = dict(missed_grasp="tab:red", dropped="tab:orange", tipped="tab:purple", inaccurate="tab:brown")
    for ax, knob in zip(axes.flat, knobs):
        rs = [r for r in rows if r["knob"] == knob.name]
        x = np.array([r["value"] * knob.scale for r in rs])
        sr = np.array([r["success_rate"] for r in rs])
        lo = sr - np.array([r["success_ci95"][0] for r in rs])
        hi = np.array([r["success_ci95"][1] for r in rs]) - sr
        ax.errorbar(x, sr, yerr=[lo, hi], fmt="o-", color="tab:blue", lw=2, capsize=3, label="success rate (95% CI)")
        acc = np.array([np.nan if r["gnb_accuracy"] is None else r["gnb_accuracy"] for r in rs])
        ax.plot(x, acc, "s--", color="tab:green", lw=1.5, label="GNB prequential accuracy")
        n = rs[0]["n"]
        bottom = np.zeros(len(rs))
        width = 0.6 * (np.min(np.diff(x)) if len(x) > 1 else 1.0)
        for m in MODES:
            share = np.array([r["failure_modes"][m] / n for r in rs])
            ax.bar(x, share, width=width, bottom=bottom, color=colors[m], alpha=0.35,
                   label=f"failures: {m}")
            bottom += share
        ax.axhline(PAPER_SUCCESS / PAPER_N, color="tab:blue", ls=":", lw=1, label="paper success 0.641")
        ax.axhline(PAPER_ACCURACY, color="tab:green", ls=":", lw=1, label="paper accuracy 0.67")
        ax.axvline(_default_value(knob) * knob.scale, color="k", ls="-", lw=0.8, alpha=0.5, label="default")
        ax.set_ylim(0, 1.02)
        ax.set_xlabel(f"{knob.label} [{knob.unit}]" if knob.unit else knob.label)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(knobs):]:
        ax.axis("off")
    h, lab = axes.flat[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower right", fontsize=8, ncol=2, bbox_to_anchor=(0.99, 0.02))
    fig.suptitle(f"{title}\nbaseline {base['successes']}/{base['n']} successes, GNB accuracy "
                 f"{base['gnb_accuracy']:.3f}; paper 641/1000, 0.67", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(rows: list[dict], knobs) -> str:
    reasons = {k.name: k.reason for k in knobs}
    lines = ["| parameter | value | successes | rate [95% CI] | ratio to baseline | GNB acc | majority | "
             + " | ".join(MODES) + " |", "|" + "---|" * (7 + len(MODES))]
    base = next(r for r in rows if r["knob"] == "baseline")
    for r in rows:
        acc = "–" if r["gnb_accuracy"] is None else f"{r['gnb_accuracy']:.3f}"
        lo, hi = r["success_ci95"]
        v = "defaults" if r["value"] is None else f"{r['value']:g}"
        lines.append(f"| {r['knob']} | {v} | {r['successes']}/{r['n']} | {r['success_rate']:.3f} [{lo:.3f}, {hi:.3f}] | "
                     f"{r['success_rate'] / max(base['success_rate'], 1e-9):.2f} | {acc} | {r['majority_baseline']:.3f} | "
                     + " | ".join(str(r["failure_modes"][m]) for m in MODES) + " |")
    lines += ["", "Ranges and their reasons:", ""] + [f"- `{k}`: {v}" for k, v in reasons.items()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="sampled interactions per point (default 200)")
    ap.add_argument("--seed", type=int, default=7, help="perception seed (the same detections at every point)")
    ap.add_argument("--workers", type=int, default=2, help="physics processes (default 2)")
    ap.add_argument("--only", nargs="*", default=None, metavar="KNOB", help="sweep only these parameters")
    ap.add_argument("--out", default=str(RESULTS), help="directory for the PNG, JSON and markdown")
    ap.add_argument("--quick", action="store_true", help="n 40, three values per parameter, *-quick outputs")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    from imrisk.schemas.errors import ConfigError
    if args.n < 10:
        raise ConfigError("must be >= 10", field="--n", value=args.n)
    if not 1 <= args.workers <= 64:
        raise ConfigError("must be 1..64", field="--workers", value=args.workers)
    knobs = KNOBS
    if args.only:
        unknown = set(args.only) - {k.name for k in KNOBS}
        if unknown:
            raise ConfigError(f"known: {', '.join(k.name for k in KNOBS)}", field="--only", value=sorted(unknown))
        knobs = tuple(k for k in KNOBS if k.name in args.only)
    suffix = ""
    if args.quick:
        args.n, suffix = 40, "-quick"
        knobs = tuple(dataclasses.replace(k, values=(k.values[0], k.values[len(k.values) // 2], k.values[-1]))
                      for k in knobs)
    from imrisk.producers.registry import CONFIG_KEY
    t0 = time.perf_counter()
    rows = sweep(knobs, args.n, args.seed, args.workers, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    title = f"imrisk bench sensitivity: {CONFIG_KEY}, n={args.n} per point, seed {args.seed}"
    plot(rows, knobs, out / f"sensitivity{suffix}.png", title)
    (out / f"sensitivity{suffix}.json").write_text(json.dumps(
        dict(config_key=CONFIG_KEY, n=args.n, seed=args.seed, wall_s=round(wall, 1),
             knobs=[dataclasses.asdict(k) for k in knobs], rows=rows), indent=1))
    md = markdown(rows, knobs)
    (out / f"sensitivity{suffix}.md").write_text(f"# {title}\n\n{md}")
    print(md)
    pts = len(rows) * args.n
    print(f"{pts} interactions in {wall:.0f} s ({pts / wall:.1f}/s on {args.workers} workers); "
          f"wrote {out / f'sensitivity{suffix}.png'}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    raise SystemExit(main())
