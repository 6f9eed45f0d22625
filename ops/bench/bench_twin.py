"""`imrisk bench twin`: the physics twin's cost per interaction and the skill it buys.

For a mission's detections (``imrisk mission run --seed S``'s, eq. 8-10, the same
``plan_detections``, stamped with the source and seq its publisher gives them) this bench

1. runs, on ``--procs`` processes under ``nice`` (in-process pybullet, no bus), each
   detection's task (the plain interaction: planned from its estimate, executed on the
   part at the true pose) and its Twin (``producers/twin.py`` :func:`run_twin`, the
   function the sim worker runs: K simulations with offsets ~ N(0, sigma^2)); the two are
   timed in the same process on the same detections, so ``twin / plain`` is a same-run
   ratio (sims/s and seconds per interaction beside it);
2. folds the events (Detection, Twin, Outcome per interaction, in mission order) through
   the real :class:`~imrisk.consumers.core.predictor.PredictorCore` twice — with the twin
   (``twin=True``) and without (cold, the default experts) — timing the fold per
   interaction, and scores interactions 101-N (the paper's evaluation set): Brier of the
   published probability, of the twin expert alone, of the plain ``(k + 1) / (K + 2)``
   (``twin_beta11``: what the expert's empirical-Bayes prior improves on) and of the GNB;
3. prints the skill captured, ``(Brier_const - Brier) / (Brier_const - Brier_oracle)``:
   against ``--oracle FILE`` (an ``imrisk bench oracle`` JSON, as ``imrisk report --oracle``
   computes it, with the range the oracle Brier's 95 % interval allows; without the flag,
   ``bench oracle``'s own ``oracle_figures`` on this run's twins: M = N sigma by eq. 8,
   R = K offsets each, the same config), and against the
   stream's own oracle estimate from its twins, ``mean k (K - k) / (K (K - 1))`` over the
   scored interactions (unbiased for E[p(1-p)] on these very sigma; independent of the
   outcomes scored), with a 95 % bootstrap interval over interactions.

Everything is written to ``--out`` (default ``bench-twin.json``), the running Brier of each
series to the PNG beside it (``bench-twin.png``); ``--from FILE`` refolds
an earlier run's simulations without simulating again. ``--quick``: 200 interactions,
K = 16. Full: 1000 interactions, K = 32 (33,000 simulations: ~35 min on 2 loaded cores).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from imrisk.ops.bench.common import probabilities


def _detections(n: int, seed: int, mission_id: str):
    from imrisk.producers.mission import MissionPlan, plan_detections
    plan = MissionPlan(mission_id, interactions=n, seed=seed)
    # as the mission's detection publisher stamps them: source perception-1, seq = interaction
    return [replace(d, source=plan.source, seq=d.interaction_id) for d in plan_detections(plan)]


def _sim_chunk(args):
    n, seed, mission_id, k, ids = args
    from imrisk.ops.bench import nice_at_least
    nice_at_least(5)
    from imrisk.producers.sim import Simulator
    from imrisk.producers.twin import run_twin
    dets = {d.interaction_id: d for d in _detections(n, seed, mission_id)}
    rows = []
    with Simulator() as sim:
        for i in ids:
            det = dets[i]
            t0 = time.perf_counter()
            res = sim.run(det.estimated_pose.as_array(), sim.task.start_pose)
            plain_s = time.perf_counter() - t0
            wins: list = []
            tw = run_twin(sim, det, k, "bench", wins)
            rows.append({"interaction_id": i, "success": bool(res.success), "failure_mode": res.failure_mode,
                         "plain_s": plain_s, "n_success": tw.n_success, "n_sims": tw.n_sims, "seed": tw.seed,
                         "twin_s": tw.sim_s, "twin_outcomes": [int(w) for w in wins]})
    return rows


def simulate(n: int, k: int, seed: int, procs: int, mission_id: str, checkpoint: Path | None = None) -> dict:
    """Chunks of 10 interactions; each finished chunk is appended to ``checkpoint`` (JSON
    lines: a header, then rows), so a run stopped early can still be scored (``--from``)."""
    chunks = [list(range(i, min(n, i + 9) + 1)) for i in range(1, n + 1, 10)]
    from tqdm import tqdm
    bar = tqdm(total=n, desc=f"plain + twin (K={k})", unit="int", file=sys.stderr)
    head = {"n": n, "k": k, "seed": seed, "procs": procs, "mission_id": mission_id}
    rows: list = []
    t0 = time.perf_counter()
    ck = open(checkpoint, "w") if checkpoint is not None else None
    if ck:
        ck.write(json.dumps(head) + "\n")
    with ProcessPoolExecutor(procs) as ex:
        for part in ex.map(_sim_chunk, [(n, seed, mission_id, k, c) for c in chunks]):
            rows += part
            bar.update(len(part))
            if ck:
                ck.writelines(json.dumps(r) + "\n" for r in part)
                ck.flush()
    bar.close()
    if ck:
        ck.close()
    return {**head, "wall_s": time.perf_counter() - t0, "rows": sorted(rows, key=lambda r: r["interaction_id"])}


def load_sim(path: str) -> dict:
    """An earlier ``--out`` JSON, or a checkpoint (JSON lines) of a run stopped early: then
    the interactions 1 … m that all finished (the first gap ends it)."""
    text = Path(path).read_text()
    if not text.lstrip().startswith("{\"n\""):
        return json.loads(text)["sim"]
    lines = [json.loads(x) for x in text.splitlines() if x.strip()]
    head, rows = lines[0], {r["interaction_id"]: r for r in lines[1:]}
    m = 0
    while m + 1 in rows:
        m += 1
    return {**head, "n": m, "wall_s": None, "rows": [rows[i] for i in range(1, m + 1)], "stopped_early": m < head["n"]}


def events(sim: dict):
    """(Detection, Twin, Outcome) per interaction, as the mission would log them."""
    from imrisk.schemas import Outcome, Twin
    dets = _detections(sim["n"], sim["seed"], sim["mission_id"])
    out = []
    for det, r in zip(dets, sim["rows"]):
        env = dict(mission_id=det.mission_id, interaction_id=det.interaction_id)
        tw = Twin(**env, source="bench", seq=det.interaction_id, detection_source=det.source, detection_seq=det.seq,
                  model_key=det.model_key, status="ok", n_sims=r["n_sims"], n_success=r["n_success"], seed=r["seed"],
                  sim_s=r["twin_s"], worker="bench")
        oc = Outcome(**env, source="bench", seq=det.interaction_id, success=r["success"],
                     failure_mode=r["failure_mode"], worker="bench")
        out.append((det, tw, oc))
    return out


def fold(evs, twin: bool) -> tuple[list, float]:
    """Predictions in interaction order, and the fold's seconds per interaction."""
    from imrisk.consumers.core.predictor import PredictorCore
    from imrisk.schemas import Prediction
    core = PredictorCore("prequential", metrics_every=10**12, twin=twin)
    preds = []
    t0 = time.perf_counter()
    for det, tw, oc in evs:
        if twin:
            core.on_twin(tw)
        preds += [e for e in core.on_detection(det) if isinstance(e, Prediction)]
        core.on_outcome(oc)
    return preds, (time.perf_counter() - t0) / max(1, len(evs))


def score(sim: dict, oracle: dict | None, discard: int = 100, B: int = 2000) -> dict:
    rows = sim["rows"]
    evs = events(sim)
    y = np.array([r["success"] for r in rows], dtype=float)[discard:]
    k = np.array([r["n_success"] for r in rows], dtype=float)[discard:]
    K = np.array([r["n_sims"] for r in rows], dtype=float)[discard:]
    pq = k * (K - k) / (K * (K - 1))  # unbiased p(1-p) per sigma, from the twins alone
    res: dict = {"scored": f"{discard + 1}-{len(rows)}", "n_scored": len(y), "success_scored": float(y.mean())}
    preds_twin, fold_twin_s = fold(evs, True)
    preds_cold, fold_cold_s = fold(evs, False)
    res["fold_us_per_interaction"] = {"twin": fold_twin_s * 1e6, "cold": fold_cold_s * 1e6}
    series = {"published_twin": (preds_twin, "p_success"), "twin_expert": (preds_twin, "p_success_twin"),
              "published_cold": (preds_cold, "p_success"), "gnb": (preds_cold, "p_success_gnb")}
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(y), (B, len(y)))
    kk = np.array([r["n_success"] for r in rows], float)
    KK = np.array([r["n_sims"] for r in rows], float)
    # every interaction's probability per series (the figure's running Brier); scored: 101-N
    res["_probs_all"] = {**{name: probabilities(ps, a) for name, (ps, a) in series.items()},
                         "twin_beta11": (kk + 1) / (KK + 2)}  # the plain Beta(1, 1)-smoothed fraction, no learned prior
    probs = {name: p[discard:] for name, p in res["_probs_all"].items()}
    # stream constant: the base rate of the scored outcomes; stream oracle: from the twins
    bc_stream_b = y[idx].mean(axis=1) * (1 - y[idx].mean(axis=1))
    bo_stream_b = pq[idx].mean(axis=1)
    res["stream_oracle_brier"] = float(pq.mean())
    res["stream_constant_brier"] = float(y.mean() * (1 - y.mean()))
    res["models"] = {}
    for name, p in probs.items():
        se = (p - y) ** 2
        b = float(se.mean())
        row = {"brier": b}
        sb = (bc_stream_b - se[idx].mean(axis=1)) / (bc_stream_b - bo_stream_b)  # resampled interactions
        row["skill_stream"] = (res["stream_constant_brier"] - b) / (res["stream_constant_brier"] - res["stream_oracle_brier"])
        row["skill_stream_ci95"] = [float(np.percentile(sb, 2.5)), float(np.percentile(sb, 97.5))]
        if oracle is not None:
            bc, bo = oracle["constant_brier"], oracle["oracle_brier"]
            lo, hi = oracle.get("oracle_brier_ci95", [bo, bo])
            row["skill_oracle"] = (bc - b) / (bc - bo)
            row["skill_oracle_range"] = [(bc - b) / (bc - lo), (bc - b) / (bc - hi) if bc > hi else None]
            bb = se[idx].mean(axis=1)
            sk = (bc - bb) / (bc - bo)
            row["skill_oracle_ci95_outcomes"] = [float(np.percentile(sk, 2.5)), float(np.percentile(sk, 97.5))]
        res["models"][name] = row
    return res


def figure(sim: dict, res: dict, path: str) -> None:
    """Running Brier over interactions 1 … N: published with and without the twin, the twin
    expert, the GNB, the plain Beta(1, 1) fraction, beside the stream's oracle estimate."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    y = np.array([r["success"] for r in sim["rows"]], dtype=float)
    n = np.arange(1, len(y) + 1)
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    for name, p in res["_probs_all"].items():
        ax.plot(n, np.cumsum((p - y) ** 2) / n, label=name, lw=1.2)
    k = np.array([r["n_success"] for r in sim["rows"]], float)
    K = np.array([r["n_sims"] for r in sim["rows"]], float)
    ax.plot(n, np.cumsum(k * (K - k) / (K * (K - 1))) / n, "k--", lw=1, label="oracle E[p(1-p)] (twins)")
    ax.plot(n, np.cumsum(y) / n * (1 - np.cumsum(y) / n), "k:", lw=1, label="constant s(1-s)")
    ax.set_xlabel("interaction")
    ax.set_ylabel("running Brier (1 … i)")
    ax.set_ylim(0.1, 0.35)
    ax.set_title(f"physics twin, K = {sim['k']}, mission seed {sim['seed']}, {len(y)} interactions")
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


SERIES = {"published_twin": "published, with the twin", "twin_expert": "twin expert alone",
          "twin_beta11": "plain (k + 1)/(K + 2), no learned prior", "published_cold": "published, cold (no twin)",
          "gnb": "paper's GNB"}
BAR_TWIN = 0.85  # issue #14: with the twin (K = 32), skill >= 0.85 from interaction 1


def _pooled(runs: list[dict], B: int = 2000) -> dict:
    """Skill of each series over every seed's scored interactions together, against the
    oracle the runs were scored on, with a 95 % bootstrap over interactions (seeds kept apart:
    each seed is resampled within itself)."""
    oracle = runs[0]["oracle_figures"]
    bc, bo = oracle["constant_brier"], oracle["oracle_brier"]
    rng = np.random.default_rng(0)
    out = {}
    for name in SERIES:
        se_all, boots = [], []
        for run in runs:
            sim, res = run["sim"], run["skill"]
            d = int(res["scored"].split("-")[0]) - 1
            y = np.array([r["success"] for r in sim["rows"]], float)[d:]
            p = run["_probs"][name][d:]
            se = (p - y) ** 2
            se_all.append(se)
            boots.append(se[rng.integers(0, len(se), (B, len(se)))].sum(axis=1))
        n = sum(len(x) for x in se_all)
        b = float(np.concatenate(se_all).mean())
        bb = np.sum(boots, axis=0) / n
        sk = (bc - bb) / (bc - bo)
        out[name] = {"brier": b, "skill": (bc - b) / (bc - bo),
                     "ci95": [float(np.percentile(sk, 2.5)), float(np.percentile(sk, 97.5))], "n": n}
    return out


def summarize(paths: list[str], results: str | None) -> int:
    """The twin's skill per seed and pooled, from finished ``--out`` files."""
    runs = []
    for path in paths:
        run = json.loads(Path(path).read_text())
        if run.get("oracle_figures") is None or "constant_brier" not in run["oracle_figures"]:
            raise SystemExit(f"{path}: no oracle figures (run it with --oracle FILE)")
        discard = int(run["skill"]["scored"].split("-")[0]) - 1
        run["_probs"] = score(run["sim"], run["oracle_figures"], discard)["_probs_all"]  # refolded, not stored
        runs.append(run)
    o = runs[0]["oracle_figures"]
    if any(r["oracle_figures"]["oracle_brier"] != o["oracle_brier"] for r in runs):
        raise SystemExit("the runs were scored against different oracles")
    pooled = _pooled(runs)
    seeds = [r["sim"]["seed"] for r in runs]
    lines = ["# imrisk bench twin", "",
             f"`python -m imrisk.ops.bench.bench_twin --n {runs[0]['sim']['n']} --k {runs[0]['sim']['k']} --seed S "
             f"--procs 2 --oracle ORACLE.json` for mission seeds {', '.join(map(str, seeds))}, then "
             f"`--summary` of the {len(runs)} outputs (this table, `twin.png`). The detections are those of "
             f"`imrisk mission run --seed S` (eq. 8-10). Oracle: {runs[0]['oracle']}: constant Brier "
             f"{o['constant_brier']:.4f}, oracle Brier {o['oracle_brier']:.4f} "
             f"[{o['oracle_brier_ci95'][0]:.4f}, {o['oracle_brier_ci95'][1]:.4f}] (M = {o['M']}, R = {o['R']}).", "",
             "Cost per interaction (in-process pybullet, no bus; same run, same detections):", "",
             "| seed | plain (s) | twin K = 32 (s) | twin / plain | sims/s per process | fold µs twin / cold | load avg |",
             "|---:|---:|---:|---:|---:|---:|---:|"]
    for r in runs:
        c, f = r["cost"], r["skill"]["fold_us_per_interaction"]
        lines.append(f"| {r['sim']['seed']} | {c['plain_s_per_interaction']:.3f} | {c['twin_s_per_interaction']:.2f} | "
                     f"{c['twin_over_plain']:.1f}x | {c['sims_per_s_one_process']:.1f} | {f['twin']:.0f} / {f['cold']:.0f} | "
                     f"{(r['load_avg'] or [float('nan')])[0]:.1f} |")
    lines += ["", "Skill captured over the scored interactions (101-N), (Brier_const - Brier) / "
              "(Brier_const - Brier_oracle), against the bench oracle; 95 % bootstrap over the scored "
              f"interactions. Bar: published with the twin >= {BAR_TWIN}.", "",
              "| series | " + " | ".join(f"seed {r['sim']['seed']} ({r['skill']['scored']})" for r in runs)
              + " | pooled | pooled 95 % |",
              "|---|" + "---:|" * len(seeds) + "---:|---|"]
    for name, label in SERIES.items():
        cells = []
        for r in runs:
            m = r["skill"]["models"][name]
            cells.append(f"{m['skill_oracle']:.3f} [{m['skill_oracle_ci95_outcomes'][0]:.2f}, "
                         f"{m['skill_oracle_ci95_outcomes'][1]:.2f}]")
        pm = pooled[name]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | **{pm['skill']:.3f}** | "
                     f"[{pm['ci95'][0]:.3f}, {pm['ci95'][1]:.3f}] |")
    text = "\n".join(lines) + "\n"
    print(text)
    if results:
        d = Path(results)
        d.mkdir(parents=True, exist_ok=True)
        (d / "twin.md").write_text(text)
        (d / "twin.json").write_text(json.dumps({"pooled": pooled, "seeds": seeds, "oracle_figures": o,
                                                 "runs": [{"cost": r["cost"], "skill": r["skill"], "load_avg": r["load_avg"],
                                                           "seed": r["sim"]["seed"]} for r in runs]}, indent=1))
        _summary_figure(runs, pooled, d / "twin.png")
        print(f"wrote {d / 'twin.md'}, {d / 'twin.json'} and {d / 'twin.png'}")
    return 0


def _summary_figure(runs: list[dict], pooled: dict, path: Path) -> None:
    """Left: running Brier of each series, averaged over the seeds, beside the constant and
    the oracle. Right: skill per seed and pooled with 95 % intervals, and the bar."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    o = runs[0]["oracle_figures"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.8), dpi=110, gridspec_kw={"width_ratios": [3, 2]})
    n = min(len(r["sim"]["rows"]) for r in runs)
    i = np.arange(1, n + 1)
    for name, label in SERIES.items():
        curves = []
        for r in runs:
            y = np.array([x["success"] for x in r["sim"]["rows"]], float)[:n]
            curves.append(np.cumsum((r["_probs"][name][:n] - y) ** 2) / i)
        a1.plot(i, np.mean(curves, axis=0), lw=1.3, label=label)
    a1.axhline(o["constant_brier"], color="k", ls=":", lw=1, label=f"constant (bench oracle) {o['constant_brier']:.3f}")
    a1.axhline(o["oracle_brier"], color="k", ls="--", lw=1, label=f"oracle E[p(1-p)] {o['oracle_brier']:.3f}")
    a1.set_ylim(o["oracle_brier"] - 0.05, o["constant_brier"] + 0.08)
    a1.set_xlabel("interaction")
    a1.set_ylabel(f"running Brier 1 … i, mean of {len(runs)} seeds")
    a1.set_title(f"physics twin K = {runs[0]['sim']['k']}: running Brier")
    a1.legend(fontsize=7.5, loc="upper right")
    names = list(SERIES)
    w = 0.8 / (len(runs) + 1)
    for j, r in enumerate(runs + [None]):
        xs, ys, lo, hi = [], [], [], []
        for q, name in enumerate(names):
            if r is None:
                m = pooled[name]
                v, c = m["skill"], m["ci95"]
            else:
                m = r["skill"]["models"][name]
                v, c = m["skill_oracle"], m["skill_oracle_ci95_outcomes"]
            xs.append(q + (j - len(runs) / 2) * w)
            ys.append(v)
            lo.append(v - c[0])
            hi.append(c[1] - v)
        a2.errorbar(xs, ys, yerr=[lo, hi], fmt="o" if r is not None else "s", ms=4 if r is not None else 6,
                    capsize=2, label=f"seed {r['sim']['seed']}" if r is not None else "pooled")
    a2.axhline(BAR_TWIN, color="tab:red", ls="--", lw=1, label=f"bar {BAR_TWIN} (published, twin)")
    a2.axhline(0, color="k", lw=0.6)
    a2.set_xticks(range(len(names)))
    a2.set_xticklabels(["published\n+ twin", "twin\nexpert", "(k+1)/\n(K+2)", "published\ncold", "paper\nGNB"],
                       fontsize=8)
    a2.set_ylabel("skill over 101-N (95 % bootstrap)")
    a2.set_title("skill captured of what σ allows")
    a2.legend(fontsize=7.5)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m imrisk.ops.bench.bench_twin")
    p.add_argument("--quick", action="store_true", help="200 interactions, K = 16")
    p.add_argument("--n", type=int, default=None, help="interactions (default 1000; --quick 200)")
    p.add_argument("--k", type=int, default=None, help="twin simulations per interaction (default 32; --quick 16)")
    p.add_argument("--seed", type=int, default=0, help="the mission seed (imrisk mission run --seed)")
    p.add_argument("--procs", type=int, default=2)
    p.add_argument("--oracle", default=None, metavar="FILE", help="an `imrisk bench oracle` JSON to score skill against")
    p.add_argument("--out", default="bench-twin.json")
    p.add_argument("--from", dest="from_file", default=None,
                   help="refold the simulations of an earlier --out (or its .partial.jsonl checkpoint)")
    p.add_argument("--summary", nargs="+", default=None, metavar="FILE",
                   help="no simulation: the table over several seeds' --out files (scored against their "
                        "--oracle), each seed and pooled, to --results")
    p.add_argument("--results", default=None, metavar="DIR",
                   help="with --summary: write DIR/twin.md and DIR/twin.png")
    a = p.parse_args(argv)
    if a.summary:
        return summarize(a.summary, a.results)
    from imrisk.ops.cmd_report import _read_oracle
    oracle = _read_oracle(a.oracle) if a.oracle else None
    if a.from_file:
        sim = load_sim(a.from_file)
    else:
        n = a.n or (200 if a.quick else 1000)
        k = a.k or (16 if a.quick else 32)
        if not (2 <= k <= 1024) or n < 2:
            p.error("--k must be in 2..1024 and --n >= 2")
        sim = simulate(n, k, a.seed, a.procs, f"bench-twin-{a.seed}", Path(a.out + ".partial.jsonl"))
    rows = sim["rows"]
    plain = np.array([r["plain_s"] for r in rows])
    twin = np.array([r["twin_s"] for r in rows])
    cost = {"plain_s_per_interaction": float(plain.mean()), "twin_s_per_interaction": float(twin.mean()),
            "twin_over_plain": float(twin.mean() / plain.mean()), "sims_per_s_one_process":
            float((len(rows) * (1 + sim["k"])) / (plain.sum() + twin.sum())), "wall_s": sim["wall_s"],
            "procs": sim["procs"]}
    if sim.get("wall_s") is None:
        cost["wall_s"] = float("nan")
    discard = 100 if len(rows) >= 200 else len(rows) // 10  # the paper's evaluation set: 101-N
    oracle_label = a.oracle
    if oracle is None and all("twin_outcomes" in r for r in rows):
        # `bench oracle`'s own estimator on this run's twins: M = N sigma by eq. 8, R = K offsets each
        from imrisk.ops.bench.bench_oracle import oracle_figures
        oracle = oracle_figures(np.array([r["twin_outcomes"] for r in rows], dtype=bool))
        oracle_label = f"bench oracle's oracle_figures on this run's twins (M = {oracle['M']}, R = {oracle['R']})"
    res = score(sim, oracle, discard)
    try:
        load = os.getloadavg()
    except OSError:  # pragma: no cover
        load = None
    png = str(Path(a.out).with_suffix(".png"))
    figure(sim, res, png)
    res.pop("_probs_all")
    out = {"cost": cost, "skill": res, "load_avg": load, "oracle": oracle_label,
           "oracle_figures": {k: v for k, v in (oracle or {}).items() if k not in ("sigma", "outcomes", "skill")},
           "sim": sim, "png": png}
    Path(a.out).write_text(json.dumps(out))
    print(f"twin bench: {sim['n']} interactions of mission seed {sim['seed']}, K = {sim['k']}, "
          f"{sim['procs']} processes, load average {load[0]:.1f} (1 min)" if load else "")
    print(f"cost (same run, same detections): plain interaction {cost['plain_s_per_interaction'] * 1e3:.0f} ms, "
          f"twin {cost['twin_s_per_interaction'] * 1e3:.0f} ms = {cost['twin_over_plain']:.1f}x plain; "
          f"{cost['sims_per_s_one_process']:.1f} sims/s per process; wall {cost['wall_s']:.0f} s")
    f = res["fold_us_per_interaction"]
    print(f"predictor fold: {f['twin']:.0f} us per interaction with the twin, {f['cold']:.0f} us without "
          f"({f['twin'] / f['cold']:.2f}x)")
    print(f"scored interactions {res['scored']} (success {res['success_scored']:.3f}); stream oracle Brier "
          f"{res['stream_oracle_brier']:.4f} (from the twins), stream constant {res['stream_constant_brier']:.4f}")
    if oracle is not None:
        print(f"{oracle_label}: constant Brier {oracle['constant_brier']:.4f}, oracle Brier "
              f"{oracle['oracle_brier']:.4f} {oracle.get('oracle_brier_ci95')}")
    for name, m in res["models"].items():
        line = (f"  {name:<15} Brier {m['brier']:.4f}  skill (stream oracle) {m['skill_stream']:+.3f} "
                f"[{m['skill_stream_ci95'][0]:+.3f}, {m['skill_stream_ci95'][1]:+.3f}]")
        if oracle is not None:
            r = m["skill_oracle_range"]
            line += (f"  skill (bench oracle) {m['skill_oracle']:+.3f} (oracle CI range [{r[0]:+.2f}, "
                     f"{'–' if r[1] is None else format(r[1], '+.2f')}], outcomes CI "
                     f"[{m['skill_oracle_ci95_outcomes'][0]:+.3f}, {m['skill_oracle_ci95_outcomes'][1]:+.3f}])")
        print(line)
    print(f"wrote {a.out} and {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
