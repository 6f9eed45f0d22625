"""README tells the truth: its commands exist, its SQL runs against a real store, and
`.ci/run` is exactly its second command."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from imrisk.producers.synthetic import write_mission
from imrisk.ops.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _bash_blocks() -> list[str]:
    return re.findall(r"```bash\n(.*?)```", README, re.S)


def test_readme_opens_with_the_two_commands_and_ci_runs_the_second():
    first = _bash_blocks()[0]
    cmds = [l for l in first.splitlines() if l.strip() and not l.startswith("#")]
    assert len(cmds) == 2
    assert "imrisk mission run" in cmds[0] and cmds[0].startswith("python3.11 -m venv .venv")
    assert cmds[1].endswith(".venv/bin/pytest")
    ci = (ROOT / ".ci" / "run").read_text()
    assert cmds[1] in ci


def test_every_imrisk_command_in_the_readme_parses():
    parser = build_parser()
    n = 0
    for block in _bash_blocks():
        for line in block.splitlines():
            for part in line.split("&&"):
                part = part.split("#")[0].strip().removesuffix(" &")  # `&`: run in the background
                if part.startswith(".venv/bin/imrisk "):
                    argv = shlex.split(part)[1:]
                    parser.parse_args(argv)  # raises SystemExit on an unknown flag
                    n += 1
    assert n >= 8


@pytest.mark.integration  # starts imrisk processes
def test_readme_sql_examples_run_against_a_store(tmp_path):
    store = tmp_path / "store"
    write_mission(store, "m-readme", n=300, seed=1)
    queries = [shlex.split(l)[4] for b in _bash_blocks() for l in b.splitlines() if " sql --store " in l]
    assert len(queries) == 3
    for q in queries:
        out = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "sql", "--store", str(store), q, "--format", "json"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
    band = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "sql", "--store", str(store), queries[0], "--format", "csv"],
                          capture_output=True, text=True, timeout=60).stdout
    assert "a <3cm" in band and "failure_rate" in band


@pytest.mark.slow
def test_the_separate_processes_block_runs_as_written_and_ctrl_c_loses_nothing(tmp_path):
    """`## As separate processes`, line by line, in a fresh directory; then Ctrl-C (SIGINT
    to the whole process group, as a terminal sends it) stops every component cleanly and
    the store holds each interaction's detection, outcome and prediction exactly once."""
    import os
    import signal
    import time

    from imrisk.storage import connect, query

    section = README.split("## As separate processes", 1)[1]
    block = re.findall(r"```bash\n(.*?)```", section, re.S)[0]
    lines = [l.split("  #")[0].strip() for l in block.splitlines() if l.strip()]
    assert [l.split()[1] for l in lines] == ["up", "mission", "status"]
    argv = [[sys.executable, "-m", "imrisk.ops.cli", *shlex.split(l)[1:]] for l in lines]
    up = subprocess.Popen(argv[0], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          start_new_session=True)
    try:
        assert "imrisk up:" in up.stdout.readline()
        mission = subprocess.run(argv[1], cwd=tmp_path, capture_output=True, text=True, timeout=600)
        assert mission.returncode == 0, mission.stderr[-2000:]
        assert "200 interactions" in mission.stdout
        time.sleep(2)
        status = subprocess.run(argv[2], cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert status.returncode == 0, status.stderr
        for component in ("router", "recorder", "predictor", "sim1", "sim2"):
            assert component in status.stdout, status.stdout
    finally:
        os.killpg(up.pid, signal.SIGINT)
        rc = up.wait(timeout=60)
    assert rc == 0
    time.sleep(0.5)
    alive = subprocess.run(["pgrep", "-g", str(up.pid)], capture_output=True, text=True).stdout.split()
    assert alive == [], "every component exited"
    con = connect(tmp_path / "store", dedupe=False)
    for view in ("detections", "outcomes", "predictions"):
        n, d = query(con, f"SELECT count(*) AS n, count(DISTINCT interaction_id) AS d FROM {view} "
                          "WHERE mission_id = 'm-ops'").to_pylist()[0].values()
        assert n == d == 200, view
