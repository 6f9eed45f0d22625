"""Every CLI failure is one typed line and exit 2, never a traceback (issue #13): each
command that takes a store, given a store path that is a file, a path under a file, a
directory it may not use, and (where it takes one) a mission the store does not have."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace

import pytest

from imrisk.ops.cli import main as cli
from imrisk.schemas.testing import example_events, loopback_endpoint
from imrisk.storage import McapLog, SegmentWriter
from imrisk.storage.layout import recording_path


def _store(root):
    ex = example_events()
    w = SegmentWriter(root)
    for i in range(1, 4):
        env = dict(mission_id="m-a", interaction_id=i, seq=i)
        for kind, src in (("detection", "cam-1"), ("prediction", "gnb-1"), ("outcome", "sim-1")):
            w.add(replace(ex[kind], **env, source=src))
    w.flush()
    log = McapLog(recording_path(root, "m-a"), mission_id="m-a")
    log.write("imrisk/m-a/detection/cam-1", b"x", 1)
    log.close()
    return root


def _bag(tmp_path):
    from test_ros_ingest import write_bag
    path = tmp_path / "bag.mcap"
    write_bag(path, 3)
    return path


# command -> argv with {S} (the store), {T} (a scratch dir), {M} (the mission), {EP}, {BAG}
COMMANDS = {
    "mission": ["mission", "run", "--store", "{S}", "--interactions", "1", "--workers", "0", "--listen", "{EP}",
                "--no-progress"],
    "recorder": ["recorder", "--store", "{S}", "--connect", "{EP}"],
    "up": ["up", "--store", "{S}", "--listen", "{EP}", "--workers", "0"],
    "report": ["report", "--store", "{S}", "--mission", "{M}", "--out", "{T}/report", "--no-figures"],
    "sql": ["sql", "--store", "{S}", "SELECT 1"],
    "compact": ["compact", "--store", "{S}", "--mission", "{M}"],
    "check": ["check", "--store", "{S}"],
    "replay-rrd": ["replay", "--store", "{S}", "--mission", "{M}", "--rrd", "{T}/x.rrd"],
    "replay-bus": ["replay", "--store", "{S}", "--mission", "{M}", "--to-bus", "--connect", "{EP}", "--wait-s", "0"],
    "ros-export": ["ros-export", "--store", "{S}", "--mission", "{M}", "--out", "{T}/x.mcap"],
    "ingest": ["ingest", "--bag", "{BAG}", "--topic", "/object_pose", "--mission", "{M}", "--store", "{S}"],
}
TAKES_MISSION = {"report", "compact", "replay-rrd", "replay-bus", "ros-export"}


def _argv(name, tmp_path, store, mission="m-a"):
    subs = {"{S}": str(store), "{T}": str(tmp_path), "{M}": mission, "{EP}": loopback_endpoint(),
            "{BAG}": str(_bag(tmp_path)) if name == "ingest" else ""}
    out = []
    for a in COMMANDS[name]:
        for k, v in subs.items():
            a = a.replace(k, v)
        out.append(a)
    return out


def _one_typed_line(capsys, code, command):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if " WARNING " not in ln]  # a logged warning is not the failure
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith(f"imrisk {command}: [") and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_a_store_path_that_is_a_file(tmp_path, capsys, name):
    f = tmp_path / "store"
    f.write_text("a file")
    argv = _argv(name, tmp_path, f)
    line = _one_typed_line(capsys, cli(argv), argv[0])
    assert "[not_a_directory]" in line and str(f) in line
    assert f.read_text() == "a file"


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_a_store_path_under_a_file(tmp_path, capsys, name):
    """Permission bits do not stop root (the tests run as root), so "a directory this
    process cannot use" is a path under a regular file: ENOTDIR stops root too."""
    f = tmp_path / "file"
    f.write_text("a file")
    argv = _argv(name, tmp_path, f / "store")
    line = _one_typed_line(capsys, cli(argv), argv[0])
    assert "[not_a_directory]" in line and str(f / "store") in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores permission bits; see test_a_store_path_under_a_file")
@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_a_store_directory_without_rights(tmp_path, capsys, name):
    d = _store(tmp_path / "store")
    d.chmod(0)
    try:
        argv = _argv(name, tmp_path, d)
        line = _one_typed_line(capsys, cli(argv), argv[0])
        assert "[no_access]" in line
    finally:
        d.chmod(0o755)


@pytest.mark.parametrize("name", sorted(TAKES_MISSION))
def test_a_mission_the_store_does_not_have(tmp_path, capsys, name):
    store = _store(tmp_path / "store")
    argv = _argv(name, tmp_path, store, mission="m-zz")
    line = _one_typed_line(capsys, cli(argv), argv[0])
    assert "m-zz" in line


@pytest.mark.integration  # starts imrisk processes
def test_mission_run_into_a_file_is_not_a_raw_file_exists_error(tmp_path):
    f = tmp_path / "store"
    f.write_text("a file")
    r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--store", str(f), "--interactions",
                        "1", "--workers", "0", "--listen", loopback_endpoint()], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "[not_a_directory]" in r.stderr and "FileExistsError" not in r.stderr


@pytest.mark.parametrize("rows", ["0", "x", "", "1,-64"])
def test_bench_store_rows_must_be_positive_integers(rows, capsys):
    from imrisk.ops.bench.bench_store import main as bench_store
    with pytest.raises(SystemExit) as exc:
        bench_store(["--rows", rows])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--rows" in err and repr(rows) in err  # names the flag and the value


@pytest.mark.parametrize("bench, args, flag, value", [
    ("memory", ["--n", "3"], "--n", "3"), ("memory", ["--scale", "0"], "--scale", "0.0"),
    ("memory", ["--scale", "2"], "--scale", "2.0"),
    ("farm", ["--rows", "0"], "--rows", "0"), ("farm", ["--loaders", "0"], "--loaders", "0"),
    ("farm", ["--workers", "10,0"], "--workers", "10,0"), ("farm", ["--workers", "ten"], "--workers", "ten"),
    ("soak", ["--rows", "0"], "--rows", "0"), ("soak", ["--start", "0"], "--start", "0.0"),
    ("soak", ["--start", "4000", "--max-rate", "2000"], "--start", "4000.0"),
    ("metrics", ["--sizes", "100000,x"], "--sizes", "100000,x"), ("metrics", ["--sizes", "500"], "--sizes", "500"),
    ("predictor", ["--rows", "0"], "--rows", "0"), ("predictor", ["--n", "0"], "--n", "0"),
    ("predictor", ["--repeat", "0"], "--repeat", "0"),
    ("instructions", ["--n", "0"], "--n", "0"), ("instructions", ["--rows", "0"], "--rows", "0")])
def test_benchmarks_refuse_sizes_they_cannot_run_by_flag_and_value(bench, args, flag, value, capsys):
    import importlib
    main = importlib.import_module(f"imrisk.ops.bench.bench_{bench}").main
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"{flag}={value}" in err  # names the flag and the value, before any session or process starts


def test_bench_args_go_to_the_one_benchmark_named(capsys):
    # two names, or flags that cannot be split: one typed line naming --args
    for argv, value in ((["bench", "codec", "farm", "--args", "--rows 2"], "'--rows 2'"),
                        (["bench", "codec", "--args", "--rows '2"], "\"--rows '2\"")):
        assert cli(argv) == 2
        err = capsys.readouterr().err
        assert "--args" in err and value in err and "Traceback" not in err
    # the flags reach the benchmark's own parser (it refuses --rows 1 before any work)
    r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "bench", "codec", "--args", "--rows 1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "--rows=1" in r.stderr, r.stderr
