"""Parquet segments: atomic writes, recovery, compaction, schema evolution, bad files."""

from __future__ import annotations

from dataclasses import replace

import duckdb
import pyarrow.parquet as pq
import pytest

from imrisk.schemas import StoreError, arrow_schema, to_table
from imrisk.schemas.codec import from_table
from imrisk.schemas.intake import SeqTracker
from imrisk.schemas.testing import example_events
from imrisk.storage import (SegmentWriter, compact, connect, list_segments, query, read_segment, recover,
                            seed_tracker, stored_streams)
from imrisk.storage.layout import mission_dir, parse_segment_name, segment_name


def _dets(seqs, mission="m-1", source="cam-1"):
    d = example_events(mission)["detection"]
    return [replace(d, source=source, seq=s, interaction_id=s) for s in seqs]


class Crash(Exception):
    pass


def test_segment_name_round_trips_with_dashes_in_the_source():
    assert parse_segment_name(segment_name("cam-000000000001", 3, 9)) == ("cam-000000000001", 3, 9)
    assert parse_segment_name(".part-x-000000000001-000000000002.parquet.tmp") is None


def test_flush_by_count_and_by_age_with_an_injected_clock(tmp_path):
    now = [0.0]
    w = SegmentWriter(tmp_path, flush_events=3, flush_ms=100, clock=lambda: now[0])
    full = [w.add(e) for e in _dets([1, 2, 3])]
    assert full == [False, False, True]
    w.add(_dets([1], source="cam-2")[0])
    refs = w.flush(due_only=True)
    assert [(r.source, r.first_seq, r.last_seq) for r in refs] == [("cam-1", 1, 3)]
    now[0] = 0.099
    assert w.flush(due_only=True) == []
    now[0] = 0.1
    assert [(r.source, r.rows) for r in w.flush(due_only=True)] == [("cam-2", 1)]
    assert w.pending() == 0


def test_with_many_streams_aged_ones_wait_so_a_second_costs_at_most_the_segment_budget(tmp_path):
    """A farm's hundreds of streams of a few rows each: at most ``max_segments_per_s``
    segments a second by age (full streams at once); with few streams, ``flush_ms``."""
    now = [0.0]
    w = SegmentWriter(tmp_path, flush_events=50, flush_ms=100, clock=lambda: now[0], max_segments_per_s=20)
    for s in range(4):  # 4 streams: 4 / 20 per s = 200 ms
        w.add(_dets([1], source=f"w{s}")[0])
    assert w.age_ms() == 200.0
    now[0] = 0.15
    assert w.flush(due_only=True) == []
    now[0] = 0.2
    assert len(w.flush(due_only=True)) == 4
    w.add(_dets([2], source="w0")[0])  # 1 stream: flush_ms
    assert w.age_ms() == 100.0
    now[0] = 0.31
    assert len(w.flush(due_only=True)) == 1
    full = [w.add(e) for e in _dets(range(3, 53), source="w1")]  # a full stream is due at once
    assert full[-1] and [r.rows for r in w.flush(due_only=True)] == [50]
    with pytest.raises(StoreError) as err:
        SegmentWriter(tmp_path, max_segments_per_s=-1)
    assert err.value.field == "max_segments_per_s"


def test_rows_added_as_values_are_stored_as_the_same_events(tmp_path):
    """`add_rows` (a recorder's one-event payloads, kept as their rows' values) buffers like
    `add`: counted per stream, readable while buffered, kept apart per stream on a partial
    flush, written as the events they are."""
    from imrisk.schemas.onerow import _flattener_of

    now = [0.0]
    w = SegmentWriter(tmp_path, flush_events=4, flush_ms=100, clock=lambda: now[0])
    flat = _flattener_of("detection")
    evs = _dets(range(1, 5)) + _dets(range(1, 3), source="cam-2")
    assert w.add_rows("detection", [list(flat(e)) for e in evs[:3]]) is False
    assert w.add_rows("detection", [flat(e) for e in evs[3:]]) is True  # cam-1 holds 4: full
    assert w.buffered("detection", "m-1") == evs
    refs = w.flush(due_only=True)  # cam-1 only; cam-2's rows stay buffered
    assert [(r.source, r.rows) for r in refs] == [("cam-1", 4)] and w.buffered("detection", "m-1") == evs[4:]
    now[0] = 1.0
    assert [(r.source, r.rows) for r in w.flush(due_only=True)] == [("cam-2", 2)]
    stored = [e for r in list_segments(tmp_path) for e in from_table(read_segment(r.path, "detection"), "detection")]
    assert stored == evs


def test_segments_are_the_contract_schema_and_duckdb_reads_them(tmp_path):
    w = SegmentWriter(tmp_path, flush_events=1000)
    for e in _dets(range(1, 11)):
        w.add(e)
    (ref,) = w.flush()
    assert ref.path.name == "part-cam-1-000000000001-000000000010.parquet"
    assert ref.path.parent.name == "mission=m-1"
    assert pq.read_schema(ref.path).equals(arrow_schema("detection"), check_metadata=False)
    con = duckdb.connect()
    rows = con.sql(f"SELECT seq, covariance::DOUBLE[36] AS cov FROM read_parquet('{ref.path}') ORDER BY seq").fetchall()
    assert [r[0] for r in rows] == list(range(1, 11)) and len(rows[0][1]) == 36


def test_a_buffer_with_a_filled_gap_is_split_into_contiguous_named_runs(tmp_path):
    w = SegmentWriter(tmp_path)
    for e in _dets([1, 2, 5, 6, 3]):
        w.add(e)
    refs = w.flush()
    assert sorted((r.first_seq, r.last_seq) for r in refs) == [(1, 3), (5, 6)]
    cov = stored_streams(tmp_path)["m-1/detection/cam-1"]
    assert cov.last_seq == 6 and cov.missing == ((4, 4),) and cov.count == 5


@pytest.mark.parametrize("stage", ["before_fsync", "before_rename"])
def test_a_crash_mid_write_leaves_nothing_and_restart_removes_the_temp_file(tmp_path, stage):
    def crash(at):
        if at == stage:
            raise Crash(at)
    w = SegmentWriter(tmp_path, crash_point=crash)
    for e in _dets([1, 2]):
        w.add(e)
    with pytest.raises(Crash):
        w.flush()
    assert list_segments(tmp_path) == []
    tmps = list(tmp_path.rglob(".*.tmp"))
    assert len(tmps) == 1
    assert query(connect(tmp_path), "SELECT count(*) AS n FROM detections").to_pylist() == [{"n": 0}]
    assert w.pending() == 2  # not durable → still buffered
    w2 = SegmentWriter(tmp_path)  # the restart
    assert w2.recovery.temp_files == tmps and not list(tmp_path.rglob("*.tmp"))


def test_seeded_tracker_drops_what_is_stored_and_accepts_what_is_missing(tmp_path):
    w = SegmentWriter(tmp_path)
    for e in _dets([1, 2, 3, 6, 7]):
        w.add(e)
    w.flush()
    t = SeqTracker()
    seed_tracker(t, tmp_path)
    s = "m-1/detection/cam-1"
    assert [t.offer(s, q)[0] for q in (1, 3, 7, 4, 4, 5, 8)] == [False, False, False, True, False, True, True]


def test_compaction_merges_then_removes_and_a_crash_in_between_never_double_counts(tmp_path):
    w = SegmentWriter(tmp_path, flush_events=5)
    for i in range(0, 40, 5):
        for e in _dets(range(i + 1, i + 6)):
            w.add(e)
        w.flush()
    assert len(list_segments(tmp_path)) == 8

    def crash(at):
        if at == "before_remove_small":
            raise Crash(at)
    with pytest.raises(Crash):
        compact(tmp_path, "detection", "m-1", max_rows=20, crash_point=crash)
    # merged [1..20] exists beside the four small ones: the view still counts each once
    assert len(list_segments(tmp_path)) == 9
    con = connect(tmp_path)
    assert query(con, "SELECT count(*) AS n, count(DISTINCT seq) AS d FROM detections").to_pylist() == [{"n": 40, "d": 40}]
    assert query(con, "SELECT count(*) AS n FROM interactions").to_pylist() == [{"n": 40}]
    assert query(connect(tmp_path, dedupe=False), "SELECT count(*) AS n FROM detections").to_pylist() == [{"n": 60}]
    rec = recover(tmp_path)
    assert len(rec.covered_segments) == 4
    made = compact(tmp_path, "detection", "m-1", max_rows=20)
    assert [(r.first_seq, r.last_seq) for r in made] == [(21, 40)]
    assert [(r.first_seq, r.last_seq) for r in list_segments(tmp_path)] == [(1, 20), (21, 40)]
    assert query(connect(tmp_path, dedupe=False), "SELECT count(*) AS n FROM detections").to_pylist() == [{"n": 40}]


def test_an_older_segment_without_a_newer_nullable_column_stays_queryable(tmp_path):
    p = example_events("m-1")["prediction"]
    new = to_table([replace(p, source="gnb-1", seq=2, interaction_id=2, p_success_calibrated=0.66)])
    old = to_table([replace(p, source="gnb-1", seq=1, interaction_id=1)]).drop_columns(["p_success_calibrated"])
    d = mission_dir(tmp_path, "prediction", "m-1")
    d.mkdir(parents=True)
    pq.write_table(old, d / segment_name("gnb-1", 1, 1))
    con = connect(tmp_path)
    # only the old segment: the column still exists (NULL), the interactions view still builds
    assert query(con, "SELECT seq, p_success_calibrated FROM predictions").to_pylist() == [{"seq": 1, "p_success_calibrated": None}]
    pq.write_table(new, d / segment_name("gnb-1", 2, 2))
    rows = query(con, "SELECT seq, p_success_calibrated AS c FROM predictions ORDER BY seq").to_pylist()
    assert rows == [{"seq": 1, "c": None}, {"seq": 2, "c": 0.66}]
    t = read_segment(d / segment_name("gnb-1", 1, 1), "prediction")
    assert t.schema.equals(arrow_schema("prediction")) and t["p_success_calibrated"].null_count == 1


def test_a_corrupt_segment_is_skipped_by_the_views_and_a_store_error_naming_the_file_when_read(tmp_path):
    w = SegmentWriter(tmp_path)
    for e in _dets([1, 2]):
        w.add(e)
    (ref,) = w.flush()
    bad = ref.path.with_name(segment_name("cam-9", 1, 1))
    bad.write_bytes(b"PAR1" + b"\x00" * 50)
    # the views leave it out (warned, see test_store_check.py); reading it alone names it
    assert query(connect(tmp_path), "SELECT count(*) AS n FROM detections").to_pylist() == [{"n": 2}]
    with pytest.raises(StoreError) as e:
        read_segment(bad, "detection")
    assert e.value.reason == "corrupt_segment" and str(bad) in str(e.value)


def test_bad_sql_is_a_store_error_not_a_duckdb_traceback(tmp_path):
    con = connect(tmp_path)
    with pytest.raises(StoreError) as e:
        query(con, "SELEC 1")
    assert e.value.reason == "bad_sql"
    with pytest.raises(StoreError) as e:
        connect(tmp_path / "nope")
    assert e.value.reason == "no_store"


def test_a_rerun_task_is_one_outcome_row_and_the_rerun_stays_queryable(tmp_path):
    """Re-run tasks (after a partition or --resume) add outcome rows: `outcomes` keeps the
    first per (mission, interaction), `outcome_reruns` the others."""
    from imrisk.schemas.testing import example_events
    oc = example_events("m-1")["outcome"]
    w = SegmentWriter(tmp_path)
    for s in (1, 2, 3):
        w.add(replace(oc, source="sim1-aaaaaa", seq=s, interaction_id=s, t_ns=1000 + s))
    w.add(replace(oc, source="sim2-bbbbbb", seq=1, interaction_id=2, t_ns=5000, success=False))
    w.flush()
    con = connect(tmp_path)
    rows = query(con, "SELECT interaction_id, source, success FROM outcomes ORDER BY 1").to_pylist()
    assert [(r["interaction_id"], r["source"]) for r in rows] == [(1, "sim1-aaaaaa"), (2, "sim1-aaaaaa"), (3, "sim1-aaaaaa")]
    assert query(con, "SELECT interaction_id, source, rerun FROM outcome_reruns").to_pylist() == [
        {"interaction_id": 2, "source": "sim2-bbbbbb", "rerun": 1}]
    raw = query(connect(tmp_path, dedupe=False), "SELECT count(*) AS n FROM outcomes").to_pylist()
    assert raw == [{"n": 4}]  # every stored event, for stream checks


def test_small_segments_are_written_small_and_compaction_makes_large_ones_full(tmp_path):
    """A flush of a few rows: snappy, no statistics, no dictionary (cheaper to write,
    smaller); compaction's merged segment of SMALL_ROWS or more: zstd with statistics.
    Both read back the same through read_segment and DuckDB."""
    from imrisk.storage.segments import SMALL_ROWS
    w = SegmentWriter(tmp_path, flush_events=10)
    n = SMALL_ROWS + 10
    evs = _dets(range(1, n + 1))
    for lo in range(0, n, 10):  # small segments of 10 rows each
        for e in evs[lo:lo + 10]:
            w.add(e)
        w.flush()
    small = list_segments(tmp_path, "detection")
    assert len(small) == -(-n // 10)
    meta = pq.ParquetFile(small[0].path).metadata
    col = meta.row_group(0).column(0)
    assert meta.num_rows == 10 and col.compression == "SNAPPY" and not col.is_stats_set
    assert not any(meta.row_group(0).column(i).has_dictionary_page for i in range(meta.num_columns))
    assert read_segment(small[0].path, "detection").equals(to_table(evs[:10]))
    compact(tmp_path, "detection", "m-1")
    big = list_segments(tmp_path, "detection")
    assert len(big) == 1
    col = pq.ParquetFile(big[0].path).metadata.row_group(0).column(0)
    assert col.compression == "ZSTD" and col.is_stats_set
    assert read_segment(big[0].path, "detection").equals(to_table(evs))
    rows = query(connect(tmp_path), "SELECT count(*) AS n, count(DISTINCT seq) AS d, min(seq) AS lo, max(seq) AS hi "
                                    "FROM detections").to_pylist()[0]
    assert rows == {"n": n, "d": n, "lo": 1, "hi": n}
