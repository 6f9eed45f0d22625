"""The three example questions of storage/README.md, run on a store with known answers."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import pytest

from imrisk.schemas.testing import example_events
from imrisk.storage import SegmentWriter, connect, query

README = Path(__file__).resolve().parents[1] / "storage" / "README.md"


def _queries() -> list[str]:
    return re.findall(r"```sql\n(.*?)```", README.read_text(), re.S)


def _store(tmp_path):
    """m-a: accurate first half, wrong second half; m-b: steady. σ_x grows with i."""
    ex = example_events()
    w = SegmentWriter(tmp_path)
    truth = []
    for mission in ("m-a", "m-b"):
        for i in range(1, 41):
            sx = 0.001 * i
            success = i % 3 != 0 if mission == "m-b" else i <= 20 or i % 2 == 0
            p = (0.8 if i % 3 != 0 else 0.3) if mission == "m-b" else (0.9 if success else 0.2) if i <= 20 else 0.1 if success else 0.7
            env = dict(mission_id=mission, interaction_id=i, seq=i)
            w.add(replace(ex["detection"], **env, source="cam-1", sigma=(sx, 0.0, 0.0, 0.0, 0.0, 0.0)))
            w.add(replace(ex["prediction"], **env, source="gnb-1", p_success=p, p_failure=1 - p, status="ok"))
            w.add(replace(ex["outcome"], **env, source="sim-1", success=success,
                          failure_mode="none" if success else "missed_grasp"))
            truth.append((mission, i, sx, p, success))
    w.flush()
    return truth


def test_readme_has_three_questions():
    assert len(_queries()) == 3


def test_failure_rate_by_sigma_band(tmp_path):
    truth = _store(tmp_path)
    rows = query(connect(tmp_path), _queries()[0]).to_pylist()
    ordered = sorted(truth, key=lambda t: (t[2], t[0], t[1]))
    assert [r["band"] for r in rows] == [1, 2, 3, 4, 5] and all(r["n"] == 16 for r in rows)
    for band, r in enumerate(rows):
        chunk = ordered[band * 16:(band + 1) * 16]
        assert r["failure_rate"] == pytest.approx(sum(not t[4] for t in chunk) / 16)
        assert r["sigma_from_m"] == pytest.approx(chunk[0][2]) and r["sigma_to_m"] == pytest.approx(chunk[-1][2])


def test_calibration_by_mission(tmp_path):
    truth = _store(tmp_path)
    rows = query(connect(tmp_path), _queries()[1]).to_pylist()
    assert [r["mission_id"] for r in rows] == ["m-a", "m-b"]
    for r in rows:
        ts = [t for t in truth if t[0] == r["mission_id"]]
        assert r["n"] == 40
        assert r["mean_predicted"] == pytest.approx(sum(t[3] for t in ts) / 40)
        assert r["observed"] == pytest.approx(sum(t[4] for t in ts) / 40)
        assert r["brier"] == pytest.approx(sum((t[3] - t[4]) ** 2 for t in ts) / 40)


def test_missions_whose_accuracy_dropped(tmp_path):
    _store(tmp_path)
    rows = query(connect(tmp_path), _queries()[2]).to_pylist()
    assert [r["mission_id"] for r in rows] == ["m-a"]
    assert rows[0]["accuracy_first_half"] == pytest.approx(1.0)
    assert rows[0]["accuracy_second_half"] == pytest.approx(0.0)
