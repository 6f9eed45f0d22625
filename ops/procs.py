"""Child processes of a command or a benchmark: start the CLI, read /proc, stop them all.

One place for what ``mission run``, the benches and the tests do with the processes they
start, so that every stop is the same: SIGTERM to each live process first (they all
handle it), then wait, and SIGKILL only what has not exited within the timeout."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path

_TICK = os.sysconf("SC_CLK_TCK")


def spawn_cli(args: list[str], **popen) -> subprocess.Popen:
    """``python -m imrisk.ops.cli ARGS``; stdout is a text pipe and stderr is discarded
    unless ``popen`` says otherwise."""
    kw = {"stdout": subprocess.PIPE, "stderr": subprocess.DEVNULL, "text": True} | popen
    return subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", *args], **kw)


def stop_all(procs: Iterable[subprocess.Popen], timeout: float = 20.0) -> None:
    """SIGTERM every live process, then wait up to ``timeout`` each and SIGKILL the rest."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def rss_mib(pid: int) -> float | None:
    """Resident memory of ``pid`` in MiB (None once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        return None
    return None


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of ``pid`` so far (None once it is gone)."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / _TICK
    except (OSError, IndexError, ValueError):
        return None
