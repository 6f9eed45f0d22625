"""The paper's figures as PNG files (matplotlib, Agg backend, no display needed).

Pure drawing: every function takes plain arrays / report values, writes one PNG and
returns its path. Units: Σσ of x, y, z in metres, Σσ of roll, pitch, yaw in radians,
probabilities and accuracies unitless in [0, 1].

- `fig4_outcomes`      outcomes over Σσ_xyz × Σσ_φθψ (o success, × failure)
- `fig5_accuracy`      running prequential accuracy, recorded order vs shuffled orders
- `fig6_calibration`   M(P̂) vs R per Table 2 bin, with the diagonal and the paper's bins
- `fig_failure_modes`  outcome / failure-mode shares per σ band (stacked bars)
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["fig4_outcomes", "fig5_accuracy", "fig6_calibration", "fig_failure_modes", "MODE_COLORS"]

MODE_COLORS = {"none": "#2ca02c", "missed_grasp": "#d62728", "dropped": "#ff7f0e", "inaccurate": "#9467bd",
               "tipped": "#8c564b", "aborted": "#7f7f7f"}
_MISSION_COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]
_DPI = 120


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def _subsample(n: int, max_points: int, seed: int = 0) -> np.ndarray:
    if n <= max_points:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, max_points, replace=False))


def fig4_outcomes(sigma_xyz_m: np.ndarray, sigma_rpy_rad: np.ndarray, success: np.ndarray, path: str | Path,
                  *, title: str = "", max_points: int = 20_000) -> Path:
    """Figure 4: each interaction at (Σσ_xyz, Σσ_φθψ), success ○ / failure ×.
    Above `max_points` a seeded random subsample is drawn (said in the title)."""
    n = len(success)
    idx = _subsample(n, max_points)
    x, y, s = sigma_xyz_m[idx], sigma_rpy_rad[idx], np.asarray(success, bool)[idx]
    fig, ax = plt.subplots(figsize=(7.5, 6), layout="constrained")
    ax.scatter(x[s], y[s], marker="o", facecolors="none", edgecolors=MODE_COLORS["none"], s=22, linewidths=0.9,
               label=f"success ({int(np.sum(success))} of {n})")
    ax.scatter(x[~s], y[~s], marker="x", color=MODE_COLORS["missed_grasp"], s=22, linewidths=0.9,
               label=f"failure ({n - int(np.sum(success))} of {n})")
    sub = f" — random {len(idx):,} of {n:,} shown" if len(idx) < n else ""
    ax.set_title(f"Fig. 4 · Interaction outcomes vs summed pose uncertainty{title}{sub}")
    ax.set_xlabel("Σσ translation  σx + σy + σz  (m)")
    ax.set_ylabel("Σσ rotation  σφ + σθ + σψ  (rad)")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", framealpha=0.9)
    return _save(fig, path)


def _thin(k: np.ndarray, y: np.ndarray, max_points: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """Keep every point of the first 500 and an even stride after (lines of 1M points)."""
    n = len(k)
    if n <= max_points:
        return k, y
    idx = np.unique(np.concatenate([np.arange(min(500, n)), np.linspace(0, n - 1, max_points - 500).astype(int)]))
    return k[idx], y[idx]


from .report import PAPER_ACCURACY as PAPER_FINAL_ACCURACY  # noqa: E402  (670/999, section 4.1)


def fig5_accuracy(recorded: Mapping[str, tuple[np.ndarray, np.ndarray]],
                  shuffled: Mapping[str, np.ndarray | None], path: str | Path, *, initial: int = 100,
                  note: str = "") -> Path:
    """Figure 5: running prequential accuracy over interactions.

    `recorded`: label → (interaction ordinal, running accuracy) in the recorded order;
    `shuffled`: label → (orders, n) running accuracies of re-runs in randomised orders
    (or None): drawn as min / max / median lines and the interquartile area. One label
    draws the paper's figure; several overlay their recorded lines and IQR areas.
    """
    fig, ax = plt.subplots(figsize=(9, 5.5), layout="constrained")
    several = len(recorded) > 1
    for i, (label, (k, acc)) in enumerate(recorded.items()):
        col = _MISSION_COLORS[i % len(_MISSION_COLORS)]
        sh = shuffled.get(label)
        if sh is not None and len(sh):
            ks = np.arange(1, sh.shape[1] + 1)
            with np.errstate(all="ignore"), __import__("warnings").catch_warnings():
                __import__("warnings").simplefilter("ignore", RuntimeWarning)
                q = np.nanpercentile(sh, [0, 25, 50, 75, 100], axis=0)
            kk, _ = _thin(ks, ks)
            j = kk - 1
            band = "#1f77b4" if not several else col
            ax.fill_between(kk, q[1][j], q[3][j], color=band, alpha=0.18 if several else 0.25, linewidth=0,
                            label=f"{label}: {len(sh)} randomised orders, interquartile range" if several
                            else f"{len(sh)} randomised orders: interquartile range")
            ax.plot(kk, q[2][j], color=band, lw=1.0, ls="--",
                    label=f"{label}: randomised median" if several else "randomised orders: median")
            if not several:
                ax.plot(kk, q[0][j], color=band, lw=0.8, ls=":", label="randomised orders: min / max")
                ax.plot(kk, q[4][j], color=band, lw=0.8, ls=":")
        kt, at = _thin(k, acc)
        ax.plot(kt, at, color=col if several else "#d62728", lw=1.6,
                label=f"{label}: recorded order" if several else f"recorded order ({label})")
    ax.axvline(initial, color="k", lw=1, ls="-.", label=f"end of initial learning ({initial})")
    ax.axhline(PAPER_FINAL_ACCURACY, color="#2ca02c", lw=1.2, ls="--",
               label=f"paper's final accuracy ({PAPER_FINAL_ACCURACY:.0%}, 670 of 999)")
    ax.set_ylim(0, 1)
    n_max = max((len(k) for k, _ in recorded.values()), default=0)
    if n_max > 10_000:  # a linear axis would hide the initial learning phase
        ax.set_xscale("log")
    ax.set_xlim(left=1)
    ax.set_xlabel("interaction (mission order, 1 = first)" + (", log scale" if n_max > 10_000 else ""))
    ax.set_ylabel("running prequential accuracy (fraction correct)")
    ax.set_title("Fig. 5 · Accuracy development: predicted vs actual outcome" + (f"\n{note}" if note else ""))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8.5, framealpha=0.9)
    return _save(fig, path)


def fig6_calibration(bins: Mapping[str, Sequence], path: str | Path, *, paper: Sequence[tuple] | None = None,
                     discard_first: int = 100) -> Path:
    """Figure 6: per Table 2 bin, the median predicted P̂ (x) against the observed
    success rate R (y), ± one binomial standard error; the diagonal is perfect
    calibration. `bins`: label → CalibrationBin list; `paper`: the paper's rows."""
    fig, ax = plt.subplots(figsize=(6.8, 6.5), layout="constrained")
    ax.plot([0, 1], [0, 1], color="k", lw=1, ls="--", label="perfect calibration (R = M(P̂))")
    if paper:
        ax.plot([r[4] for r in paper], [r[5] for r in paper], "s", color="#7f7f7f", mfc="none", ms=7,
                label="paper, Table 2")
    for i, (label, bs) in enumerate(bins.items()):
        if not bs:
            continue
        col = _MISSION_COLORS[i % len(_MISSION_COLORS)] if len(bins) > 1 else "#1f77b4"
        m = np.array([b.median_p for b in bs])
        r = np.array([b.rate for b in bs])
        n = np.array([b.n for b in bs])
        se = np.sqrt(r * (1 - r) / n)
        xerr = np.vstack([m - np.array([b.p_lower for b in bs]), np.array([b.p_upper for b in bs]) - m])
        ax.errorbar(m, r, yerr=se, xerr=xerr, fmt="o-", color=col, ms=6, lw=1.2, elinewidth=0.7, capsize=2,
                    label=f"{label}: {len(bs)} bins of ~{int(np.median(n))} (x bar: P̂ range, y bar: ±1 s.e.)")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_xlabel("median predicted success probability M(P̂) per bin")
    ax.set_ylabel("observed success rate R = s / n per bin")
    ax.set_title(f"Fig. 6 · Predicted vs observed success\n(after the first {discard_first} predictions, "
                 "equal-count bins)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8.5, framealpha=0.9)
    return _save(fig, path)


def _band_edges(v: np.ndarray, bands: int) -> np.ndarray:
    edges = np.quantile(v, np.linspace(0, 1, bands + 1)) if len(v) else np.zeros(bands + 1)
    return np.unique(edges)


def fig_failure_modes(sigma_xyz_m: np.ndarray, sigma_rpy_rad: np.ndarray, success: np.ndarray,
                      failure_mode: np.ndarray, path: str | Path, *, bands: int = 6, title: str = "") -> Path:
    """Outcome shares per σ band: two panels (translation Σσ, rotation Σσ), each cut into
    `bands` equal-count bands; bars stacked by failure mode (``none`` = success), in % of
    the band, with the band's n above the bar."""
    modes = np.where(np.asarray(success, bool), "none", np.asarray(failure_mode, dtype=object)).astype(str)
    order = [m for m in MODE_COLORS if m in set(modes)] + sorted(set(modes) - set(MODE_COLORS))
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5), layout="constrained", sharey=True)
    for ax, v, unit, name, scale in ((axes[0], sigma_xyz_m, "mm", "Σσ translation σx+σy+σz", 1000.0),
                                     (axes[1], sigma_rpy_rad, "mrad", "Σσ rotation σφ+σθ+σψ", 1000.0)):
        edges = _band_edges(np.asarray(v), bands)
        which = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, len(edges) - 2)
        nb = len(edges) - 1
        bottom = np.zeros(nb)
        totals = np.bincount(which, minlength=nb).astype(float)
        for mode in order:
            cnt = np.bincount(which[modes == mode], minlength=nb)
            share = 100 * cnt / np.where(totals > 0, totals, 1)
            ax.bar(np.arange(nb), share, bottom=bottom, color=MODE_COLORS.get(mode, "k"), width=0.8,
                   label="success" if mode == "none" else mode.replace("_", " "), edgecolor="white", linewidth=0.5)
            bottom += share
        for b in range(nb):
            ax.text(b, 101, f"n={int(totals[b])}", ha="center", va="bottom", fontsize=8)
        ax.set_xticks(np.arange(nb), [f"{edges[b] * scale:.0f}–{edges[b + 1] * scale:.0f}" for b in range(nb)],
                      fontsize=8.5)
        ax.set_xlabel(f"{name} band ({unit}), equal-count bands")
        ax.set_ylim(0, 108)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("share of interactions in the band (%)")
    h, lab = axes[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside right center", title="outcome")
    fig.suptitle(f"Failure modes by pose-uncertainty band{title}")
    return _save(fig, path)
