"""A flood of rejected 1 MiB payloads costs the store and the mission almost nothing
(issue #18, item 2), with real processes: an embedded `imrisk mission run` (router,
recorder and predictor in one process, a pybullet worker beside it) and a flooding
client putting 800 payloads of 1 MiB of junk on the mission's detection keys.

Measured against the same mission without the flood: the store grows by < 50 MB and the
mission process's peak RSS by < 200 MiB (before bounded dead letters: 1.65 GB and 3.4 GB
for 822 such payloads).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from imrisk.schemas import BusError
from imrisk.schemas.transport.bus import Bus, BusConfig

pytestmark = [pytest.mark.integration, pytest.mark.slow]

N = 40
FLOOD = 800
MIB = 1024 * 1024
EXTRA_ENV = json.loads(os.environ.get('FLOOD_ENV', '{}'))


def _du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def _peak_rss_kib(proc, stop) -> list[int]:
    out = [0]

    def poll():
        while not stop.is_set() and proc.poll() is None:
            try:
                for line in open(f"/proc/{proc.pid}/status"):
                    if line.startswith("VmHWM:"):
                        out[0] = max(out[0], int(line.split()[1]))
            except OSError:
                break
            time.sleep(0.1)
    threading.Thread(target=poll, daemon=True).start()
    return out


def _mission(store, endpoint, mission, flood: bool):
    proc = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--store", str(store),
                             "--interactions", str(N), "--workers", "1", "--seed", "3", "--mission-id", mission,
                             "--listen", endpoint, "--json", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, **EXTRA_ENV))
    stop = threading.Event()
    peak = _peak_rss_kib(proc, stop)
    sent = 0
    if flood:
        junk = [bytes([i]) * MIB for i in range(4)]
        bus = None
        for _ in range(60):  # the mission's router comes up
            try:
                bus = Bus.open(BusConfig(mode="client", connect=(endpoint,)), component="flood")
                break
            except BusError:
                time.sleep(0.5)
        assert bus is not None, "the mission's router never came up"
        time.sleep(2.0)  # recorder and predictor subscribed
        with bus:
            pubs = [bus.session.declare_publisher(f"imrisk/{mission}/detection/flood-{k}") for k in range(4)]
            end = time.monotonic() + 20
            while sent < FLOOD and time.monotonic() < end and proc.poll() is None:
                pubs[sent % 4].put(junk[sent % 4])
                sent += 1
            for p in pubs:
                p.undeclare()
    out, err = proc.communicate(timeout=600)
    stop.set()
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1]), peak[0], sent


def test_a_1_mib_junk_flood_grows_the_store_by_under_50_mb_and_the_mission_by_under_200_mib(tmp_path, endpoint):
    ref, ref_peak, _ = _mission(tmp_path / "ref", endpoint, "m-calm", flood=False)
    got, peak, sent = _mission(tmp_path / "flood", endpoint, "m-flood", flood=True)
    ref_bytes, bytes_ = _du(tmp_path / "ref"), _du(tmp_path / "flood")
    print(f"flood of {sent} x 1 MiB: store {ref_bytes / 1e6:.1f} -> {bytes_ / 1e6:.1f} MB, "
          f"peak RSS {ref_peak / 1024:.0f} -> {peak / 1024:.0f} MiB")
    assert sent >= FLOOD // 2  # the flood really happened while the mission ran
    assert got["interactions"] == ref["interactions"] == N
    assert bytes_ - ref_bytes < 50e6
    assert peak - ref_peak < 200 * 1024
    from imrisk.storage import connect, query
    dl = query(connect(tmp_path / "flood"), "SELECT count(*) AS n, max(octet_length(payload)) AS longest, "
                                            "min(payload_bytes) AS size FROM deadletters").to_pylist()[0]
    assert dl["n"] >= 1 and dl["longest"] <= 256 and dl["size"] == MIB
