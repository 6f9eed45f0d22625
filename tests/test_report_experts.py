"""The report shows the paper's GNB and the published probability side by side, and the
skill captured against an `imrisk bench oracle` file."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from imrisk.consumers.analysis.report import build_report, skill_captured
from imrisk.ops.cmd_eval import events_of, fold, write_store
from imrisk.producers.reallike import reallike_stream


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    s = reallike_stream(800, 9, failure_rate=0.35)
    data = {"sigma": s.sigma, "success": s.success, "n": 800, "keys": np.array([["o", "t", "c"]] * 800, dtype=object)}
    dets, outs = events_of(data, "m-rl")
    preds = fold(dets, outs)
    d = tmp_path_factory.mktemp("store")
    write_store(d, "m-rl", dets, preds, outs)
    return d, preds, s


def test_both_probabilities_are_reported_from_their_own_columns(store):
    d, preds, s = store
    rep = build_report(d, discard_first=100)
    y = s.success[100 + 1:]  # predictions exist from interaction 2 on; the first 100 usable ones are discarded

    def brier(attr):
        usable = [(getattr(p, attr), bool(yy)) for p, yy in zip(preds, s.success) if getattr(p, attr) is not None]
        ev = usable[100:]
        return float(np.mean([(p - yy) ** 2 for p, yy in ev]))
    assert len(y) > 0
    assert rep.pooled.brier == pytest.approx(brier("p_success"), abs=1e-12)
    assert rep.gnb_pooled.brier == pytest.approx(brier("p_success_gnb"), abs=1e-12)
    assert rep.pooled.brier < rep.gnb_pooled.brier


@pytest.mark.integration  # starts imrisk processes
def test_report_oracle_prints_the_skill_captured(store, tmp_path):
    d, _, _ = store
    oracle = tmp_path / "oracle.json"
    oracle.write_text(json.dumps({"constant_brier": 0.23, "oracle_brier": 0.13}))
    out = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "report", "--store", str(d), "--json",
                          "--oracle", str(oracle)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    js = json.loads(out.stdout)
    sk = js["skill_captured"]
    assert sk["published"] == pytest.approx((0.23 - js["brier"]) / (0.23 - 0.13))
    assert sk["gnb"] == pytest.approx((0.23 - js["gnb"]["brier"]) / (0.23 - 0.13))
    assert skill_captured(0.13, {"constant_brier": 0.23, "oracle_brier": 0.13}) == pytest.approx(1.0)
    md = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "report", "--store", str(d), "--out", str(tmp_path / "r"),
                         "--no-figures", "--oracle", str(oracle)], capture_output=True, text=True, timeout=120)
    assert md.returncode == 0 and "skill captured" in md.stdout
    text = (tmp_path / "r" / "report.md").read_text()
    assert "GNB P̂" in text and "published P̂" in text and "| score (same evaluation set) | paper's GNB | published |" in text


@pytest.mark.integration  # starts imrisk processes
def test_a_bad_oracle_file_is_a_typed_error(store, tmp_path):
    d, _, _ = store
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"constant_brier": 0.1, "oracle_brier": 0.2}))
    out = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "report", "--store", str(d), "--json", "--oracle", str(bad)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "--oracle" in out.stderr
