"""Crash safety of the recorder: SIGKILL it mid-write again and again, as real processes.

The guarantee tested is exactly the one the recorder states:

1. every event any incarnation acknowledged as stored (a ``stored`` line, printed only
   after the segment's rename and directory fsync) is in the store, exactly once;
2. nothing is ever stored twice, across any number of kills and restarts, even when the
   publisher re-sends its whole history to a fresh recorder;
3. after each kill, DuckDB reads the store without error, and a restarted recorder
   leaves no ``.tmp`` file behind;
4. events sent while no recorder was up, or lost in a killed recorder's buffer, are
   fetched from the publisher's cache by the next incarnation (`schemas.recovery`): at
   the end the store holds every event ever sent exactly once, with no re-send;
5. a full re-send of everything by the publisher afterwards changes nothing;
6. the recorder compacts all the while (a pass every 0.2 s, merged-away segments kept
   0.3 s), so kills land mid-compaction too: then the only rows stored twice are those
   of small segments a merged segment covers (read once through the views, removed by
   the next start), and at the end each event is in exactly one segment.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from imrisk.schemas.testing import wait_until
from imrisk.storage import connect, list_segments, query, read_mission
from imrisk.storage.layout import split_covered

pytestmark = pytest.mark.integration  # real zenoh sessions or processes

MISSION = "m-crash"
KILLS = int(os.environ.get("IMRISK_CRASH_KILLS", "15"))

PUBLISHER = textwrap.dedent("""
    import sys, threading, time
    from dataclasses import replace
    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.schemas.testing import example_events
    bus = Bus.open(BusConfig(listen=(sys.argv[1],)), component="pub")
    ex = example_events(sys.argv[2])
    pubs = {k: bus.publisher(sys.argv[2], k, "pub-1") for k in ("detection", "outcome")}
    stop = threading.Event()
    sent = {"n": 0}
    def send(i):
        for k, p in pubs.items():
            p.put(replace(ex[k], interaction_id=i))
    def loop():
        while not stop.is_set():
            sent["n"] += 1
            send(sent["n"])
            time.sleep(0.004)
    t = threading.Thread(target=loop); t.start()
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "stop":
            stop.set(); t.join(); print("sent", sent["n"], flush=True)
        elif cmd == "resend":
            for p in pubs.values():
                p.next_seq = 1
            for i in range(1, sent["n"] + 1):
                send(i)
            print("resent", flush=True)
        elif cmd == "quit":
            break
    bus.close()
""")


def _recorder(store: Path, endpoint: str, out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "imrisk.ops.cli", "recorder", "--store", str(store), "--connect", endpoint,
         "--flush-events", "17", "--flush-ms", "40", "--mcap-chunk-kib", "8", "--print-acks",
         "--compact-every-s", "0.2", "--compact-min-files", "3", "--compact-grace-s", "0.3"],
        stdout=open(out, "w"), stderr=subprocess.DEVNULL)


def _lines(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:  # the line a kill cut short
            pass
    return out


def _wait_ready(out: Path, timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if any(x.get("event") == "ready" for x in _lines(out)):
            return True
        time.sleep(0.02)
    return False


def _stored_rows(store: Path, dedupe: bool = False) -> dict[str, list[int]]:
    """seqs per kind as rows (by default raw, dedupe off, so a duplicate would show)."""
    con = connect(store, dedupe=dedupe)
    return {kind: [r["seq"] for r in query(con, f"SELECT seq FROM {view} WHERE source = 'pub-1' ORDER BY seq").to_pylist()]
            for kind, view in (("detection", "detections"), ("outcome", "outcomes"))}


def _acked(outs: list[Path]) -> dict[str, set[int]]:
    acked: dict[str, set[int]] = {"detection": set(), "outcome": set()}
    for out in outs:
        for x in _lines(out):
            if x.get("event") == "stored" and x["source"] == "pub-1":
                acked[x["kind"]].update(range(x["first_seq"], x["last_seq"] + 1))
    return acked


def _covered_rows(store: Path) -> tuple[dict[str, int], int]:
    """Rows per kind of pub-1's segments that a merged segment covers (a pass cut by the
    kill), and how many such segments; partial overlaps would be a bug."""
    cover = split_covered(list_segments(store, mission_id=MISSION))
    assert cover.overlapping == []
    rows = {"detection": 0, "outcome": 0}
    for seg, _ in cover.covered:
        if seg.source == "pub-1":
            rows[seg.kind] += seg.rows
    return rows, len(cover.covered)


@pytest.mark.slow
def test_sigkill_mid_write_never_loses_an_acknowledged_event_nor_stores_one_twice(tmp_path, endpoint):
    rng = random.Random(20261213)
    store = tmp_path / "store"
    store.mkdir()  # a recorder killed before it made the store must not make the first read fail
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, endpoint, MISSION], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True)
    outs: list[Path] = []
    try:
        ready = tmp_left = mid_compaction = 0
        for i in range(KILLS):
            out = tmp_path / f"rec-{i}.jsonl"
            outs.append(out)
            rec = _recorder(store, endpoint, out)
            if _wait_ready(out):
                ready += 1
            time.sleep(rng.uniform(0.2, 1.0))  # a random point in the write stream
            rec.send_signal(signal.SIGKILL)
            rec.wait(timeout=10)
            tmp_left += bool(list(store.rglob("*.tmp")))
            # the store is readable after every kill, and holds each acked event once:
            # raw rows repeat only where a merged segment covers small ones not yet removed
            rows, seen = _stored_rows(store), _stored_rows(store, dedupe=True)
            covered, n_covered = _covered_rows(store)
            mid_compaction += n_covered > 0
            acked = _acked(outs)
            for kind in rows:
                assert len(seen[kind]) == len(set(seen[kind])), f"{kind} twice in the view after kill {i}"
                assert len(rows[kind]) - len(set(rows[kind])) == covered[kind], f"duplicate {kind} after kill {i}"
                assert acked[kind] <= set(seen[kind]), f"acked {kind} missing after kill {i}"
        assert ready >= KILLS - 1  # (a kill may land before "ready" only if startup is slow)
        acked_before_final = _acked(outs)
        assert sum(len(v) for v in acked_before_final.values()) > 0

        pub.stdin.write("stop\n"); pub.stdin.flush()
        n_sent = int(pub.stdout.readline().split()[1])

        out = tmp_path / "rec-final.jsonl"
        outs.append(out)
        rec = _recorder(store, endpoint, out)
        assert _wait_ready(out)
        assert not list(store.rglob("*.tmp")), "a restarted recorder leaves no temp file"

        def complete():
            rows = _stored_rows(store, dedupe=True)  # raw rows would count a covered segment's twice
            return all(len(v) >= n_sent for v in rows.values())
        # no re-send: what the kills lost comes back from the publisher's cache
        assert wait_until(complete, 60), "recovery fills the store from the publisher's cache"
        recovered = _stored_rows(store, dedupe=True)
        pub.stdin.write("resend\n"); pub.stdin.flush()
        assert pub.stdout.readline().strip() == "resent"
        time.sleep(1.5)
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(timeout=30) == 0, "SIGTERM is a clean shutdown"
        closed = [x for x in _lines(out) if x.get("event") == "closed"]
        assert closed and closed[0]["pending"] == 0
    finally:
        try:
            pub.stdin.write("quit\n"); pub.stdin.flush()
        except (BrokenPipeError, ValueError):
            pass
        pub.wait(timeout=20)

    rows = _stored_rows(store)
    acked = _acked(outs)
    for kind, seqs in rows.items():
        assert recovered[kind] == list(range(1, n_sent + 1)), f"{kind}: every event exactly once, recovered"
        assert seqs == list(range(1, n_sent + 1)), f"{kind}: every event exactly once after the re-send"
        assert acked[kind] <= set(seqs)
    assert acked_before_final["detection"] < set(rows["detection"])  # the kills did lose unacked work, recovered
    assert not list(store.rglob("*.tmp"))
    assert _covered_rows(store)[1] == 0, "each event in exactly one segment at the end"
    n_segments = len(list_segments(store, mission_id=MISSION))
    # the MCAP parts of killed incarnations salvage up to their cut; none raises
    damaged = []
    msgs = sum(1 for _ in read_mission(store, MISSION, on_damage=damaged.append))
    assert msgs >= 2 * n_sent
    assert all(e.reason in ("truncated", "corrupt_recording") for e in damaged)
    print(f"kills={KILLS} sent={n_sent} acked_before_final={sum(map(len, acked_before_final.values()))} "
          f"mcap_messages={msgs} damaged_parts={len(damaged)} kills_leaving_tmp={tmp_left} "
          f"kills_mid_compaction={mid_compaction} final_segments={n_segments}")
