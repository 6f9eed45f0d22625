"""The .rrd read back with rerun's own reader: entities, timelines, one entry per sample."""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from imrisk.consumers.analysis.rerun_log import RerunLogger, open_recording, record_mission
from imrisk.producers.synthetic import mission_events, write_mission
from imrisk.schemas.errors import ConfigError, StoreError

N, SAMPLES = 12, 25


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    s = tmp_path_factory.mktemp("store")
    write_mission(s, "m1", N, 0, trajectories=True, samples_per_interaction=SAMPLES)
    return s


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


def test_rrd_has_robot_object_estimate_target(store, tmp_path):
    st = record_mission(store, "m1", tmp_path / "m1.rrd")
    assert st.interactions == N and st.samples == N * SAMPLES and st.bytes > 0
    rows, paths = read(tmp_path / "m1.rrd")
    assert any(p.startswith("/world/robot/panda/visual_geometries/panda_link") for p in paths)
    for e in ("/world/object", "/world/object/box", "/world/estimate", "/world/estimate/box", "/world/target",
              "/world/target/acceptance", "/world/grasp", "/world/place", "/log/interactions", "/metrics/p_success"):
        assert e in paths, e
    # the true object moves once per recorded trajectory sample, on both timelines
    sim = timeline(rows["/world/object"], "sim_time")
    inter = timeline(rows["/world/object"], "interaction")
    assert len(sim) == N * SAMPLES
    assert np.all(np.bincount(inter)[1:] == SAMPLES)
    assert np.all(np.diff(sim[np.argsort(sim, kind="stable")]) > 0)  # one mission clock, no collisions
    for j in range(1, 8):
        assert len(timeline(rows[f"/world/robot/joints/panda_joint{j}"], "sim_time")) == N * SAMPLES
    # per-interaction data: one estimate / σ / outcome per interaction
    assert sorted(timeline(rows["/world/estimate"], "interaction")) == list(range(1, N + 1))
    assert len(timeline(rows["/metrics/sigma/x_m"], "interaction")) == N
    assert len(timeline(rows["/metrics/outcome_success"], "interaction")) == N


def test_one_interaction_only(store, tmp_path):
    st = record_mission(store, "m1", tmp_path / "i3.rrd", interaction=3)
    assert st.interactions == 1 and st.samples == SAMPLES
    rows, _ = read(tmp_path / "i3.rrd")
    assert set(timeline(rows["/world/object"], "interaction")) == {3}
    sim_ns = timeline(rows["/world/object"], "sim_time")
    assert len(sim_ns) == SAMPLES and sim_ns[0] == 0  # one interaction: sim_time is t_s


def test_live_logger_writes_the_same_entities(tmp_path):
    ev = mission_events("m-live", 4, 1, trajectories=True, samples_per_interaction=10)
    rec = open_recording(f"save:{tmp_path / 'live.rrd'}")
    lg = RerunLogger(rec, robot=False)
    lg.log_scene()
    for i in range(4):
        lg.log_detection(ev["detection"][i])
        lg.log_prediction(ev["prediction"][i])
        lg.log_trajectory(ev["trajectory"][i])
        lg.log_outcome(ev["outcome"][i])
    lg.flush()
    rec.disconnect()
    rows, paths = read(tmp_path / "live.rrd")
    assert {"/world/object", "/world/estimate", "/world/target"} <= paths
    assert len(timeline(rows["/world/object"], "sim_time")) == 40
    assert len(timeline(rows["/metrics/outcome_success"], "interaction")) == 4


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
