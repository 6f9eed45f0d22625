"""``imrisk report``: the paper's tables and figures for missions in a store.

    imrisk report --store DIR [--mission ID ...] [--out DIR] [--json]
                  [--discard-first 100] [--bins 10] [--shuffles 10] [--no-figures]

Writes ``<out>/report.md`` (Tables 1-2 with the paper's numbers beside ours, Brier,
log loss, ECE, failure modes) and the PNGs beside it; ``--json`` prints one JSON object
on stdout (see `imrisk.consumers.analysis.report.Report.to_json_obj`). Everything is computed
by DuckDB over the store's Parquet segments. Missing store, empty store or unknown
mission → StoreError; bad numbers → ConfigError (the CLI exits 2).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Sequence

__all__ = ["add_arguments", "run", "write_report", "render_markdown", "FIGURE_FILES"]

FIGURE_FILES = {"fig4": "fig4_outcomes.png", "fig5": "fig5_accuracy.png", "fig6": "fig6_calibration.png",
                "modes": "fig_failure_modes.png"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", required=True, metavar="DIR", help="the store directory (events/<kind>/mission=<id>/...)")
    parser.add_argument("--mission", action="append", default=None, metavar="ID",
                        help="a mission to report (repeatable; default: every mission in the store, compared side by side)")
    parser.add_argument("--out", default=None, metavar="DIR", help="where report.md and the PNGs go (default: ./report-<mission>)")
    parser.add_argument("--json", action="store_true", help="print the numbers as one JSON object on stdout")
    parser.add_argument("--discard-first", type=int, default=100, metavar="N",
                        help="usable predictions of the initial learning phase left out of Table 2 (default 100)")
    parser.add_argument("--bins", type=int, default=10, metavar="N", help="equal-count calibration bins (default 10)")
    parser.add_argument("--shuffles", type=int, default=10, metavar="N",
                        help="randomised orders re-learned for Figure 5 (default 10; 0 skips them)")
    parser.add_argument("--no-figures", action="store_true", help="tables only (no PNGs)")
    parser.add_argument("--oracle", default=None, metavar="FILE",
                        help="an `imrisk bench oracle` JSON: also print the skill captured, "
                             "(Brier_const - Brier) / (Brier_const - Brier_oracle), of the published probability and the GNB")


def run(args: argparse.Namespace) -> int:
    from imrisk.schemas.errors import ConfigError

    if args.shuffles < 0:
        raise ConfigError("must be >= 0", reason="bad_argument", field="shuffles", value=args.shuffles)
    out = args.out
    if out is None and not args.json:
        out = f"report-{'-'.join(args.mission) if args.mission else 'all'}"
    oracle = _read_oracle(args.oracle) if args.oracle else None
    result = write_report(args.store, out, args.mission, discard_first=args.discard_first, bins=args.bins,
                          shuffles=args.shuffles, figures=not args.no_figures and out is not None, oracle=oracle)
    if args.json:
        json.dump(result["json"], sys.stdout, indent=None, allow_nan=False, default=_jsonable)
        sys.stdout.write("\n")
    else:
        print(f"wrote {result['markdown']}" + "".join(f"\n      {p}" for p in result["figures"].values()))
        for line in result.get("skill_lines", []):
            print(line)
    return 0


def identical_note(group: Sequence[str]) -> str:
    return (f"missions {', '.join(group)} have the same interactions and outcomes (the same seed and config?): "
            f"the pooled result counts each of them {len(group)} times; report one with --mission")
def _read_oracle(path: str) -> dict[str, Any]:
    from imrisk.schemas.errors import ConfigError
    try:
        d = json.loads(Path(path).read_text())
        bc, bo = float(d["constant_brier"]), float(d["oracle_brier"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"not an `imrisk bench oracle` file ({type(exc).__name__}: {exc})", reason="bad_option",
                          field="--oracle", value=path) from None
    if not (0.0 <= bo < bc <= 0.25):
        raise ConfigError("needs 0 <= oracle_brier < constant_brier <= 0.25", reason="bad_option", field="--oracle",
                          value=[bo, bc])
    return d


def skill_lines(rep, oracle: dict[str, Any]) -> list[str]:
    """The skill captured by the published probability and the GNB, pooled and per mission."""
    from imrisk.consumers.analysis.report import fmt, skill_captured
    lines = [f"skill captured against the oracle (constant Brier {oracle['constant_brier']:.4f}, oracle Brier "
             f"{oracle['oracle_brier']:.4f}; evaluation set after the first {rep.pooled.discard_first} predictions):"]
    rows = list(rep.per_mission.items())
    if len(rows) > 1:
        rows.append(("pooled", rep.pooled))
    for m, r in rows:
        g = rep.gnb_pooled if m == "pooled" else rep.gnb_per_mission.get(m)
        lines.append(f"  {m}: published {fmt(skill_captured(r.brier, oracle))} (Brier {fmt(r.brier, 4)}), "
                     f"paper's GNB {fmt(skill_captured(g.brier if g else None, oracle))} "
                     f"(Brier {fmt(g.brier if g else None, 4)})")
    return lines


def _jsonable(x: Any) -> Any:
    if hasattr(x, "item"):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def write_report(store: str | Path, out: str | Path | None, missions: Sequence[str] | None = None, *,
                 discard_first: int = 100, bins: int = 10, shuffles: int = 10, figures: bool = True,
                 shuffle_seed: int = 0, oracle: dict[str, Any] | None = None) -> dict[str, Any]:
    """Compute the report and (if `out`) write report.md + figures there.

    Returns ``{"report": Report, "json": dict, "markdown": Path | None, "figures": {name: Path},
    "timings_s": {...}}``.
    """
    from imrisk.consumers.analysis import report as R

    t0 = time.perf_counter()
    con = R.open_store(store)
    rep = R.build_report(store, missions, discard_first, bins, con=con)
    ms = list(rep.per_mission)
    timings = {"tables": time.perf_counter() - t0}
    figs: dict[str, Path] = {}
    notes: list[str] = [identical_note(g) for g in rep.identical]
    for n in notes:
        print(f"imrisk report: warning: {n}", file=sys.stderr)
    if out is not None and figures:
        from imrisk.consumers.analysis import figures as F

        t1 = time.perf_counter()
        outd = Path(out)
        outd.mkdir(parents=True, exist_ok=True)
        sigma, success, modes = R.features_and_outcomes(con, ms)
        sx, sr = R.sigma_sums(sigma)
        label = ms[0] if len(ms) == 1 else f"{len(ms)} missions pooled"
        figs["fig4"] = F.fig4_outcomes(sx, sr, success, outd / FIGURE_FILES["fig4"], title=f" ({label})")
        recorded, shuffled = {}, {}
        for m in ms:
            recorded[m] = R.running_accuracy(con, m)
            if shuffles:
                sig_m, succ_m, _ = (sigma, success, None) if len(ms) == 1 else R.features_and_outcomes(con, [m])
                curves, engine = R.shuffled_accuracy_curves(sig_m, succ_m, shuffles, shuffle_seed)
                shuffled[m] = curves
                if engine != "river":
                    notes.append(f"{m}: {len(succ_m):,} interactions, re-learned with the vectorised numpy twin "
                                 "of river's GaussianNB (same formulas) instead of river itself")
        timings["shuffles"] = time.perf_counter() - t1
        note = "" if shuffles else "randomised orders skipped (--shuffles 0)"
        figs["fig5"] = F.fig5_accuracy(recorded, shuffled, outd / FIGURE_FILES["fig5"], initial=discard_first, note=note)
        if not shuffles:
            notes.append("Figure 5: randomised orders skipped (--shuffles 0)")
        cal6 = {f"{m} published": rep.per_mission[m].calibration for m in ms}
        cal6.update({f"{m} paper's GNB": rep.gnb_per_mission[m].calibration for m in ms if m in rep.gnb_per_mission})
        figs["fig6"] = F.fig6_calibration(cal6, outd / FIGURE_FILES["fig6"],
                                          paper=R.PAPER_TABLE2, discard_first=discard_first)
        figs["modes"] = F.fig_failure_modes(sx, sr, success, modes, outd / FIGURE_FILES["modes"], title=f" ({label})")
        timings["figures"] = time.perf_counter() - t1
    md_path = None
    if out is not None:
        outd = Path(out)
        outd.mkdir(parents=True, exist_ok=True)
        md_path = outd / "report.md"
        md_path.write_text(render_markdown(rep, {k: p.name for k, p in figs.items()}, notes, oracle))
    timings["total"] = time.perf_counter() - t0
    js = rep.to_json_obj()
    sk = skill_lines(rep, oracle) if oracle else []
    if oracle:
        from imrisk.consumers.analysis.report import skill_captured
        js["skill_captured"] = {"published": skill_captured(rep.pooled.brier, oracle),
                                "gnb": skill_captured(rep.gnb_pooled.brier if rep.gnb_pooled else None, oracle),
                                "constant_brier": oracle["constant_brier"], "oracle_brier": oracle["oracle_brier"]}
    return {"report": rep, "json": js, "markdown": md_path, "figures": figs, "timings_s": timings, "skill_lines": sk}


# ----------------------------------------------------------------------------- markdown

def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f} %"


def _table1(r, title: str) -> list[str]:
    from imrisk.consumers.analysis.report import PAPER_ACCURACY, PAPER_PRECISION, PAPER_RECALL, PAPER_TABLE1, fmt

    c, p = r.confusion, PAPER_TABLE1
    return [
        f"### Table 1 — binary prediction ({title})", "",
        f"Prequential predictions in interaction order; {r.predicted} of {r.interactions} interactions have a usable "
        "prediction (untrained / one-class predictions carry no P̂ and are not counted; the paper counts 999 of 1000). "
        "Predicted success: P̂ ≥ 0.5. Actual→predicted; success is the positive class.", "",
        "| | ours | paper |", "|---|---:|---:|",
        f"| actual F, predicted F (FF) | {c['FF']} | {p['FF']} |",
        f"| actual F, predicted S (FS) | {c['FS']} | {p['FS']} |",
        f"| actual S, predicted F (SF) | {c['SF']} | {p['SF']} |",
        f"| actual S, predicted S (SS) | {c['SS']} | {p['SS']} |",
        f"| interactions / successes | {r.interactions} / {r.successes} | 1000 / 641 |",
        f"| accuracy (FF+SS)/N | {fmt(r.accuracy)} | {fmt(PAPER_ACCURACY)} |",
        f"| precision SS/(FS+SS) | {fmt(r.precision)} | {fmt(PAPER_PRECISION)} |",
        f"| recall SS/(SF+SS) | {fmt(r.recall)} | {fmt(PAPER_RECALL)} |", "",
    ] + _replication(r)


def _replication(r) -> list[str]:
    from imrisk.consumers.analysis.report import fmt, replication
    lines = ["Replication at a glance: each paper figure with its binomial (Wilson) 95 % interval, and whether ours "
             "falls inside (the spread the paper's own 1000 interactions allow by chance).", "",
             "| figure | paper | paper 95 % interval | ours | inside |", "|---|---:|---|---:|:---:|"]
    for x in replication(r):
        mark = "—" if x["inside"] is None else ("yes" if x["inside"] else "**no**")
        lines.append(f"| {x['figure']} | {fmt(x['paper'])} ({x['paper_k']}/{x['paper_n']}) | "
                     f"[{fmt(x['ci95'][0])}, {fmt(x['ci95'][1])}] | {fmt(x['ours'])} | {mark} |")
    return lines + [""]


def _bin_cells(cal, i) -> str:
    if i >= len(cal):
        return "— | — | — | — | — | —"
    b = cal[i]
    lo = "[" if i == 0 else "("
    lo_v = b.p_lower if i == 0 else cal[i - 1].p_upper
    return f"{lo}{lo_v:.2f}, {b.p_upper:.2f}] | {b.n} | {b.s} | {b.median_p:.2f} | {b.rate:.2f} | {b.delta:+.2f}"


def _table2(r, title: str, g=None) -> list[str]:
    """Table 2 for the paper's GNB (``g``, the paper's method) beside the published probability (``r``)."""
    from imrisk.consumers.analysis.report import PAPER_TABLE2, fmt

    lines = [
        f"### Table 2 — probability prediction after the initial learning phase ({title})", "",
        f"First {r.discard_first} usable predictions discarded; the remaining {r.evaluated} sorted by P̂ and cut into "
        f"{r.bins} equal-count bins (sizes differ by at most one). M(P̂) = median P̂ of the bin, R = s/n (eq. 12), "
        "Δ = M(P̂) − R. "
        + ("Left: the paper's GNB (`p_success_gnb`); right: the published probability (`p_success`, the "
           "calibrated experts' aggregate), each binned by its own P̂." if g is not None else ""), "",
    ]
    if g is not None:
        lines += ["| bin | GNB P̂(i∈S\\|σ) | n | s | M(P̂) | R | Δ | published P̂ | n | s | M(P̂) | R | Δ | paper Δ |",
                  "|---:|---|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
    else:
        lines += ["| bin | P̂(i∈S\\|σ) | n | s | M(P̂) | R | Δ | paper Δ |", "|---:|---|---:|---:|---:|---:|---:|---:|"]
    nb = max(len(r.calibration), len(g.calibration) if g is not None else 0)
    for i in range(nb):
        pd = f"{PAPER_TABLE2[i][6]:+.2f}" if r.bins == 10 and i < len(PAPER_TABLE2) else "—"
        mid = f"{_bin_cells(g.calibration, i)} | " if g is not None else ""
        lines.append(f"| {i + 1} | {mid}{_bin_cells(r.calibration, i)} | {pd} |")
    if g is not None:
        lines += ["", "| score (same evaluation set) | paper's GNB | published |", "|---|---:|---:|",
                  f"| Brier score mean (P̂ − y)² | {fmt(g.brier, 4)} | {fmt(r.brier, 4)} |",
                  f"| log loss mean −[y ln P̂ + (1−y) ln(1−P̂)] | {fmt(g.log_loss, 4)} | {fmt(r.log_loss, 4)} |",
                  f"| ECE Σ_b (n_b/N)·\\|mean P̂_b − R_b\\| ({r.bins} equal-count bins) | {fmt(g.ece, 4)} | {fmt(r.ece, 4)} |",
                  f"| accuracy (P̂ ≥ 0.5) | {fmt(g.accuracy)} | {fmt(r.accuracy)} |", ""]
    else:
        lines += ["", "| score (same evaluation set) | ours |", "|---|---:|",
                  f"| Brier score mean (P̂ − y)² | {fmt(r.brier, 4)} |",
                  f"| log loss mean −[y ln P̂ + (1−y) ln(1−P̂)] | {fmt(r.log_loss, 4)} |",
                  f"| ECE Σ_b (n_b/N)·\\|mean P̂_b − R_b\\| ({r.bins} equal-count bins) | {fmt(r.ece, 4)} |", ""]
    return lines


def _modes(r, title: str) -> list[str]:
    fails = r.interactions - r.successes
    lines = [f"### Failure modes ({title})", "", "| mode | count | share of failures |", "|---|---:|---:|"]
    for m, n in r.failure_modes.items():
        lines.append(f"| {m} | {n} | {_pct(n / fails if fails else None)} |")
    return lines + [""]


def _compare(rep) -> list[str]:
    from imrisk.consumers.analysis.report import PAPER_ACCURACY, PAPER_PRECISION, PAPER_RECALL, PAPER_TABLE1, PAPER_TABLE2, fmt

    ms = list(rep.per_mission)
    cols = ms + ["pooled", "paper"]
    rows = [("interactions", lambda r: str(r.interactions), "1000"), ("successes", lambda r: str(r.successes), "641"),
            ("usable predictions", lambda r: str(r.predicted), "999")]
    rows += [(k, (lambda k: lambda r: str(r.confusion[k]))(k), str(PAPER_TABLE1[k])) for k in ("FF", "FS", "SF", "SS")]
    rows += [("accuracy", lambda r: fmt(r.accuracy), fmt(PAPER_ACCURACY)), ("precision", lambda r: fmt(r.precision), fmt(PAPER_PRECISION)),
             ("recall", lambda r: fmt(r.recall), fmt(PAPER_RECALL)), ("Brier", lambda r: fmt(r.brier, 4), "—"),
             ("log loss", lambda r: fmt(r.log_loss, 4), "—"), ("ECE", lambda r: fmt(r.ece, 4), "—")]
    head = "| metric | " + " | ".join(cols) + " |"
    sep = "|---|" + "---:|" * len(cols)
    lines = ["## Comparison of missions", "", "### Table 1 and scores, one column per mission", "", head, sep]
    for name, f, paper in rows:
        lines.append(f"| {name} | " + " | ".join(f(rep.per_mission[m]) for m in ms) + f" | {f(rep.pooled)} | {paper} |")
    nb = max(len(r.calibration) for r in [rep.pooled, *rep.per_mission.values()])
    lines += ["", "### Table 2 Δ = M(P̂) − R per bin, one column per mission", "", head.replace("metric", "bin"), sep]
    for b in range(nb):
        vals = [f"{r.calibration[b].delta:+.2f}" if b < len(r.calibration) else "—"
                for r in [*(rep.per_mission[m] for m in ms), rep.pooled]]
        paper = f"{PAPER_TABLE2[b][6]:+.2f}" if rep.pooled.bins == 10 and b < 10 else "—"
        lines.append(f"| {b + 1} | " + " | ".join(vals) + f" | {paper} |")
    return lines + [""]


def render_markdown(rep, figure_files: dict[str, str], notes: Sequence[str] = (), oracle: dict | None = None) -> str:
    ms = list(rep.per_mission)
    lines = ["# imrisk post-mission report", "",
             f"Store `{rep.store}`; mission{'s' if len(ms) > 1 else ''}: {', '.join(f'`{m}`' for m in ms)}. "
             "Computed with DuckDB over the store's Parquet segments. Paper: *Towards a framework for evaluation "
             "of spatial uncertainty for risk-based robotic decision-making* (Dataset 1).", ""]
    if len(ms) > 1:
        lines += _compare(rep)
        lines += _table1(rep.pooled, "pooled") + _table2(rep.pooled, "pooled", rep.gnb_pooled) + _modes(rep.pooled, "pooled")
    for m in ms:
        lines += ([f"## Mission `{m}`", ""] if len(ms) > 1 else [])
        r = rep.per_mission[m]
        lines += _table1(r, m) + _table2(r, m, rep.gnb_per_mission.get(m)) + _modes(r, m)
    if oracle:
        lines += ["## Skill captured against the σ-only oracle", "", "```"] + skill_lines(rep, oracle) + ["```", ""]
    if figure_files:
        caps = {"fig4": "Fig. 4 — outcomes vs summed translational and rotational uncertainty",
                "fig5": "Fig. 5 — running prequential accuracy, recorded and randomised orders",
                "fig6": "Fig. 6 — predicted vs observed success per Table 2 bin",
                "modes": "Failure modes by uncertainty band"}
        lines += ["## Figures", ""]
        for k, f in figure_files.items():
            lines += [f"![{caps.get(k, k)}]({f})", "", f"*{caps.get(k, k)}*", ""]
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(lines)
