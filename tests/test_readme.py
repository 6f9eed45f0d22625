"""README tells the truth: its commands exist, its SQL runs against a real store, and
`.ci/run` is exactly its second command."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

from imrisk.consumers.synthetic import write_mission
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
                part = part.split("#")[0].strip()
                if part.startswith(".venv/bin/imrisk "):
                    argv = shlex.split(part)[1:]
                    parser.parse_args(argv)  # raises SystemExit on an unknown flag
                    n += 1
    assert n >= 8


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
