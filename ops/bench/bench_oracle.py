"""`imrisk bench oracle`: the σ-only limit on our simulator, and how much of it the
predictor captures.

In Dataset 1 the true pose is fixed, so σ is all a predictor can know: the Bayes oracle
``p(σ) = P(success | σ)`` is the limit for every model. This bench

1. draws ``M`` σ by eq. 8 and ``R`` offsets ``~ N(0, σ²)`` each (eq. 9-10,
   ``producers/perception.py``) and runs every one in the real simulator
   (``producers/sim.py`` :class:`Simulator`, in-process, whatever its default physics is
   today), on ``--procs`` processes under ``nice``;
2. estimates, with ``k`` successes of ``R`` per σ, the oracle Brier
   ``E[p(1-p)]`` by the unbiased ``k (R-k) / (R (R-1))`` per σ, the constant (base-rate)
   Brier ``s (1-s)``, both with 95 % bootstrap intervals over σ, and bounds on the
   oracle accuracy ``E[max(p, 1-p)]``: an upper bound from the plug-in ``max(k, R-k)/R``
   (biased up) and a lower bound from a split (the first half of the offsets chooses the
   class, the second half scores it) beside the majority baseline;
3. writes it all, with every σ and outcome, to ``--out`` (default ``bench-oracle.json``):
   ``imrisk report --store S --oracle FILE`` prints the skill a mission captured,
   ``(Brier_const - Brier) / (Brier_const - Brier_oracle)``;
4. scores the predictor on streams drawn from these pairs (1000 interactions × 3 seeds,
   interactions 101-1000, the paper's evaluation set): each seed's stream is 1000
   distinct σ in random order with one of their outcomes; **cold** starts from nothing,
   **warm** first learns an earlier 1000-interaction campaign on the same model key (other
   σ of the set). Skill is against the bench oracle (the Brier figures of step 2, as
   ``imrisk report --oracle`` computes it), with the range its 95 % interval allows, and
   against the unbiased oracle estimate on the stream's own σ (noisier with R = 2), and
   *paired* (:func:`paired_skill`): every outcome of each scored σ against the constant
   and the unbiased oracle on that same σ, with a bootstrap interval over σ. The
   published probability and the paper's GNB side by side.

Sampling noise, honestly: with 900 scored outcomes the skill of one stream is uncertain by
about ±0.2 (the denominator Brier_const − Brier_oracle is ~0.04 on this simulator), and
the bench oracle's own 95 % interval moves the bench figure by as much again; pooling
``--from`` runs narrows the latter. ``--results DIR`` writes ``oracle.md`` and ``oracle.png``.

``--quick``: M = 300, R = 2 (600 simulations, a few minutes on 2 cores); the streams
then have 250 interactions; full: M = 2000, R = 2 (4000 simulations, ~10-20 min).
R = 2 is enough for the unbiased estimate (1 if the two outcomes differ, else 0) and
gives the most distinct σ per simulation.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np


def _sim_chunk(args):
    seed, sigmas, offsets = args
    from imrisk.ops.bench import nice_at_least
    nice_at_least(5)
    from imrisk.producers.sim import Simulator
    from imrisk.producers.twin import simulate_offsets
    with Simulator() as sim:
        return [simulate_offsets(sim, s_off) for s_off in offsets]


def simulate(M: int, R: int, seed: int = 2024, procs: int = 2) -> dict:
    from imrisk.schemas.vocabulary import S_EQ8
    rng = np.random.default_rng(seed)
    sigma = np.abs(rng.normal(0.0, 1.0, (M, 6))) * np.array(S_EQ8)
    offsets = rng.normal(0.0, 1.0, (M, R, 6)) * sigma[:, None, :]
    chunks = np.array_split(np.arange(M), max(1, procs * 8))
    t0 = time.perf_counter()
    results: list = [None] * len(chunks)
    try:
        from tqdm import tqdm
        bar = tqdm(total=M * R, desc="oracle sims", unit="sim", file=sys.stderr)
    except ImportError:  # pragma: no cover
        bar = None
    with ProcessPoolExecutor(procs) as ex:
        futs = {ex.submit(_sim_chunk, (seed, sigma[c], offsets[c])): i for i, c in enumerate(chunks)}
        for f in futs:
            results[futs[f]] = f.result()
            if bar:
                bar.update(len(chunks[futs[f]]) * R)
    if bar:
        bar.close()
    outcomes = np.array([row for part in results for row in part], dtype=bool)
    from imrisk.producers.registry import CONFIG_KEY
    return {"sigma": sigma, "outcomes": outcomes, "seconds": time.perf_counter() - t0, "config": CONFIG_KEY}


def oracle_figures(outcomes: np.ndarray, B: int = 2000, seed: int = 0) -> dict:
    M, R = outcomes.shape
    k = outcomes.sum(axis=1).astype(float)
    pq = k * (R - k) / (R * (R - 1))  # unbiased p(1-p) per σ
    s = k.sum() / (M * R)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, M, (B, M))
    ob = pq[idx].mean(axis=1)
    sb = k[idx].sum(axis=1) / (M * R)
    cb = sb * (1 - sb)
    half = R // 2
    acc_hi = float(np.mean(np.maximum(k, R - k) / R))
    if half >= 1 and R - half >= 1:
        first = outcomes[:, :half].mean(axis=1) >= 0.5
        acc_lo = float(np.mean(outcomes[:, half:] == first[:, None]))
    else:  # pragma: no cover
        acc_lo = None
    return {"M": M, "R": R, "success": float(s), "constant_brier": float(s * (1 - s)),
            "constant_brier_ci95": [float(np.percentile(cb, 2.5)), float(np.percentile(cb, 97.5))],
            "oracle_brier": float(pq.mean()),
            "oracle_brier_ci95": [float(np.percentile(ob, 2.5)), float(np.percentile(ob, 97.5))],
            "oracle_accuracy_bounds": [acc_lo, acc_hi], "majority_accuracy": float(max(s, 1 - s))}


def paired_skill(p: np.ndarray, Y: np.ndarray, c: float, B: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Skill of predictions ``p`` (one per σ) scored on every outcome of their σ ``Y`` (n, R),
    against the constant ``c`` and the unbiased oracle on the *same* σ and outcomes::

        skill = 1 - Σ_i (B_i - O_i) / Σ_i (C_i - O_i)

    ``B_i``/``C_i``: mean Brier of ``p_i``/``c`` over σ_i's R outcomes; ``O_i = k(R-k)/(R(R-1))``.
    Each term is unbiased given σ_i: ``E[B_i - O_i] = (p_i - π_i)^2``, ``E[C_i - O_i] = (c - π_i)^2``
    (π_i the true P(success | σ_i); p_i must not depend on the outcomes it is scored on:
    prequential predictions are made before their outcome is learned, and the other outcomes
    are never learned). Pairing on σ removes the spread of π(1-π) between the stream and the
    bench's σ, which dominates the difference of two independent Brier figures. Returns
    (skill, and its 95 % percentile bootstrap interval over σ)."""
    Y = np.asarray(Y, dtype=float)
    R = Y.shape[1]
    k = Y.sum(axis=1)
    O = k * (R - k) / (R * (R - 1))
    Bi = ((np.asarray(p, dtype=float)[:, None] - Y) ** 2).mean(axis=1) - O
    Ci = ((c - Y) ** 2).mean(axis=1) - O
    idx = np.random.default_rng(seed).integers(0, len(Bi), (B, len(Bi)))
    boot = 1.0 - Bi[idx].sum(axis=1) / Ci[idx].sum(axis=1)
    return float(1.0 - Bi.sum() / Ci.sum()), float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))


def skill_streams(sigma: np.ndarray, outcomes: np.ndarray, figures: dict, n: int, seeds=(0, 1, 2),
                  discard: int = 100) -> list[dict]:
    """Cold and warm prequential runs of the real PredictorCore on streams from the pairs."""
    from imrisk.ops.bench.common import probabilities
    from imrisk.ops.cmd_eval import fold_core
    M, R = outcomes.shape
    pq = outcomes.sum(axis=1) * (R - outcomes.sum(axis=1)) / (R * (R - 1))
    bc = figures["constant_brier"]
    rows = []
    for seed in seeds:
        rng = np.random.default_rng([seed, 14])
        perm = rng.permutation(M)
        warm_idx, idx = perm[:n], perm[n:2 * n]
        pick = rng.integers(0, R, M)
        keys = np.array([["pump-part", "pick-place", "panda-sim"]] * n, dtype=object)

        def data(ix):
            return {"sigma": sigma[ix], "success": outcomes[ix, pick[ix]], "n": len(ix), "keys": keys[:len(ix)]}
        b_stream = float(pq[idx[discard:]].mean())
        b_oracle = figures["oracle_brier"]
        for mode in ("cold", "warm"):
            missions = ([("warmup", data(warm_idx))] if mode == "warm" else []) + [("scored", data(idx))]
            preds = fold_core(missions)["scored"]
            y = outcomes[idx, pick[idx]][discard:].astype(float)
            row = {"seed": seed, "mode": mode, "interactions": n, "oracle_brier": b_oracle, "constant_brier": bc,
                   "stream_oracle_brier": b_stream}
            lo, hi = figures["oracle_brier_ci95"]
            for name, attr in (("published", "p_success"), ("gnb", "p_success_gnb")):
                p = probabilities(preds, attr)[discard:]
                b = float(np.mean((p - y) ** 2))
                row[f"brier_{name}"] = b
                row[f"skill_{name}"] = (bc - b) / (bc - b_oracle)
                row[f"skill_{name}_ci95"] = [(bc - b) / (bc - lo), (bc - b) / (bc - hi) if bc > hi else None]
                row[f"skill_{name}_stream"] = (bc - b) / (bc - b_stream)
                sk, plo, phi = paired_skill(p, outcomes[idx][discard:], figures["success"], seed=seed)
                row[f"skill_{name}_paired"] = sk
                row[f"skill_{name}_paired_ci95"] = [plo, phi]
            rows.append(row)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m imrisk.ops.bench.bench_oracle")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--M", type=int, default=None)
    p.add_argument("--R", type=int, default=2)
    p.add_argument("--procs", type=int, default=2)
    p.add_argument("--seed", type=int, default=2024)
    p.add_argument("--out", default=os.environ.get("IMRISK_ORACLE_OUT", "bench-oracle.json"))
    p.add_argument("--from", dest="from_files", nargs="+", default=None, metavar="FILE",
                   help="reuse the simulations of earlier --out files (several: their σ are pooled; same R)")
    p.add_argument("--results", default=None, metavar="DIR",
                   help="also write DIR/oracle.md (the table) and DIR/oracle.png (skill per seed with intervals)")
    p.add_argument("--streams", type=int, default=20,
                   help="streams (seeds 0 … N-1) scored cold and warm for the mean skill and its spread; the "
                        "table lists seeds 0-2 one by one (default 20, at least 3)")
    a = p.parse_args(argv)
    if a.streams < 3:
        p.error(f"--streams must be >= 3, got {a.streams}")
    if a.R < 2:
        p.error("--R must be >= 2 (the unbiased estimate needs two outcomes per σ)")
    if a.from_files:
        parts = [json.loads(Path(f).read_text()) for f in a.from_files]
        outs = [np.array(d["outcomes"], dtype=bool) for d in parts]
        if len({o.shape[1] for o in outs}) != 1:
            p.error(f"--from files have different R: {[o.shape[1] for o in outs]}")
        configs = sorted({str(d.get("config", "unrecorded")) for d in parts})
        if len(configs) != 1:
            p.error(f"--from files were simulated on different configurations: {configs}")
        sim = {"sigma": np.vstack([np.array(d["sigma"]) for d in parts]), "outcomes": np.vstack(outs),
               "seconds": float(sum(d["seconds"] for d in parts)), "config": configs[0]}
    else:
        M = a.M or (300 if a.quick else 2000)
        sim = simulate(M, a.R, a.seed, a.procs)
    fig = oracle_figures(sim["outcomes"])
    n = min(1000, sim["outcomes"].shape[0] // 2)
    every = skill_streams(sim["sigma"], sim["outcomes"], fig, n, seeds=tuple(range(a.streams)),
                          discard=min(100, n // 10))
    rows = [r for r in every if r["seed"] < 3]
    spread = stream_spread(every)
    out = {**fig, "seconds": sim["seconds"], "sims": int(sim["outcomes"].size), "seed": a.seed, "config": sim["config"],
           "skill": rows, "streams": spread, "sigma": sim["sigma"].tolist(),
           "outcomes": sim["outcomes"].astype(int).tolist()}
    Path(a.out).write_text(json.dumps(out))
    lo, hi = fig["oracle_accuracy_bounds"]
    print(f"oracle ({fig['M']} σ × {fig['R']} offsets, {out['sims']} simulations in {sim['seconds']:.0f} s): "
          f"success {fig['success']:.3f}; constant Brier {fig['constant_brier']:.4f} "
          f"[{fig['constant_brier_ci95'][0]:.4f}, {fig['constant_brier_ci95'][1]:.4f}]; oracle Brier "
          f"{fig['oracle_brier']:.4f} [{fig['oracle_brier_ci95'][0]:.4f}, {fig['oracle_brier_ci95'][1]:.4f}]; "
          f"oracle accuracy in [{lo:.3f}, {hi:.3f}] (majority {fig['majority_accuracy']:.3f})")
    print(f"skill captured over interactions {min(100, n // 10) + 1}-{n} (published | paper's GNB):")
    print("  (skill against the bench oracle, as `imrisk report --oracle` computes it; in brackets the range over the "
          "oracle Brier's 95 % interval; 'stream': against the unbiased oracle estimate on the stream's own σ)")
    print("  ('paired': scored on both outcomes of each σ against the constant and the unbiased oracle on the same "
          "σ, with its 95 % bootstrap interval over σ)")
    for r in rows:
        ci, pc = r["skill_published_ci95"], r["skill_published_paired_ci95"]
        print(f"  seed {r['seed']} {r['mode']:<4}: {r['skill_published']:+.3f} [{ci[0]:+.2f}, "
              f"{'–' if ci[1] is None else format(ci[1], '+.2f')}] | {r['skill_gnb']:+.3f}   "
              f"stream {r['skill_published_stream']:+.3f} | {r['skill_gnb_stream']:+.3f}   "
              f"paired {r['skill_published_paired']:+.3f} [{pc[0]:+.2f}, {pc[1]:+.2f}] | {r['skill_gnb_paired']:+.3f}   "
              f"(Brier {r['brier_published']:.4f} | {r['brier_gnb']:.4f})")
    for mode in ("cold", "warm"):
        s = [r["skill_published"] for r in rows if r["mode"] == mode]
        g = [r["skill_gnb"] for r in rows if r["mode"] == mode]
        ss = [r["skill_published_stream"] for r in rows if r["mode"] == mode]
        sp = [r["skill_published_paired"] for r in rows if r["mode"] == mode]
        print(f"  {mode}: published {min(s):.3f}-{max(s):.3f} (stream {min(ss):.3f}-{max(ss):.3f}, paired "
              f"{min(sp):.3f}-{max(sp):.3f}), GNB {min(g):.3f}-{max(g):.3f} "
              f"(ratio of means {np.mean(s) / np.mean(g) if np.mean(g) else math.nan:.2f}x)")
    print(f"over {a.streams} streams (seeds 0-{a.streams - 1}; each draws {2 * n} of the {fig['M']} σ):")
    for line in spread_lines(spread):
        print("  " + line)
    print(f"wrote {a.out}")
    if a.results:
        d = Path(a.results)
        d.mkdir(parents=True, exist_ok=True)
        (d / "oracle.md").write_text(table(out, rows) + "\n" + spread_table(spread, fig, n))
        plot(out, rows, d / "oracle.png", spread)
        print(f"wrote {d / 'oracle.md'}, {d / 'oracle.png'}")
    return 0


BARS = {"cold": 0.7, "warm": 0.85}  # issue #14's targets over interactions 101-1000
SPREAD_KEYS = {"skill_published": "published (bench)", "skill_published_paired": "published (paired)",
               "skill_gnb": "paper's GNB (bench)", "skill_gnb_paired": "paper's GNB (paired)"}


def stream_spread(rows: list[dict]) -> dict:
    """Per mode and skill figure over every stream: mean, standard deviation, the t 95 % interval
    of the mean, min, max and how many streams fall below the bar, with every value."""
    from scipy import stats
    out: dict = {}
    for mode in ("cold", "warm"):
        rs = [r for r in rows if r["mode"] == mode]
        out[mode] = {}
        for key in SPREAD_KEYS:
            v = np.array([r[key] for r in rs], dtype=float)
            half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))
            out[mode][key] = {"n": len(v), "mean": float(v.mean()), "sd": float(v.std(ddof=1)),
                              "mean_ci95": [float(v.mean()) - half, float(v.mean()) + half], "min": float(v.min()),
                              "max": float(v.max()), "below_bar": int((v < BARS[mode]).sum()), "values": v.tolist()}
    return out


def spread_lines(spread: dict) -> list[str]:
    lines = []
    for mode, figs in spread.items():
        for key, label in SPREAD_KEYS.items():
            m = figs[key]
            lines.append(f"{mode} {label:<22} mean {m['mean']:.3f} [{m['mean_ci95'][0]:.3f}, {m['mean_ci95'][1]:.3f}] "
                         f"sd {m['sd']:.3f}, {m['min']:.3f}-{m['max']:.3f}, {m['below_bar']}/{m['n']} below {BARS[mode]}")
    return lines


def spread_table(spread: dict, fig: dict, n: int) -> str:
    k = spread["cold"]["skill_published"]["n"]
    lines = [f"## Over {k} streams", "",
             f"Seeds 0-{k - 1}, each stream {n} distinct σ of the {fig['M']} with one of their outcomes (warm: "
             f"{n} more before it), so streams share σ and the interval of the mean is somewhat narrow. One "
             "900-outcome stream fixes skill only to about its standard deviation below.", "",
             "| start | figure | mean | 95 % of the mean | sd | min-max | below the bar |",
             "|---|---|---:|---|---:|---|---:|"]
    for mode, figs in spread.items():
        for key, label in SPREAD_KEYS.items():
            m = figs[key]
            lines.append(f"| {mode} | {label} | {m['mean']:.3f} | [{m['mean_ci95'][0]:.3f}, {m['mean_ci95'][1]:.3f}] | "
                         f"{m['sd']:.3f} | {m['min']:.2f}-{m['max']:.2f} | {m['below_bar']}/{m['n']} (bar {BARS[mode]}) |")
    return "\n".join(lines) + "\n"


def table(fig: dict, rows: list[dict]) -> str:
    """The skill table (markdown) of one run of this bench."""
    f = lambda x: "–" if x is None else f"{x:.2f}"  # noqa: E731
    lo, hi = fig["oracle_brier_ci95"]
    lines = ["# imrisk bench oracle", "",
             f"Configuration `{fig.get('config', 'unrecorded')}`. "
             f"{fig['M']} σ by eq. 8 × {fig['R']} offsets ({fig['sims']} simulations): success {fig['success']:.3f}, "
             f"constant Brier {fig['constant_brier']:.4f}, oracle Brier {fig['oracle_brier']:.4f} [{lo:.4f}, {hi:.4f}]; "
             f"oracle accuracy in [{fig['oracle_accuracy_bounds'][0]:.3f}, {fig['oracle_accuracy_bounds'][1]:.3f}] "
             f"(majority {fig['majority_accuracy']:.3f}).", "",
             f"Skill captured over interactions {rows[0]['interactions'] // 10 + 1}-{rows[0]['interactions']} "
             f"(bars: cold >= {BARS['cold']}, warm >= {BARS['warm']}). *bench*: against the bench oracle, as "
             "`imrisk report --oracle` computes it, with the range the oracle Brier's 95 % interval allows; "
             "*paired*: scored on both outcomes of each σ against the constant and the unbiased oracle on the same σ, "
             "95 % bootstrap interval over σ.", "",
             "| seed | start | published (bench) | range | published (paired) | 95 % | GNB (bench) | GNB (paired) | Brier published / GNB |",
             "|---:|---|---:|---|---:|---|---:|---:|---|"]
    for r in rows:
        ci, pc = r["skill_published_ci95"], r["skill_published_paired_ci95"]
        lines.append(f"| {r['seed']} | {r['mode']} | {r['skill_published']:.3f} | [{f(ci[0])}, {f(ci[1])}] | "
                     f"{r['skill_published_paired']:.3f} | [{f(pc[0])}, {f(pc[1])}] | {r['skill_gnb']:.3f} | "
                     f"{r['skill_gnb_paired']:.3f} | {r['brier_published']:.4f} / {r['brier_gnb']:.4f} |")
    return "\n".join(lines) + "\n"


def plot(fig: dict, rows: list[dict], path: Path, spread: dict | None = None) -> None:
    """Skill per seed, cold and warm, published beside the paper's GNB, with both intervals and
    the bars; with ``spread``, a third panel: every stream's skill and the mean with its interval."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig_, axes = plt.subplots(1, 3 if spread else 2, figsize=(15 if spread else 10, 4.4), sharey=True)
    if spread:
        ax = axes[2]
        for j, mode in enumerate(("cold", "warm")):
            for q, (key, color) in enumerate((("skill_published", "tab:blue"), ("skill_gnb", "tab:gray"))):
                m = spread[mode][key]
                x0 = 2 * j + 0.5 * q
                jit = np.linspace(-0.12, 0.12, m["n"])
                ax.plot(x0 + jit, m["values"], ".", color=color, alpha=0.6)
                ax.errorbar([x0 + 0.2], [m["mean"]], yerr=[[m["mean"] - m["mean_ci95"][0]], [m["mean_ci95"][1] - m["mean"]]],
                            fmt="D", color="k", capsize=3, ms=4)
            ax.hlines(BARS[mode], 2 * j - 0.25, 2 * j + 0.85, color="tab:red", ls="--", lw=1)
        ax.set_xticks([0, 0.5, 2, 2.5], ["cold\npublished", "cold\nGNB", "warm\npublished", "warm\nGNB"])
        ax.set_title(f"{spread['cold']['skill_published']['n']} streams: each (dots), mean ± 95 % (black)")
        axes = axes[:2]
    for ax, mode in zip(axes, ("cold", "warm")):
        rs = [r for r in rows if r["mode"] == mode]
        x = np.arange(len(rs))
        for dx, name, color in ((-0.2, "published", "tab:blue"), (0.2, "gnb", "tab:gray")):
            for k, (key, marker) in enumerate(((f"skill_{name}", "o"), (f"skill_{name}_paired", "s"))):
                v = np.array([r[key] for r in rs])
                ci = [r.get(f"{key}_ci95") for r in rs]
                lo = np.array([v[i] - (c[0] if c and c[0] is not None else v[i]) for i, c in enumerate(ci)])
                hi = np.array([(c[1] if c and c[1] is not None else v[i]) - v[i] for i, c in enumerate(ci)])
                ax.errorbar(x + dx + 0.1 * k - 0.05, v, yerr=[lo, hi], fmt=marker, color=color, capsize=3,
                            label=f"{'published' if name == 'published' else 'paper GNB'} ({'bench' if k == 0 else 'paired'})")
        ax.axhline(BARS[mode], color="tab:red", ls="--", lw=1, label="issue #14 bar (cold 0.7, warm 0.85)")
        ax.axhline(1.0, color="k", lw=0.5)
        ax.set_xticks(x, [f"seed {r['seed']}" for r in rs])
        ax.set_title(f"{mode} start")
        ax.set_ylabel("skill captured (interactions 101-1000)")
    handles, labels = axes[1].get_legend_handles_labels()
    fig_.legend(handles, labels, loc="lower center", ncol=5, fontsize=8, frameon=False)
    fig_.suptitle(f"σ-only skill on the simulator ({fig.get('config', 'unrecorded')}): oracle Brier {fig['oracle_brier']:.4f}, constant "
                  f"{fig['constant_brier']:.4f} ({fig['M']} σ × {fig['R']})", fontsize=10)
    fig_.tight_layout(rect=(0, 0.07, 1, 1))
    fig_.savefig(path, dpi=110)
    plt.close(fig_)


if __name__ == "__main__":
    raise SystemExit(main())
