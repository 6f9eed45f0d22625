"""Floods cost the store and the mission almost nothing (issue #18, items 4 and 5), with
real processes: an embedded `imrisk mission run` (router, recorder and predictor in one
process, a pybullet worker beside it) and a flooding client.

- 800 payloads of 1 MiB of junk on the mission's detection keys: against the same
  mission without the flood the store grows by < 50 MB and the mission process's peak
  RSS by < 200 MiB (before bounded dead letters: 1.65 GB and 3.4 GB for 822 of them).
- 20,000 *valid* Detections under attacker sources with interaction ids above the
  mission's (before plans: 17,759 stored, the predictor held 17,836, the mission ended
  60 s late): none is stored or reaches the predictor's core, each is dead-lettered
  ``unannounced``, and the mission's store and predictions equal an undisturbed run's.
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
from imrisk.schemas.intake import MAX_HELD_UNANNOUNCED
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


def _mission(store, endpoint, mission, flood: bool, attack=None):
    proc = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--store", str(store),
                             "--interactions", str(N), "--workers", "1", "--seed", "3", "--mission-id", mission,
                             "--listen", endpoint, "--json", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, **EXTRA_ENV))
    stop = threading.Event()
    peak = _peak_rss_kib(proc, stop)
    sent = 0
    attacker, result = None, []
    if attack is not None:  # it keeps its session (and caches) until the mission process ends
        attacker = threading.Thread(target=lambda: result.append(attack(endpoint, mission, proc)), daemon=True)
        attacker.start()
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
    if attacker is not None:
        attacker.join(timeout=60)
        assert result, "the attacker failed"
        sent = result[0]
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


VALID_FLOOD = int(os.environ.get("IMRISK_VALID_FLOOD", "20000"))


def _valid_flood(endpoint, mission, proc) -> int:
    """Valid Detections on 4 attacker sources, ids above the mission's, published with
    imrisk's own publisher (so they are also in its cache for recovery to find)."""
    from dataclasses import replace

    from imrisk.schemas.testing import example_events
    det = example_events(mission)["detection"]
    bus = None
    for _ in range(60):
        try:
            bus = Bus.open(BusConfig(mode="client", connect=(endpoint,)), component="attacker")
            break
        except BusError:
            time.sleep(0.5)
    assert bus is not None, "the mission's router never came up"
    sent = 0
    with bus:
        pubs = [bus.publisher(mission, "detection", f"attack-{k}") for k in range(4)]
        batch = 100
        while sent < VALID_FLOOD and proc.poll() is None:
            k = (sent // batch) % 4
            pubs[k].put([replace(det, interaction_id=N + 1 + sent + j) for j in range(batch)][:VALID_FLOOD - sent])
            sent = min(VALID_FLOOD, sent + batch)
        assert proc.poll() is None, "the mission ended before the flood did: raise N"
        while proc.poll() is None:  # the mission's recovery may ask these caches until its end
            time.sleep(0.2)
    return sent


def _predictions(store):
    from imrisk.storage import connect, query
    return query(connect(store), "SELECT interaction_id, p_success, p_success_gnb, model_version, status "
                                 "FROM predictions ORDER BY interaction_id").to_pylist()


def test_a_flood_of_valid_unannounced_detections_is_dead_lettered_and_changes_nothing(tmp_path, endpoint):
    from imrisk.storage import connect, query
    ref, ref_peak, _ = _mission(tmp_path / "ref", endpoint, "m-calm", flood=False)
    got, peak, sent = _mission(tmp_path / "flood", endpoint, "m-calm", flood=False, attack=_valid_flood)
    print(f"valid flood of {sent}: store {_du(tmp_path / 'ref') / 1e6:.1f} -> {_du(tmp_path / 'flood') / 1e6:.1f} MB, "
          f"peak RSS {ref_peak / 1024:.0f} -> {peak / 1024:.0f} MiB, wall {ref['wall_s']} -> {got['wall_s']} s, "
          f"predictor idle after {ref['idle_wait_s']} -> {got['idle_wait_s']} s, "
          f"unannounced {got['unannounced']} (held at most {got['unannounced_held_peak']}), predictor {got['predictor']}")
    assert sent == VALID_FLOOD
    assert got["interactions"] == ref["interactions"] == N
    assert got["predictor_idle"] and ref["predictor_idle"]  # the end of the mission waited for nothing
    assert got["predictor"]["detections"] == N  # the core never saw one of them
    assert got["unannounced"] == {"recorder": sent, "predictor": sent}
    assert max(got["unannounced_held_peak"].values()) <= MAX_HELD_UNANNOUNCED  # the bounded queue
    con = connect(tmp_path / "flood")
    n = query(con, "SELECT count(*) AS d, count(DISTINCT interaction_id) AS i FROM detections").to_pylist()[0]
    assert n == {"d": N, "i": N}
    assert query(con, "SELECT count(*) AS n FROM interactions").to_pylist()[0]["n"] == N
    dl = query(con, "SELECT count(*) AS n FROM deadletters WHERE reason = 'unannounced'").to_pylist()[0]["n"]
    assert 1 <= dl <= sent
    alerts = query(con, "SELECT count(*) AS n FROM alerts WHERE alert_kind = 'unannounced'").to_pylist()[0]["n"]
    assert alerts >= 1
    assert _predictions(tmp_path / "flood") == _predictions(tmp_path / "ref")
    assert peak - ref_peak < 200 * 1024
    assert _du(tmp_path / "flood") - _du(tmp_path / "ref") < 50e6
