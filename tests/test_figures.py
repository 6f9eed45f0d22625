"""Figures 4-6 and the failure-mode bars: one non-trivial PNG each, referenced by report.md."""

from __future__ import annotations

from PIL import Image

from imrisk.producers.synthetic import write_mission
from imrisk.ops.cmd_report import FIGURE_FILES, write_report


def _check_pngs(out, figs):
    assert set(figs) == set(FIGURE_FILES)
    md = (out / "report.md").read_text()
    for key, name in FIGURE_FILES.items():
        path = out / name
        assert figs[key] == path and path.exists()
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size > 20_000, name  # a plot, not an empty canvas
        with Image.open(path) as im:
            w, h = im.size
            assert w >= 600 and h >= 500, (name, im.size)
            # more than a handful of colours: axes, markers, text were drawn
            assert len(im.convert("RGB").getcolors(maxcolors=1 << 20) or []) > 50, name
        assert f"]({name})" in md


def test_figures_one_mission(tmp_path):
    write_mission(tmp_path / "store", "m1", 400, 3)
    res = write_report(tmp_path / "store", tmp_path / "out", ["m1"], shuffles=3)
    _check_pngs(tmp_path / "out", res["figures"])
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| actual F, predicted S (FS) |" in md and "paper Δ" in md


def test_figures_several_missions_overlaid(tmp_path):
    write_mission(tmp_path / "store", "m1", 300, 1)
    write_mission(tmp_path / "store", "m2", 300, 2)
    res = write_report(tmp_path / "store", tmp_path / "out", None, shuffles=2)
    _check_pngs(tmp_path / "out", res["figures"])
    md = (tmp_path / "out" / "report.md").read_text()
    assert "## Comparison of missions" in md and "| metric | m1 | m2 | pooled | paper |" in md
