"""The oracle bench's estimators, on outcomes with a known P(success | σ) (no simulator)."""

from __future__ import annotations

import json

import numpy as np

import pytest

from imrisk.ops.bench.bench_oracle import BARS, main, oracle_figures, paired_skill, skill_streams, stream_spread
from imrisk.schemas.vocabulary import S_EQ8


def _known(M=4000, R=2, seed=0):
    rng = np.random.default_rng(seed)
    sigma = np.abs(rng.normal(size=(M, 6))) * np.array(S_EQ8)
    p = 1.0 / (1.0 + np.exp(-(3.0 - 0.8 * (sigma / np.array(S_EQ8)).sum(axis=1))))
    return sigma, p, rng.random((M, R)) < p[:, None]


def test_the_oracle_brier_is_unbiased_and_its_interval_covers_the_truth():
    sigma, p, outcomes = _known()
    f = oracle_figures(outcomes)
    truth = float(np.mean(p * (1 - p)))
    lo, hi = f["oracle_brier_ci95"]
    assert lo <= truth <= hi, (lo, truth, hi)
    s = float(np.mean(p))
    assert abs(f["success"] - s) < 4 * np.sqrt(s * (1 - s) / outcomes.size)
    acc_lo, acc_hi = f["oracle_accuracy_bounds"]
    assert acc_lo <= float(np.mean(np.maximum(p, 1 - p))) <= acc_hi


def test_skill_is_one_for_the_truth_and_the_streams_run_cold_and_warm():
    sigma, p, outcomes = _known(M=1200)
    f = oracle_figures(outcomes)
    rows = skill_streams(sigma, outcomes, f, n=300, seeds=(0,), discard=30)
    assert {r["mode"] for r in rows} == {"cold", "warm"}
    for r in rows:
        bc, bo = r["constant_brier"], r["oracle_brier"]
        assert r["skill_published"] == (bc - r["brier_published"]) / (bc - bo)
        assert r["skill_published_stream"] == (bc - r["brier_published"]) / (bc - r["stream_oracle_brier"])
        assert r["skill_published"] > r["skill_gnb"] - 0.5  # defined numbers, published not far behind


def test_main_reuses_simulations_from_a_file(tmp_path):
    sigma, _, outcomes = _known(M=400)
    src = tmp_path / "sims.json"
    src.write_text(json.dumps({"sigma": sigma.tolist(), "outcomes": outcomes.astype(int).tolist(), "seconds": 1.0}))
    out = tmp_path / "oracle.json"
    assert main(["--from", str(src), "--out", str(out), "--streams", "3"]) == 0
    d = json.loads(out.read_text())
    assert d["M"] == 400 and d["R"] == 2 and len(d["skill"]) == 6 and 0 < d["oracle_brier"] < d["constant_brier"]


def test_paired_skill_is_one_for_the_truth_and_zero_for_the_constant():
    """Scored on every outcome of each σ against the unbiased oracle on the same σ: the true
    P(success | σ) captures all the skill (its interval covers 1), the constant none (exactly)."""
    _, p, outcomes = _known(M=4000)
    s = float(outcomes.mean())
    sk, lo, hi = paired_skill(p, outcomes, s)
    assert lo <= 1.0 <= hi and abs(sk - 1.0) < 0.1, (sk, lo, hi)
    assert paired_skill(np.full(len(p), s), outcomes, s)[0] == 0.0
    half = np.clip(0.5 * (p + s), 0, 1)  # halfway to the constant: a quarter of the squared error is left
    sk_half, lo, hi = paired_skill(half, outcomes, s)
    assert lo <= 0.75 <= hi, (sk_half, lo, hi)


def test_main_pools_the_simulations_of_several_files(tmp_path):
    files = []
    for seed in (1, 2):
        sigma, _, outcomes = _known(M=300, seed=seed)
        f = tmp_path / f"sims{seed}.json"
        f.write_text(json.dumps({"sigma": sigma.tolist(), "outcomes": outcomes.astype(int).tolist(), "seconds": 2.0}))
        files.append(str(f))
    out = tmp_path / "oracle.json"
    assert main(["--from", *files, "--out", str(out), "--results", str(tmp_path / "res"), "--streams", "4"]) == 0
    d = json.loads(out.read_text())
    assert d["M"] == 600 and d["seconds"] == 4.0
    assert all("skill_published_paired_ci95" in r for r in d["skill"])
    assert (tmp_path / "res" / "oracle.png").stat().st_size > 0
    md = (tmp_path / "res" / "oracle.md").read_text()
    assert "| seed | start |" in md and "## Over 4 streams" in md
    assert len(d["skill"]) == 6  # the per-seed table: seeds 0-2, cold and warm
    assert d["streams"]["warm"]["skill_published"]["n"] == 4


def test_the_spread_over_streams_is_their_mean_and_t_interval():
    rows = [{"mode": m, "seed": i, "skill_published": v, "skill_published_paired": v - 0.1, "skill_gnb": 0.5,
             "skill_gnb_paired": 0.4} for m in ("cold", "warm") for i, v in enumerate((0.6, 0.8, 1.0, 0.9))]
    s = stream_spread(rows)["cold"]["skill_published"]
    assert s["n"] == 4 and s["mean"] == pytest.approx(0.825) and s["below_bar"] == 1  # 0.6 < 0.7
    half = 3.182446305284263 * np.std([0.6, 0.8, 1.0, 0.9], ddof=1) / 2  # t(0.975, 3) * sd / sqrt(4)
    assert s["mean_ci95"] == pytest.approx([0.825 - half, 0.825 + half])
    assert stream_spread(rows)["warm"]["skill_published"]["below_bar"] == 2 and BARS["warm"] == 0.85


def test_fewer_than_three_streams_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--from", "x.json", "--streams", "2", "--out", str(tmp_path / "o.json")])
    assert "--streams must be >= 3, got 2" in capsys.readouterr().err
