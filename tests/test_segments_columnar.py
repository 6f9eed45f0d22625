"""SegmentWriter.add_table: Arrow rows of many streams in, one segment per contiguous run
out, the same files and guarantees as events added one by one."""

from __future__ import annotations

from dataclasses import replace

import pyarrow as pa
import pytest

from imrisk.schemas import StoreError, to_table
from imrisk.schemas.testing import example_events
from imrisk.storage import SegmentWriter, connect, list_segments, query, read_segment


def _dets(seqs, mission="m-1", source="cam-1"):
    d = example_events(mission)["detection"]
    return [replace(d, source=source, seq=s, interaction_id=s) for s in seqs]


class Crash(Exception):
    pass


def test_mixed_streams_in_one_table_become_one_segment_per_stream_run(tmp_path):
    w = SegmentWriter(tmp_path)
    mixed = _dets([1, 2], source="cam-1") + _dets([1], source="cam-2") + _dets([3, 5], source="cam-1") \
        + _dets([1], mission="m-2", source="cam-1")
    w.add_table("detection", to_table(mixed))
    w.add(_dets([4], source="cam-1")[0])  # an event one by one fills cam-1's gap
    assert w.pending() == 7
    refs = w.flush()
    got = sorted((r.mission_id, r.source, r.first_seq, r.last_seq) for r in refs)
    assert got == [("m-1", "cam-1", 1, 5), ("m-1", "cam-2", 1, 1), ("m-2", "cam-1", 1, 1)]
    seg = read_segment(next(r.path for r in refs if r.source == "cam-1" and r.mission_id == "m-1"), "detection")
    assert seg.column("seq").to_pylist() == [1, 2, 3, 4, 5]
    assert seg.column("sigma_x_m").to_pylist() == [0.01] * 5
    n = query(connect(tmp_path), "SELECT count(*) AS n FROM detections").to_pylist()[0]["n"]
    assert n == 7 and w.pending() == 0


def test_due_only_writes_the_full_stream_and_keeps_the_others_buffered(tmp_path):
    now = [0.0]
    w = SegmentWriter(tmp_path, flush_events=3, flush_ms=100, clock=lambda: now[0])
    full = w.add_table("detection", to_table(_dets([1, 2, 3], source="a") + _dets([1], source="b")))
    assert full
    refs = w.flush(due_only=True)
    assert [(r.source, r.first_seq, r.last_seq) for r in refs] == [("a", 1, 3)]
    assert w.pending() == 1
    now[0] = 0.1
    assert [(r.source, r.rows) for r in w.flush(due_only=True)] == [("b", 1)]


def test_the_same_seq_twice_in_a_buffer_is_a_store_error_and_nothing_is_lost(tmp_path):
    w = SegmentWriter(tmp_path)
    w.add_table("detection", to_table(_dets([1, 2])))
    w.add_table("detection", pa.Table.from_batches(to_table(_dets([2])).to_batches()))
    with pytest.raises(StoreError) as e:
        w.flush()
    assert e.value.reason == "duplicate" and e.value.value == 2
    assert w.pending() == 3 and list_segments(tmp_path) == []


@pytest.mark.parametrize("threads", [1, 4])
def test_a_crash_mid_write_keeps_the_unwritten_rows_buffered(tmp_path, threads):
    calls = []

    def crash(at):
        calls.append(at)
        if at == "before_rename" and len(calls) == 2:  # the first segment's rename
            raise Crash(at)
    w = SegmentWriter(tmp_path, crash_point=crash, write_threads=threads, parallel_from=1)
    w.add_table("detection", to_table(_dets([1, 2])))
    with pytest.raises(Crash):
        w.flush()
    assert list_segments(tmp_path) == [] and w.pending() == 2
    w.crash_point = None
    (ref,) = w.flush()
    assert (ref.first_seq, ref.last_seq) == (1, 2)


def test_parallel_writes_give_the_same_segments_as_one_thread(tmp_path):
    rows = to_table([e for s in range(12) for e in _dets(range(1, 6), source=f"cam-{s}")])
    names = []
    for threads in (1, 4):
        w = SegmentWriter(tmp_path / str(threads), write_threads=threads, parallel_from=2)
        w.add_table("detection", rows)
        names.append(sorted(r.path.name for r in w.flush()))
        w.close()
    assert names[0] == names[1] and len(names[0]) == 12


@pytest.mark.parametrize("threads", [1, 4])
def test_a_flush_syncs_each_directory_once_after_every_rename(tmp_path, monkeypatch, threads):
    # Group commit: a flush of 30 streams in two directories (two missions) makes its
    # renames durable with one fsync per directory, after the last rename and before the
    # segments are returned; every segment is in place and readable.
    from imrisk.storage import segments

    calls: list[tuple[str, str]] = []
    real_replace, real_sync = segments.os.replace, segments.fsync_dir
    monkeypatch.setattr(segments.os, "replace", lambda a, b: (calls.append(("rename", str(b))), real_replace(a, b))[1])
    monkeypatch.setattr(segments, "fsync_dir", lambda d: (calls.append(("sync", str(d))), real_sync(d))[1])
    w = SegmentWriter(tmp_path, write_threads=threads, parallel_from=2)
    w.add_table("detection", to_table([e for m in ("m-1", "m-2") for s in range(15)
                                       for e in _dets(range(1, 4), mission=m, source=f"cam-{s}")]))
    refs = w.flush()
    w.close()
    renames = [c for c in calls if c[0] == "rename"]
    dirs = {str(r.path.parent) for r in refs}
    syncs = [c[1] for c in calls if c[0] == "sync" and c[1] in dirs]  # (the others: parents of new directories)
    assert len(refs) == len(renames) == 30 and len(dirs) == 2
    assert sorted(syncs) == sorted(dirs)  # once each
    assert calls.index(("sync", syncs[0])) > max(i for i, c in enumerate(calls) if c[0] == "rename")
    assert all(read_segment(r.path, "detection").num_rows == 3 for r in refs)
