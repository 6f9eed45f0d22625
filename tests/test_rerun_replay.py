"""The .rrd read back with rerun's own reader: entities, timelines, one entry per sample, one
connected frame tree rooted at the world, and the blueprint an operator opens it with."""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from imrisk.consumers.analysis.rerun_blueprint import WORLD_FRAME
from imrisk.consumers.analysis.rerun_log import RerunLogger, open_recording, record_mission
from imrisk.producers.synthetic import mission_events, write_mission
from imrisk.schemas.errors import ConfigError, StoreError

N, SAMPLES = 12, 25

# archetypes a 3D view draws (their component columns are named "<Archetype>:<field>")
SPATIAL_3D = {"Asset3D", "Boxes3D", "Cylinders3D", "Capsules3D", "Ellipsoids3D", "Mesh3D", "Points3D",
              "LineStrips3D", "Arrows3D", "TransformAxes3D"}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    s = tmp_path_factory.mktemp("store")
    write_mission(s, "m1", N, 0, trajectories=True, samples_per_interaction=SAMPLES)
    return s


@pytest.fixture(scope="module")
def m1_rrd(store, tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "m1.rrd"
    st = record_mission(store, "m1", path)
    assert st.interactions == N and st.samples == N * SAMPLES and st.bytes > 0
    return path


def read(path):
    """entity → list of record batches (non-static), plus the set of all entity paths."""
    rows = defaultdict(list)
    paths = set()
    for c in RrdReader(str(path)).stream().to_chunks():
        paths.add(c.entity_path)
        if not c.is_static:
            rows[c.entity_path].append(c.to_record_batch())
    return rows, paths


def timeline(batches, name):
    return np.concatenate([b.column(name).cast(pa.int64()).to_numpy(zero_copy_only=False) for b in batches])


def _parent_entity(path: str) -> str:
    return path.rsplit("/", 1)[0] or "/"


def _values(batch, name):
    return [v for row in batch.column(name).to_pylist() if row for v in row]


def frames_of_3d_entities(path):
    """Rerun's transform rules applied to what the file holds.

    Returns (entity → frames its 3D data is in, frame → parent frames). An entity's frame is
    its ``CoordinateFrame`` if logged, else its implicit frame ``tf#<path>``. A Transform3D
    row links child_frame (default: the entity's implicit frame) to parent_frame (default:
    the parent entity's implicit frame). An implicit frame with no transform of its own
    hangs under its parent entity's implicit frame (identity)."""
    spatial: dict[str, set[str]] = defaultdict(set)
    coordinate: dict[str, set[str]] = defaultdict(set)
    parents: dict[str, set[str]] = defaultdict(set)
    own_parent: set[str] = set()  # implicit frames whose parent a Transform3D names
    entities: set[str] = set()
    for chunk in RrdReader(str(path)).stream().to_chunks():
        e = chunk.entity_path
        entities.add(e)
        rb = chunk.to_record_batch()
        names = set(rb.schema.names)
        archetypes = {n.split(":", 1)[0] for n in names if ":" in n}
        if archetypes & SPATIAL_3D:
            spatial[e]
        if "CoordinateFrame:frame" in names:
            coordinate[e] |= set(_values(rb, "CoordinateFrame:frame"))
        if any(n.startswith("Transform3D:") for n in names):
            n_rows = rb.num_rows
            child = (rb.column("Transform3D:child_frame").to_pylist() if "Transform3D:child_frame" in names
                     else [None] * n_rows)
            parent = (rb.column("Transform3D:parent_frame").to_pylist() if "Transform3D:parent_frame" in names
                      else [None] * n_rows)
            for c, p in zip(child, parent):
                c = c[0] if c else f"tf#{e}"
                p = p[0] if p else f"tf#{_parent_entity(e)}"
                parents[c].add(p)
                if c == f"tf#{e}":
                    own_parent.add(c)
    for e in entities:  # implicit frames chain up the entity tree
        while e != "/":
            if f"tf#{e}" not in own_parent:
                parents[f"tf#{e}"].add(f"tf#{_parent_entity(e)}")
            e = _parent_entity(e)
    for e in spatial:
        spatial[e] = coordinate.get(e) or {f"tf#{e}"}
    return dict(spatial), parents


def unreachable_from_world(path, world=WORLD_FRAME) -> dict[str, set[str]]:
    """3D entities (→ their frames) with no transform path to `world`."""
    spatial, parents = frames_of_3d_entities(path)

    def reaches(frame: str) -> bool:
        seen, todo = set(), [frame]
        while todo:
            f = todo.pop()
            if f == world:
                return True
            if f not in seen:
                seen.add(f)
                todo.extend(parents.get(f, ()))
        return False

    return {e: fs for e, fs in spatial.items() if not all(reaches(f) for f in fs)}


def blueprint_views(path) -> list[dict]:
    """The views of the blueprint stored in the file (class, origin, name, target frame)."""
    reader = RrdReader(str(path))
    views: dict[str, dict] = defaultdict(dict)
    panel: dict[str, str] = {}
    for entry in reader.blueprints():
        for chunk in reader.stream(store=entry).to_chunks():
            rb, e = chunk.to_record_batch(), chunk.entity_path
            for name in rb.schema.names:
                if name.startswith(("ViewBlueprint:", "SpatialInformation:", "TimePanelBlueprint:")):
                    value = _values(rb, name)
                    view = e.removesuffix("/SpatialInformation")
                    if name == "TimePanelBlueprint:timeline":
                        panel["timeline"] = value[-1]
                    elif name.startswith(("ViewBlueprint:", "SpatialInformation:")) and value:
                        views[view][name.split(":", 1)[1]] = value[-1]
    return [v | {"time_panel_timeline": panel.get("timeline")} for v in views.values() if "class_identifier" in v]


# ----------------------------------------------------------------------------- frames and blueprint

def test_every_3d_entity_has_a_transform_path_to_the_world(m1_rrd):
    spatial, _ = frames_of_3d_entities(m1_rrd)
    robot = [e for e in spatial if e.startswith("/world/robot/panda/visual_geometries/")]
    assert len(robot) >= 10  # the Panda's links are there, in their URDF frames …
    assert {f for e in robot for f in spatial[e]} >= {"panda_link0", "panda_hand"}
    for e in ("/world/object/housing", "/world/estimate/flange", "/world/target/acceptance", "/world/grasp"):
        assert e in spatial, e
    assert unreachable_from_world(m1_rrd) == {}  # … and every one of them resolves to the world


def test_the_checker_fails_without_the_robot_base_transform(m1_rrd, tmp_path):
    """The negative control: the same recording minus the static base transform (what
    replay wrote before issue 19) leaves the robot in a tree of its own."""
    cut = tmp_path / "no_base.rrd"
    RrdReader(str(m1_rrd)).stream().drop(content="/world/robot/base").write_rrd(cut, application_id="imrisk",
                                                                                 recording_id="m1")
    bad = unreachable_from_world(cut)
    assert bad and all(e.startswith("/world/robot/panda/") for e in bad)
    assert any("panda_link0" in fs for fs in bad.values())
    assert blueprint_views(cut) == []  # and no blueprint either


def test_a_blueprint_is_in_the_file(m1_rrd):
    views = blueprint_views(m1_rrd)
    _, paths = read(m1_rrd)
    by_origin = {v["space_origin"]: v for v in views}
    scene = by_origin["/world"]
    assert scene["class_identifier"] == "3D" and scene["target_frame"] == WORLD_FRAME
    assert views[0]["time_panel_timeline"] == "interaction"
    for origin in ("/metrics/p_success", "/metrics/sigma_mm", "/metrics/sigma_mrad"):
        assert by_origin[origin]["class_identifier"] == "TimeSeries"
    assert by_origin["/interaction/current"]["class_identifier"] == "TextDocument"
    for v in views:  # no view looks at a path the recording does not have
        assert any(p == v["space_origin"] or p.startswith(v["space_origin"] + "/") for p in paths), v
    # σ: all six axes in the two σ panels, translation in mm and rotation in mrad
    sigma = sorted(p for p in paths if p.startswith(("/metrics/sigma_mm/", "/metrics/sigma_mrad/")))
    assert sigma == ["/metrics/sigma_mm/x", "/metrics/sigma_mm/y", "/metrics/sigma_mm/z",
                     "/metrics/sigma_mrad/pitch", "/metrics/sigma_mrad/roll", "/metrics/sigma_mrad/yaw"]


def test_the_drawn_part_is_the_simulated_part():
    from imrisk.consumers.analysis.rerun_log import PART_SHAPES_M, part_shapes
    from imrisk.producers.task import FLANGE_PART

    want = part_shapes(FLANGE_PART)
    assert set(want) == set(PART_SHAPES_M)
    for k, v in want.items():
        np.testing.assert_allclose(PART_SHAPES_M[k], v, atol=1e-6, err_msg=k)


def test_sigma_is_in_mm_and_mrad(store, m1_rrd):
    from imrisk.consumers.analysis.report import open_store

    con = open_store(store)
    x_m, yaw_rad = (np.array(c) for c in zip(*con.execute(
        "SELECT sigma_x_m, sigma_yaw_rad FROM interactions WHERE mission_id = 'm1' ORDER BY interaction_id").fetchall()))
    rows, _ = read(m1_rrd)

    def scalars(entity):
        return np.concatenate([b.column("Scalars:scalars").to_pylist() for b in rows[entity]]).ravel()

    np.testing.assert_allclose(scalars("/metrics/sigma_mm/x"), x_m * 1e3)
    np.testing.assert_allclose(scalars("/metrics/sigma_mrad/yaw"), yaw_rad * 1e3)


# ----------------------------------------------------------------------------- entities and timelines

def test_rrd_has_robot_object_estimate_target(m1_rrd):
    rows, paths = read(m1_rrd)
    assert any(p.startswith("/world/robot/panda/visual_geometries/panda_link") for p in paths)
    for e in ("/world/robot/base", "/world/object", "/world/object/housing", "/world/estimate",
              "/world/estimate/flange", "/world/target", "/world/target/acceptance", "/world/verdict", "/world/grasp",
              "/world/place", "/log/interactions", "/metrics/p_success/gnb", "/metrics/p_success/calibrated",
              "/interaction/current"):
        assert e in paths, e
    # the true object moves once per recorded trajectory sample, on both timelines
    sim = timeline(rows["/world/object"], "sim_time")
    inter = timeline(rows["/world/object"], "interaction")
    assert len(sim) == N * SAMPLES
    assert np.all(np.bincount(inter)[1:] == SAMPLES)
    assert np.all(np.diff(sim[np.argsort(sim, kind="stable")]) > 0)  # one mission clock, no collisions
    for j in range(1, 8):
        assert len(timeline(rows[f"/world/robot/joints/panda_joint{j}"], "sim_time")) == N * SAMPLES
    # per-interaction data: one estimate / σ / outcome marker per interaction
    assert sorted(timeline(rows["/world/estimate"], "interaction")) == list(range(1, N + 1))
    assert len(timeline(rows["/metrics/sigma_mm/x"], "interaction")) == N
    n_markers = sum(len(timeline(rows[f"/metrics/p_success/outcome_{k}"], "interaction"))
                    for k in ("success", "failure") if rows.get(f"/metrics/p_success/outcome_{k}"))
    assert n_markers == N


def _last_per_interaction(batches, component):
    """interaction → the value logged last for it (what the `interaction` timeline shows)."""
    out = {}
    for b in batches:
        if component not in b.schema.names:
            continue
        for i, v in zip(b.column("interaction").cast(pa.int64()).to_pylist(), b.column(component).to_pylist()):
            out[i] = v
    return out


def test_ghost_goal_and_verdict_follow_the_outcome(store, m1_rrd):
    from imrisk.consumers.analysis.report import open_store
    from imrisk.consumers.analysis.rerun_log import GHOST_RGBA, GOAL_RGBA

    con = open_store(store)
    truth = dict(con.execute("SELECT interaction_id, success FROM interactions WHERE mission_id = 'm1'").fetchall())
    modes = dict(con.execute("SELECT interaction_id, failure_mode FROM interactions WHERE mission_id = 'm1'").fetchall())
    assert set(truth.values()) == {True, False}  # both outcomes occur in this mission
    rows, _ = read(m1_rrd)

    def rgba(u32):
        return tuple(int(u32) >> s & 0xFF for s in (24, 16, 8, 0))

    ghost = _last_per_interaction(rows["/world/estimate/housing"], "Cylinders3D:colors")
    goal = _last_per_interaction(rows["/world/target/flange"], "Boxes3D:colors")
    verdict = _last_per_interaction(rows["/world/verdict"], "Points3D:labels")
    for i, ok in truth.items():
        assert rgba(ghost[i][0]) == GHOST_RGBA[ok] and rgba(goal[i][0]) == GOAL_RGBA[ok]
        label = verdict[i][0]
        assert label.startswith("SUCCESS") if ok else label.startswith("FAILURE: " + modes[i].replace("_", " "))
    doc = _last_per_interaction(rows["/interaction/current"], "TextDocument:text")
    i_fail = next(i for i, ok in truth.items() if not ok)
    text = doc[i_fail][0]
    for needle in ("σ translation", "mm", "mrad", "P(failure)", "recommendation", modes[i_fail], "f_a distance"):
        assert needle in text, needle


def _custom_interactions(store, select: str):
    """A store connection whose `interactions` view is replaced by `select` over the original."""
    from imrisk.consumers.analysis.report import open_store

    con = open_store(store)
    con.execute(f"CREATE TABLE interactions_original AS SELECT {select} FROM interactions")
    con.execute("CREATE OR REPLACE VIEW interactions AS SELECT * FROM interactions_original")
    return con


def test_whatever_probability_columns_the_prediction_has(store, tmp_path):
    con = _custom_interactions(store, "*, p_success * 0.9 AS p_success_extra, p_success AS p_success_expert_a")
    record_mission(store, "m1", tmp_path / "more.rrd", con=con)
    rows, paths = read(tmp_path / "more.rrd")
    assert {"/metrics/p_success/gnb", "/metrics/p_success/calibrated", "/metrics/p_success/published",
            "/metrics/p_success/extra", "/metrics/p_success/expert_a"} <= paths
    con = _custom_interactions(store, "* EXCLUDE (p_success, p_success_calibrated, p_success_gnb, p_success_gnb_log, "
                                      "p_success_lr, p_success_lr_log, p_success_base)")
    st = record_mission(store, "m1", tmp_path / "none.rrd", con=con)  # no probability at all: still a recording
    rows, paths = read(tmp_path / "none.rrd")
    assert st.interactions == N and not any(p.startswith("/metrics/p_success/gnb") for p in paths)
    assert len(timeline(rows["/world/estimate"], "interaction")) == N


def test_one_interaction_only(store, tmp_path):
    st = record_mission(store, "m1", tmp_path / "i3.rrd", interaction=3)
    assert st.interactions == 1 and st.samples == SAMPLES
    rows, _ = read(tmp_path / "i3.rrd")
    assert set(timeline(rows["/world/object"], "interaction")) == {3}
    sim_ns = timeline(rows["/world/object"], "sim_time")
    assert len(sim_ns) == SAMPLES and sim_ns[0] == 0  # one interaction: sim_time is t_s
    assert unreachable_from_world(tmp_path / "i3.rrd") == {} and blueprint_views(tmp_path / "i3.rrd")


def test_live_logger_writes_the_same_entities_and_blueprint(tmp_path):
    ev = mission_events("m-live", 4, 1, trajectories=True, samples_per_interaction=10)
    rec = open_recording(f"save:{tmp_path / 'live.rrd'}")
    lg = RerunLogger(rec)
    lg.log_scene()
    for i in range(4):
        lg.log_detection(ev["detection"][i])
        lg.log_prediction(ev["prediction"][i])
        lg.log_trajectory(ev["trajectory"][i])
        lg.log_outcome(ev["outcome"][i])
    lg.flush()
    rec.disconnect()
    rows, paths = read(tmp_path / "live.rrd")
    assert {"/world/object", "/world/estimate", "/world/target", "/world/verdict", "/interaction/current",
            "/metrics/p_success/gnb"} <= paths
    assert len(timeline(rows["/world/object"], "sim_time")) == 40
    assert sorted(timeline(rows["/log/interactions"], "interaction")) == [1, 2, 3, 4]  # the log on the timeline too
    # the goal has a pose from the first interaction's start on (no goal drawn at the origin)
    assert timeline(rows["/world/target"], "sim_time").min() == timeline(rows["/world/estimate"], "sim_time").min()
    assert sum(len(timeline(rows[p], "interaction")) for p in ("/metrics/p_success/outcome_success",
                                                                "/metrics/p_success/outcome_failure") if rows.get(p)) == 4
    assert unreachable_from_world(tmp_path / "live.rrd") == {}
    assert "/world" in {v["space_origin"] for v in blueprint_views(tmp_path / "live.rrd")}


def test_bad_input_names_the_value(store, tmp_path):
    with pytest.raises(StoreError) as e:
        record_mission(store, "m-none", tmp_path / "x.rrd")
    assert e.value.field == "mission" and e.value.value == "m-none"
    with pytest.raises(StoreError) as e:
        record_mission(store, "m1", tmp_path / "x.rrd", interaction=999)
    assert e.value.field == "interaction" and e.value.value == 999
    with pytest.raises(StoreError) as e:
        record_mission(tmp_path / "missing", "m1", tmp_path / "x.rrd")
    assert e.value.field == "store"
    (tmp_path / "empty").mkdir()
    with pytest.raises(StoreError) as e:
        record_mission(tmp_path / "empty", "m1", tmp_path / "x.rrd")
    assert e.value.reason == "empty_store"
    with pytest.raises(ConfigError):
        open_recording("tape:x")


def test_cli_spawn_headless_says_so_and_writes_the_file(store, tmp_path, monkeypatch, capsys):
    from imrisk.ops import cmd_replay_rrd

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    p = argparse.ArgumentParser()
    cmd_replay_rrd.add_arguments(p)
    out = tmp_path / "cli.rrd"
    rc = cmd_replay_rrd.run(p.parse_args(["--store", str(store), "--mission", "m1", "--rrd", str(out), "--spawn",
                                          "--no-robot", "--interaction", "2"]))
    assert rc == 0 and out.stat().st_size > 0
    assert "no display" in capsys.readouterr().err


def test_cli_screenshots_without_a_vulkan_device_is_a_typed_error_and_keeps_the_file(store, tmp_path, monkeypatch):
    from imrisk.consumers.analysis import rerun_viewer
    from imrisk.ops import cmd_replay_rrd

    monkeypatch.setattr(rerun_viewer, "vulkan_available", lambda: False)
    p = argparse.ArgumentParser()
    cmd_replay_rrd.add_arguments(p)
    out = tmp_path / "kept.rrd"
    with pytest.raises(rerun_viewer.ViewerUnavailable) as e:
        cmd_replay_rrd.run(p.parse_args(["--store", str(store), "--mission", "m1", "--rrd", str(out), "--no-robot",
                                         "--screenshots", str(tmp_path / "shots")]))
    assert e.value.reason == "no_vulkan" and e.value.field == "vulkan"
    assert out.stat().st_size > 0 and blueprint_views(out)  # the recording itself is written and whole


def test_live_logger_takes_real_operation_outcomes_without_simulation_poses(tmp_path):
    """A v2 Outcome from an operator has no poses or f_a distance: logged as success and text."""
    from dataclasses import replace
    ev = mission_events("m-real", 3, 1)
    rec = open_recording(f"save:{tmp_path / 'real.rrd'}")
    lg = RerunLogger(rec)
    for i in range(3):
        lg.log_detection(ev["detection"][i])
        lg.log_prediction(ev["prediction"][i])
        oc = ev["outcome"][i]
        lg.log_outcome(replace(oc, fa_distance_m=None, end_pose=None, desired_pose=None, true_start_pose=None,
                               sim_steps=None, reported_by="operator"))
    lg.flush()
    rec.disconnect()
    rows, paths = read(tmp_path / "real.rrd")
    assert sorted(timeline(rows["/log/interactions"], "interaction")) == [1, 2, 3]
    assert sum(len(timeline(rows[p], "interaction")) for p in ("/metrics/p_success/outcome_success",
                                                                "/metrics/p_success/outcome_failure") if rows.get(p)) == 3
    assert "/world/target" not in paths
