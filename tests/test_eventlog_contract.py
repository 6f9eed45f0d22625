"""One contract suite for the event-log port, run over the Parquet store and the in-memory
double (as eventsourcing runs one persistence suite over every backend)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from imrisk.schemas import StoreError
from imrisk.schemas.testing import example_events as examples
from imrisk.storage import connect, query
from imrisk.storage.eventlog import MemoryEventLog, ParquetEventLog


@pytest.fixture(params=["memory", "parquet"])
def log(request, tmp_path):
    return MemoryEventLog() if request.param == "memory" else ParquetEventLog(tmp_path / "store")


def _dets(n, *, mission="m-1", source="cam-1", first=1):
    d = examples(mission)["detection"]
    return [replace(d, mission_id=mission, source=source, seq=first + i, interaction_id=first + i) for i in range(n)]


def test_appended_events_read_back_equal_in_stream_order(log):
    a, b = _dets(3, source="cam-b"), _dets(2, source="cam-a")
    assert log.append([*a, *b]) == 5
    assert log.read("m-1", "detection") == [*b, *a]  # by source, then seq
    assert log.read("m-1", "outcome") == []
    assert log.read("m-2", "detection") == []


def test_read_since_a_seq_and_of_one_source(log):
    log.append(_dets(5, source="cam-1") + _dets(2, source="cam-2"))
    assert [e.seq for e in log.read("m-1", "detection", since=3, source="cam-1")] == [4, 5]
    assert [e.seq for e in log.read("m-1", "detection", since=1)] == [2, 3, 4, 5, 2]


def test_streams_list_the_highest_stored_seq(log):
    log.append(_dets(4) + _dets(1, mission="m-2"))
    log.append(_dets(2, first=7))  # a later run after a gap
    assert log.streams() == {"m-1/detection/cam-1": 8, "m-2/detection/cam-1": 1}
    assert log.streams("m-2") == {"m-2/detection/cam-1": 1}


def test_a_stored_identity_is_refused_and_nothing_of_the_batch_is_stored(log):
    log.append(_dets(3))
    with pytest.raises(StoreError) as err:
        log.append(_dets(1, source="cam-2") + _dets(1, first=2))
    assert err.value.reason == "duplicate" and "m-1/detection/cam-1#2" in str(err.value)
    assert log.streams() == {"m-1/detection/cam-1": 3}
    with pytest.raises(StoreError):
        log.append(_dets(1, first=9) * 2)  # twice in one batch
    assert log.streams() == {"m-1/detection/cam-1": 3}


def test_several_kinds_in_one_batch(log):
    ex = examples("m-1")
    log.append([ex["detection"], ex["outcome"], ex["prediction"]])
    assert [log.read("m-1", k)[0] for k in ("detection", "outcome", "prediction")] == [
        ex["detection"], ex["outcome"], ex["prediction"]]


def test_the_parquet_log_is_the_store_duckdb_reads(tmp_path):
    ParquetEventLog(tmp_path).append(_dets(3))
    assert query(connect(tmp_path), "SELECT count(*) AS n FROM detections").to_pylist() == [{"n": 3}]
