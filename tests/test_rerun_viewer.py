"""rerun's own viewer, headless, on a replayed mission: no view reports an error, the robot
and the task objects share the world frame in the viewer's transform graph, and the
screenshots show a scene (skipped, saying why, where no Vulkan device can be had)."""

from __future__ import annotations

import numpy as np
import psutil
import pytest
from PIL import Image
from rerun.chunk import RrdReader

from imrisk.consumers.analysis.rerun_blueprint import WORLD_FRAME
from imrisk.consumers.analysis.rerun_log import record_mission
from imrisk.consumers.analysis.rerun_viewer import (HeadlessViewer, ViewerUnavailable, group_alive,
                                                    mission_moments, vulkan_available)
from imrisk.producers.synthetic import write_mission

pytestmark = [pytest.mark.slow, pytest.mark.integration]

N, SAMPLES = 8, 20
SKIP_NO_VULKAN = ("no Vulkan device here: rerun's viewer cannot render headless without one "
                  "(apt-get install mesa-vulkan-drivers gives llvmpipe, a software device)")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("viewer")
    write_mission(d / "store", "m1", N, 0, trajectories=True, samples_per_interaction=SAMPLES)
    stats = record_mission(d / "store", "m1", d / "m1.rrd")
    return d / "m1.rrd", stats


def open_viewer(rrd) -> HeadlessViewer:
    if not vulkan_available():
        pytest.skip(SKIP_NO_VULKAN)
    try:
        return HeadlessViewer(rrd).__enter__()
    except ViewerUnavailable as e:
        if e.reason in ("no_vulkan", "no_rerun") or "adapter" in str(e).lower():
            pytest.skip(f"{SKIP_NO_VULKAN}: {e}")
        raise


def reaches(parents: dict[str, set[str]], frame: str, root: str) -> bool:
    seen, todo = set(), [frame]
    while todo:
        f = todo.pop()
        if f == root:
            return True
        if f not in seen:
            seen.add(f)
            todo.extend(parents.get(f, ()))
    return False


def scene_pixels(path) -> np.ndarray:
    """The 3D view's part of a 1920×1080 screenshot (left 60 %, below the title bars)."""
    with Image.open(path) as im:
        assert im.size == (1920, 1080)
        return np.asarray(im.convert("RGB"))[80:1040, 0:1150].astype(np.int16)


def test_no_view_reports_an_error_and_the_screenshots_show_the_scene(recording, tmp_path):
    rrd, stats = recording
    v = open_viewer(rrd)
    try:
        views = {view.origin: view for view in v.state().views}
        assert views["/world"].view_class == "3D" and all(view.visible for view in views.values())
        assert {"/metrics/p_success", "/metrics/sigma_mm", "/metrics/sigma_mrad", "/interaction/current"} <= set(views)
        for i in range(1, N + 1):  # every interaction's end state, then every start on sim_time
            v.set_time("interaction", sequence=i)
            assert v.view_errors() == [], i
        for i, t in stats.starts_s.items():
            v.set_time("sim_time", duration_s=t + 0.01)
            assert v.view_errors() == [], i
        parents = v.frame_parents()  # the viewer's own transform graph
        for frame in ("panda_link0", "panda_hand", "tf#/world/object/housing", "tf#/world/target/acceptance"):
            assert reaches(parents, frame, WORLD_FRAME), frame
        moments = mission_moments(stats)
        assert [m.name for m in moments][:2] == ["approach", "place"] and len(moments) == 3
        shots = {m.name: v.screenshot(tmp_path / f"{m.name}.png", timeline=m.timeline, sequence=m.sequence,
                                      duration_s=m.duration_s) for m in moments}
        wrapper = psutil.Process(v.proc.pid)
        binary = wrapper.children(recursive=True)  # `rerun` is a Python wrapper around the viewer binary
        assert binary
    finally:
        v.close()
    assert not group_alive(wrapper.pid)
    assert not [b for b in binary if b.is_running() and b.status() != psutil.STATUS_ZOMBIE]  # nothing left running
    scenes = {k: scene_pixels(p) for k, p in shots.items()}
    # measured on a real mission at this camera: the arm, part and goal cover ~12 % of the scene
    # (std ≈ 45); the same recording without the robot ~1 % (std ≈ 8–12); an empty view less
    for k, px in scenes.items():
        assert px.std() > 25, k
        assert (np.abs(px - px[0, 0]).sum(axis=2) > 60).mean() > 0.05, k
    # the arm moved and the part changed place between the approach and the place
    assert np.abs(scenes["approach"] - scenes["place"]).sum(axis=2).astype(bool).mean() > 0.01


def test_the_viewer_reports_the_error_on_a_recording_without_the_base_transform(recording, tmp_path):
    """The negative control: without the static base transform (and, as before issue 19,
    without a blueprint) the viewer's own 3D view reports that a frame has no path."""
    rrd, _ = recording
    cut = tmp_path / "no_base.rrd"
    RrdReader(str(rrd)).stream().drop(content="/world/robot/base").write_rrd(cut, application_id="imrisk",
                                                                             recording_id="m1")
    v = open_viewer(cut)
    try:
        v.set_time("interaction", sequence=1)
        errors = []
        for _ in range(40):  # the heuristic blueprint is built over a few frames: bounded retries
            errors = v.view_errors()
            if errors:
                break
        assert any("No transform path" in summary for _, summary in errors), errors
        assert not reaches(v.frame_parents(), "panda_link0", WORLD_FRAME)
    finally:
        v.close()


def test_cli_screenshots_writes_three_small_pngs(tmp_path):
    import argparse

    from imrisk.ops import cmd_replay_rrd

    if not vulkan_available():
        pytest.skip(SKIP_NO_VULKAN)
    write_mission(tmp_path / "store", "m1", N, 0, trajectories=True, samples_per_interaction=SAMPLES)
    p = argparse.ArgumentParser()
    cmd_replay_rrd.add_arguments(p)
    rc = cmd_replay_rrd.run(p.parse_args(["--store", str(tmp_path / "store"), "--mission", "m1", "--rrd",
                                          str(tmp_path / "m1.rrd"), "--screenshots", str(tmp_path / "shots")]))
    assert rc == 0  # 1 if any view had reported an error
    pngs = sorted(q.name for q in (tmp_path / "shots").glob("*.png"))
    assert pngs == ["approach.png", "missed_grasp.png", "place.png"]  # the synthetic mission has missed grasps
    for q in (tmp_path / "shots").glob("*.png"):
        with Image.open(q) as im:
            assert im.size == (1920, 1080) and im.mode == "P"  # palette: small enough for docs/
        assert q.stat().st_size < 400_000
