"""`imrisk check` and a store with a bad file (issue #13): one truncated segment leaves
every other mission queryable (warned once, naming the file and `imrisk check`), check
names it, quarantine moves it aside with its reason, and compaction never merges it."""

from __future__ import annotations

import json
import logging
import os
import shutil
import struct
from dataclasses import replace
from pathlib import Path

import pytest

from imrisk.ops.cli import main as cli
from imrisk.schemas import StoreError
from imrisk.schemas.testing import example_events
from imrisk.storage import McapLog, SegmentWriter, compact_store, connect, list_segments, query, stored_streams
from imrisk.storage.check import check_store
from imrisk.storage.compaction import CompactionPolicy
from imrisk.storage.layout import mission_dir, segment_name


def _store(root: Path, per_segment: int = 5) -> Path:
    """m-a and m-b, 10 interactions each, segments of `per_segment` events (2 cameras in m-a)."""
    ex = example_events()
    w = SegmentWriter(root)
    for mission in ("m-a", "m-b"):
        for lo in range(1, 11, per_segment):
            for i in range(lo, lo + per_segment):
                env = dict(mission_id=mission, interaction_id=i, seq=i)
                for kind, src in (("detection", "cam-1"), ("prediction", "gnb-1"), ("outcome", "sim-1")):
                    w.add(replace(ex[kind], **env, source=src))
                if mission == "m-a":
                    w.add(replace(ex["detection"], **env, source="cam-2"))
            w.flush()
    return root


def _truncate(path: Path) -> None:
    os.truncate(path, path.stat().st_size // 2)


def _counts(con, view="outcomes") -> dict:
    rows = query(con, f"SELECT mission_id, count(*) AS n FROM {view} GROUP BY 1 ORDER BY 1").to_pylist()
    return {r["mission_id"]: r["n"] for r in rows}


def test_a_truncated_segment_leaves_other_missions_queryable_and_check_names_it(tmp_path, caplog, capsys):
    store = _store(tmp_path / "s")
    bad = list_segments(store, "outcome", "m-a")[0].path
    _truncate(bad)
    with caplog.at_level(logging.WARNING, logger="imrisk.storage.catalog"):
        con = connect(store)
    warnings = [r.getMessage() for r in caplog.records if r.name == "imrisk.storage.catalog"]
    assert len(warnings) == 1 and str(bad) in warnings[0] and "imrisk check" in warnings[0]
    assert _counts(con) == {"m-a": 5, "m-b": 10}              # the other segment of m-a is read, m-b whole
    assert _counts(con, "detections") == {"m-a": 20, "m-b": 10}
    n = query(con, "SELECT count(*) AS n FROM interactions WHERE success IS NOT NULL").to_pylist()
    assert n == [{"n": 15}]
    assert cli(["sql", "--store", str(store), "SELECT count(*) AS n FROM outcomes WHERE mission_id = 'm-b'",
                "--format", "csv"]) == 0
    assert capsys.readouterr().out == "n\n10\n"
    from imrisk.consumers.analysis.report import build_report
    assert build_report(store, ["m-b"], discard_first=0).pooled.interactions == 10  # the report too

    assert cli(["check", "--store", str(store)]) == 1
    out = capsys.readouterr().out
    assert f"no_magic: {bad}:" in out and "1 problem(s)" in out

    assert cli(["check", "--store", str(store), "--quarantine"]) == 1
    moved = store / "quarantine" / bad.relative_to(store)
    assert not bad.exists() and moved.exists()
    reason = json.loads(moved.with_name(moved.name + ".reason.json").read_text())
    assert reason["problems"][0]["reason"] == "no_magic"
    assert not any(stored_streams(store)["m-a/outcome/sim-1"].holds(s) for s in range(1, 6))  # a recorder takes them again
    assert cli(["check", "--store", str(store)]) == 0
    capsys.readouterr()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="imrisk.storage.catalog"):
        assert _counts(connect(store)) == {"m-a": 5, "m-b": 10}
    assert not [r for r in caplog.records if r.name == "imrisk.storage.catalog"]


def test_a_damaged_footer_behind_good_magic_is_left_out_too(tmp_path, caplog):
    store = _store(tmp_path / "s")
    bad = list_segments(store, "detection", "m-a")[0].path
    data = bytearray(bad.read_bytes())
    (footer_len,) = struct.unpack("<I", data[-8:-4])
    data[-8 - footer_len:-8] = b"\x07" * footer_len
    bad.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="imrisk.storage.catalog"):
        con = connect(store)
    assert any(str(bad) in r.getMessage() for r in caplog.records)
    assert _counts(con, "detections") == {"m-a": 15, "m-b": 10}  # cam-2 and cam-1's other segment
    problems = check_store(store).problems
    assert [(p.path, p.reason) for p in problems] == [(str(bad), "bad_footer")]


def test_damage_inside_the_data_fails_the_queries_that_read_it_and_check_names_it(tmp_path):
    """Pages destroyed behind an intact footer: DuckDB names no file, so such a query is a
    typed error pointing to `imrisk check`, which names the file."""
    store = _store(tmp_path / "s")
    bad = list_segments(store, "outcome", "m-b")[0].path
    data = bytearray(bad.read_bytes())
    (footer_len,) = struct.unpack("<I", data[-8:-4])
    end = len(data) - 8 - footer_len
    data[4:end] = b"\xff" * (end - 4)  # pages destroyed, magic and footer intact
    bad.write_bytes(bytes(data))
    with pytest.raises(StoreError) as e:
        query(connect(store), "SELECT sum(fa_distance_m) FROM outcomes")
    assert e.value.reason == "corrupt_segment" and "imrisk check" in str(e.value)
    assert [(p.path, p.reason) for p in check_store(store).problems] == [(str(bad), "unreadable")]


def _mislabel(store: Path) -> Path:
    """A detection segment under outcome/, with a valid outcome name."""
    src = list_segments(store, "detection", "m-b")[0].path
    dst = mission_dir(store, "outcome", "m-b") / segment_name("sim-9", 1, 5)
    shutil.copy(src, dst)
    return dst


def _wrong_range(store: Path) -> Path:
    ref = list_segments(store, "outcome", "m-b")[0]
    dst = ref.path.with_name(segment_name("sim-1", 100, 101))
    shutil.copy(ref.path, dst)
    return dst


def _stray(store: Path) -> Path:
    dst = mission_dir(store, "outcome", "m-b") / "part-oops.parquet"
    shutil.copy(list_segments(store, "outcome", "m-b")[0].path, dst)
    return dst


def _overlap(store: Path) -> Path:
    w = SegmentWriter(store)  # seqs 3..7 of sim-1 again, overlapping 1..5 and 6..10
    ex = example_events()
    for i in range(3, 8):
        w.add(replace(ex["outcome"], mission_id="m-b", interaction_id=i, seq=i, source="sim-1"))
    (ref,) = w.flush()
    return ref.path


def _cut_recording(store: Path) -> Path:
    log = McapLog(store / "recordings" / "m-a.mcap", chunk_size=64, mission_id="m-a")
    for i in range(20):
        log.write("imrisk/m-a/outcome/sim-1", b"x" * 100, i + 1)
    log.flush()  # chunks on disk, no footer: a killed writer (its lock dies with it)
    log._f.close()
    return log.path


def _empty_recording(store: Path) -> Path:
    log = McapLog(store / "recordings" / "m-b.mcap", mission_id="m-b")
    log._f.flush()  # killed before its first chunk: a header and nothing else
    log._f.close()
    return log.path


@pytest.mark.parametrize("make, reason", [(_mislabel, "wrong_kind"), (_wrong_range, "row_count"),
                                          (_stray, "bad_name"), (_overlap, "overlap"),
                                          (_cut_recording, "truncated"), (_empty_recording, "empty")])
def test_check_names_each_kind_of_damage(tmp_path, make, reason):
    store = _store(tmp_path / "s")
    assert check_store(store).ok
    path = make(store)
    probs = check_store(store).problems
    assert {p.reason for p in probs} == {reason} and str(path) in {p.path for p in probs}
    assert len(probs) == (2 if reason == "overlap" else 1)  # seqs 3..7 overlap both 1..5 and 6..10


def test_compaction_merges_around_a_bad_segment_and_reports_it(tmp_path, capsys):
    store = _store(tmp_path / "s", per_segment=1)  # 10 one-row segments per stream
    bad = list_segments(store, "outcome", "m-a")[3].path
    _truncate(bad)
    rep = compact_store(store, CompactionPolicy(every_s=0, min_files=2, grace_s=0))
    assert list(rep.bad) == [str(bad)]
    assert [p.path for p in list_segments(store, "outcome", "m-a")].count(bad) == 1
    assert len(list_segments(store, "outcome", "m-a")) == 10      # the damaged stream is left whole
    assert len(list_segments(store, "outcome", "m-b")) == 1       # every other stream merged
    assert len(list_segments(store, "detection", "m-a")) == 2
    assert _counts(connect(store)) == {"m-a": 9, "m-b": 10}
    assert cli(["compact", "--store", str(store), "--grace-s", "0"]) == 1
    out = capsys.readouterr().out
    assert f"bad segment left alone: {bad}" in out and "imrisk check" in out
