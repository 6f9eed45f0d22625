"""Compaction (issue #5): small segments are compacted into larger ones without ever
leaving a reader without data.

The load test runs a recorder with background compaction passes every 0.25 s while a
publisher streams events at it; a DuckDB reader (through `catalog.query`, as `imrisk sql`
does) and a history client read the store the whole time. Each must always see at least
what it saw before, never an event twice (after the views' dedupe), never an error; at
the end every event identity is in exactly one segment. The other tests pin the pieces:
a crash between "merged written" and "small ones removed", two compactors at once, the
history reading only covering segments, and `imrisk compact`.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from dataclasses import replace

import pytest

from imrisk.consumers.services.recorder import Recorder
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.testing import example_events, wait_until
from imrisk.schemas.transport.history import fetch_history
from imrisk.storage import CompactionPolicy, SegmentWriter, compact_store, connect, list_segments, query
from imrisk.storage.history import stored_events_tables
from imrisk.storage.layout import split_covered

MISSION = "m-compact"
SOURCES = ("cam-1", "cam-2")


class Crash(Exception):
    pass


def _dets(seqs, source="cam-1", mission=MISSION):
    d = example_events(mission)["detection"]
    return [replace(d, source=source, seq=s, interaction_id=s) for s in seqs]


def _small_store(path, n_segments=12, rows=5, sources=("cam-1",)):
    w = SegmentWriter(path, flush_events=rows)
    for src in sources:
        for i in range(0, n_segments * rows, rows):
            for e in _dets(range(i + 1, i + rows + 1), source=src):
                w.add(e)
            w.flush()
    return n_segments * rows


def _each_identity_in_one_segment(store) -> dict[str, int]:
    """Per stream: segments disjoint, contiguous from seq 1; returns the highest seq."""
    refs = list_segments(store)
    cover = split_covered(refs)
    assert cover.covered == [] and cover.overlapping == [], "no segment holds a seq another one holds"
    last: dict[str, int] = {}
    for r in refs:  # sorted by stream, then first_seq
        assert r.first_seq == last.get(r.stream, 0) + 1, f"hole or overlap before {r.path.name}"
        last[r.stream] = r.last_seq
    return last


def test_compaction_while_recording_under_load_never_leaves_a_reader_without_data(tmp_path, endpoint):
    """Event-based, never timed: the load goes on (in batches of 4 events per stream)
    until the readers have read at least 20 / 10 times, seen a merged segment beside its
    small ones, and compaction merged 5 times while recording — however slow the machine
    — bounded by MAX_PER_SOURCE events per stream."""
    store = tmp_path / "store"
    min_per_source, max_per_source = 800, 20_000
    policy = CompactionPolicy(every_s=0.25, min_files=4, max_rows=300, grace_s=0.15)
    reads = {"sql": 0, "sql_overlap": 0, "history": 0, "peak_segments": 0}
    errors: list[str] = []
    stop = threading.Event()

    def sql_reader():
        con, raw = connect(store), connect(store, dedupe=False)
        before: dict[tuple[str, str], int] = {}
        while not stop.is_set():
            try:
                for view in ("detections", "outcomes"):
                    rows = query(con, f"SELECT source, count(*) AS n, count(DISTINCT seq) AS d, max(seq) AS m "
                                      f"FROM {view} GROUP BY source").to_pylist()
                    for r in rows:
                        k = (view, r["source"])
                        if r["n"] != r["d"]:
                            errors.append(f"{k}: {r['n']} rows for {r['d']} events")
                        if r["n"] < before.get(k, 0):
                            errors.append(f"{k}: saw {before[k]} events, then {r['n']}")
                        before[k] = r["n"]
                n_raw = query(raw, "SELECT count(*) AS n FROM detections").to_pylist()[0]["n"]
                n = query(con, "SELECT count(*) AS n FROM detections").to_pylist()[0]["n"]
                reads["sql_overlap"] += n_raw > n  # a merged segment beside its small ones, read once
                reads["sql"] += 1
                reads["peak_segments"] = max(reads["peak_segments"], len(list_segments(store)))
            except Exception as exc:  # noqa: BLE001 — every failure is a finding
                errors.append(f"sql: {exc}")
            time.sleep(0.01)

    def history_reader(bus):
        before = 0
        while not stop.is_set():
            try:
                seqs = [e.seq for e in fetch_history(bus, MISSION, "detection", source="cam-1", timeout_s=5)]
                if seqs != list(range(1, len(seqs) + 1)):
                    errors.append(f"history: not each of 1..{len(seqs)} once")
                if len(seqs) < before:
                    errors.append(f"history: saw {before} events, then {len(seqs)}")
                before = len(seqs)
                reads["history"] += 1
            except Exception as exc:  # noqa: BLE001
                errors.append(f"history: {exc}")
            time.sleep(0.05)

    t0 = time.monotonic()
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="recorder") as a, \
            Bus.open(BusConfig(mode="client", connect=(endpoint,)), component="pub") as b, \
            Bus.open(BusConfig(mode="client", connect=(endpoint,)), component="reader") as c:
        rec = Recorder(a, store, flush_events=10, flush_ms=20, compaction=policy).start()
        try:
            time.sleep(0.5)
            ex = example_events(MISSION)
            pubs = {(k, s): b.publisher(MISSION, k, s) for k in ("detection", "outcome") for s in SOURCES}
            pubs[("detection", "cam-1")].put(ex["detection"])  # so both readers have something from the start
            assert wait_until(lambda: list_segments(store), 10)
            readers = [threading.Thread(target=sql_reader), threading.Thread(target=history_reader, args=(c,))]
            for t in readers:
                t.start()
            def enough() -> bool:
                return (reads["sql"] >= 20 and reads["history"] >= 10 and reads["sql_overlap"] >= 1
                        and rec.stats().get("compaction.merged", 0) >= 5)

            per_source = 0
            while per_source < min_per_source or (not enough() and per_source < max_per_source):
                i = per_source + 1  # 4 events per message, each stream
                for (k, s), p in pubs.items():
                    first = 2 if (k, s) == ("detection", "cam-1") and i == 1 else i
                    off = SOURCES.index(s) * max_per_source  # one detection per interaction (others: conflicts)
                    p.put([replace(ex[k], interaction_id=off + j) for j in range(first, i + 4)])
                per_source += 4
                time.sleep(0.008)
            assert wait_until(lambda: rec.stats().get("stored", 0) == 4 * per_source, 60), rec.stats()
            passes = rec.stats().get("compaction.passes", 0)  # two more passes over the finished stream
            assert wait_until(lambda: rec.stats().get("compaction.passes", 0) >= passes + 2, 60), rec.stats()
            stop.set()
            for t in readers:
                t.join(timeout=30)
            during = rec.stats()
        finally:
            stop.set()
            rec.close()  # the last pass merges every run of two or more
    stats = rec.stats()
    wall = time.monotonic() - t0

    assert errors == [], errors[:5]
    assert reads["sql"] >= 20 and reads["history"] >= 10, (reads, per_source)
    assert reads["sql_overlap"] >= 1, "the readers ran while merged and small segments were both there"
    assert during.get("compaction.merged", 0) >= 5, "compaction ran while recording, not only at close"
    last = _each_identity_in_one_segment(store)
    assert last == {f"{MISSION}/{k}/{s}": per_source for k in ("detection", "outcome") for s in SOURCES}
    raw = query(connect(store, dedupe=False),
                "SELECT count(*) AS n, count(DISTINCT (source, seq)) AS d FROM outcomes").to_pylist()[0]
    assert raw == {"n": 2 * per_source, "d": 2 * per_source}
    segs = list_segments(store)
    final = len(segs)
    for a, b in zip(segs, segs[1:]):  # the close pass left no two neighbours it could merge
        assert a.stream != b.stream or a.rows + b.rows > policy.max_rows, (a.path.name, b.path.name)
    print(f"events={4 * per_source} (per source {per_source}) segments_written={stats['segments']} peak_on_disk={reads['peak_segments']} "
          f"final={final} passes={stats['compaction.passes']} merged={stats['compaction.merged']} "
          f"(while recording {during.get('compaction.merged', 0)}) "
          f"removed={stats['compaction.removed']} rows_rewritten={stats['compaction.rows_rewritten']} "
          f"sql_reads={reads['sql']} (overlapping {reads['sql_overlap']}) history_reads={reads['history']} "
          f"wall_s={wall:.1f}")


def test_a_crash_between_merge_and_removal_is_read_once_and_repaired_by_the_next_recorder(tmp_path, endpoint):
    store = tmp_path / "store"
    n = _small_store(store, n_segments=12, rows=5)

    def crash(at):
        if at == "before_remove_small":
            raise Crash(at)
    with pytest.raises(Crash):
        compact_store(store, CompactionPolicy(min_files=2, max_rows=1000, grace_s=0), crash_point=crash)
    cover = split_covered(list_segments(store))
    assert len(cover.kept) == 1 and len(cover.covered) == 12  # the merged one beside the twelve it merged
    assert query(connect(store), "SELECT count(*) AS n FROM detections").to_pylist() == [{"n": n}]
    (src, table), = stored_events_tables(store, "detection", MISSION)
    assert table["seq"].to_pylist() == list(range(1, n + 1)), "history reads the covering segment only"

    with Bus.open(BusConfig(listen=(endpoint,)), component="recorder") as a, \
            Bus.open(BusConfig(connect=(endpoint,)), component="pub") as b:
        with Recorder(a, store, flush_ms=20, compaction=CompactionPolicy(every_s=0, grace_s=0)) as rec:
            assert len(rec.writer.recovery.covered_segments) == 12
            time.sleep(0.5)
            p = b.publisher(MISSION, "detection", "cam-1")
            p.put(_dets(range(1, n + 6)))  # a re-send of everything, plus five new
            assert wait_until(lambda: rec.stats().get("intake.duplicates", 0) == n
                              and rec.stats().get("stored", 0) == 5, 10), rec.stats()
    assert _each_identity_in_one_segment(store) == {f"{MISSION}/detection/cam-1": n + 5}
    assert len(list_segments(store)) == 1  # the close pass merged the new segment into the old one


def test_two_compactors_at_once_take_turns(tmp_path):
    n = _small_store(tmp_path, n_segments=40, rows=3, sources=("cam-1", "cam-2"))
    reports, errors = [], []

    def one():
        try:
            reports.append(compact_store(tmp_path, CompactionPolicy(min_files=2, max_rows=60, grace_s=0.05)))
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)
    ts = [threading.Thread(target=one) for _ in range(3)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert errors == []
    assert sum(len(r.merged) for r in reports) == 2 * (n // 60)  # each run merged once, by whoever came first
    assert _each_identity_in_one_segment(tmp_path) == {f"{MISSION}/detection/cam-1": n, f"{MISSION}/detection/cam-2": n}


def test_a_pass_lists_and_checks_a_partition_once_whatever_its_streams(tmp_path, monkeypatch):
    """A farm's partition holds thousands of small segments of hundreds of streams: a pass
    lists it and checks each segment once, not once per stream it merges (what made a
    pass cost O(streams x files)), and still merges every stream and spots a bad file."""
    from imrisk.storage import compaction

    sources = tuple(f"w{i}" for i in range(6))
    n = _small_store(tmp_path, n_segments=4, rows=3, sources=sources)
    bad = next(r.path for r in list_segments(tmp_path) if r.source == "w5")
    bad.write_bytes(b"not parquet")
    calls = {"list": 0, "check": 0}
    for name, what in (("list_segments", "list"), ("quick_check", "check")):
        def counting(*a, _f=getattr(compaction, name), _w=what, **kw):
            calls[_w] += 1
            return _f(*a, **kw)
        monkeypatch.setattr(compaction, name, counting)
    rep = compact_store(tmp_path, CompactionPolicy(min_files=2, grace_s=0.0))
    assert len(rep.merged) == 5 and list(rep.bad) == [str(bad)]
    assert calls == {"list": 3, "check": 6 * 4}  # the partitions, the partition, the count after; each file once
    last = {r.stream: r.last_seq for r in list_segments(tmp_path) if r.source != "w5"}
    assert last == {f"{MISSION}/detection/{s}": n for s in sources[:5]}


@pytest.mark.integration  # starts imrisk processes
def test_compact_cli_reports_counts_and_rejects_bad_options(tmp_path):
    _small_store(tmp_path, n_segments=10, rows=4)

    def cli(*argv):
        return subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "compact", *argv], capture_output=True,
                              text=True, timeout=60)
    r = cli("--store", str(tmp_path), "--json", "--grace-s", "0")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert (out["segments_before"], out["segments_after"], out["merged"], out["removed"]) == (10, 1, 1, 10)
    r = cli("--store", str(tmp_path))
    assert r.returncode == 0 and "1 -> 1 segments" in r.stdout
    r = cli("--store", str(tmp_path), "--min-files", "1")
    assert r.returncode == 2 and "--min-files" in r.stderr
    r = cli("--store", str(tmp_path / "nope"))
    assert r.returncode == 2 and "no_store" in r.stderr
    for flag, value in (("--compact-min-files", "1"), ("--compact-nice", "25")):
        r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "recorder", "--store", str(tmp_path), flag, value],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and f"{flag}={value}" in r.stderr


def test_a_recovery_during_another_process_pass_leaves_the_store_alone(tmp_path):
    from imrisk.storage import maintenance_lock, recover
    from imrisk.storage.layout import mission_dir

    _small_store(tmp_path, n_segments=2, rows=2)
    tmp = mission_dir(tmp_path, "detection", MISSION) / ".part-cam-1-000000000001-000000000004.parquet.tmp"
    tmp.write_bytes(b"a compaction writing")
    with maintenance_lock(tmp_path):  # another open file description: as good as another process
        assert recover(tmp_path).temp_files == [] and tmp.exists()
    assert recover(tmp_path).temp_files == [tmp] and not tmp.exists()


@pytest.mark.parametrize("kw", [dict(every_s=-1), dict(grace_s=-0.1), dict(min_files=1), dict(max_rows=1),
                                dict(min_files=2.5), dict(nice=-1), dict(nice=20), dict(nice=1.5), dict(nice=True)])
def test_a_bad_policy_is_a_typed_error_naming_the_field(kw):
    from imrisk.schemas import StoreError
    with pytest.raises(StoreError) as e:
        CompactionPolicy(**kw)
    assert e.value.field == next(iter(kw)) and e.value.reason == "bad_option"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a thread's own nice value is Linux's")
def test_background_passes_run_nicer_than_the_recorder_and_still_merge(tmp_path, endpoint):
    # The compaction thread of a running recorder is `nice` (here 7) above the recorder's
    # other threads, which keep theirs, and its passes still merge (event-based: waits for
    # one merge, bounded).
    import os
    store = tmp_path / "store"
    ex = example_events("m-nice")
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), "rec") as a, \
            Bus.open(BusConfig(connect=(endpoint,)), "prod") as b:
        with Recorder(a, store, flush_ms=10, compaction=CompactionPolicy(every_s=0.05, min_files=2, grace_s=0,
                                                                        nice=7)) as rec:
            pub = b.publisher("m-nice", "detection", "cam-1")
            i = 0
            def merged():
                nonlocal i
                i += 1
                pub.put(replace(ex["detection"], interaction_id=i))
                return rec.counters.snapshot().get("compaction.merged", 0) >= 1
            assert wait_until(merged, timeout=60, poll_s=0.02)
            tids = {t.name: t.native_id for t in threading.enumerate()}
            base = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
            assert os.getpriority(os.PRIO_PROCESS, tids["recorder-compact"]) == min(19, base + 7)
            assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == base  # this thread as it was
