"""MCAP recordings: read back by the independent mcap reader, and salvaged when cut."""

from __future__ import annotations

import io
import random
from dataclasses import replace

import pyarrow as pa
import pytest
from mcap.reader import make_reader

from imrisk.schemas import SCHEMA_VERSION, StoreError, arrow_schema, decode, encode
from imrisk.schemas.testing import example_events
from imrisk.storage import McapLog, read_recording, salvage_recording
from imrisk.storage.mcap_log import MESSAGE_ENCODING, SCHEMA_ENCODING


def _payloads(n: int):
    ex = example_events("m-1")
    out = []
    for i in range(1, n + 1):
        kind = ("detection", "outcome", "trajectory")[i % 3]
        ev = replace(ex[kind], source="src-1", seq=i, interaction_id=i, t_ns=1_000_000 + i)
        out.append((f"imrisk/m-1/{kind}/src-1", encode(ev), 10_000 + i, ev.t_ns))
    return out


def _write(path, msgs, chunk_size):
    log = McapLog(path, chunk_size=chunk_size, mission_id="m-1")
    for key, payload, t_log, t_pub in msgs:
        log.write(key, payload, t_log, t_pub)
    log.write("imrisk/m-1/nonsense/bad-1", b"not arrow", 99_999)  # a raw, undecodable payload
    log.close()
    return msgs + [("imrisk/m-1/nonsense/bad-1", b"not arrow", 99_999, 99_999)]


def test_recording_reads_back_with_the_mcap_reader_bytes_exact(tmp_path):
    path = tmp_path / "m-1.mcap"
    msgs = _write(path, _payloads(30), 4096)
    with open(path, "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "imrisk"
        got = [(c.topic, bytes(m.data), m.log_time, m.publish_time, c.message_encoding, s)
               for s, c, m in r.iter_messages(log_time_order=False)]
        summary = r.get_summary()
    assert [(g[0], g[1], g[2], g[3]) for g in got] == msgs
    assert summary.statistics.chunk_count > 1
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    by_topic = {g[0]: g for g in got}
    topic, _, _, _, enc, schema = by_topic["imrisk/m-1/detection/src-1"]
    assert enc == MESSAGE_ENCODING and schema.encoding == SCHEMA_ENCODING and schema.name == f"imrisk.detection.v{SCHEMA_VERSION}"
    assert pa.ipc.read_schema(pa.py_buffer(schema.data)).equals(arrow_schema("detection"))
    assert by_topic["imrisk/m-1/nonsense/bad-1"][5] is None  # no schema for a raw payload
    assert decode(by_topic[topic][1])[0].KIND == "detection"
    assert [(m.key_expr, m.payload, m.log_time_ns, m.publish_time_ns) for m in read_recording(path)] == msgs


def test_a_file_cut_at_120_offsets_yields_every_complete_chunk_and_raises_only_store_error(tmp_path):
    path = tmp_path / "m-1.mcap"
    msgs = _write(path, _payloads(200), 2048)
    data = path.read_bytes()
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 10
    log_times = [m[2] for m in msgs]
    rng = random.Random(7)
    cuts = sorted(set(rng.sample(range(len(data)), 100)) | {0, 4, 8, 9, len(data) - 1, len(data) - 8}
                  | {c.chunk_start_offset + c.chunk_length for c in chunks} | {c.chunk_start_offset + 3 for c in chunks})
    assert len(cuts) >= 120
    for cut in cuts:
        complete = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut]
        expect_n = (log_times.index(complete[-1].message_end_time) + 1) if complete else 0
        got = []
        with pytest.raises(StoreError) as e:
            for m in salvage_recording(io.BytesIO(data[:cut])):
                got.append((m.key_expr, m.payload, m.log_time_ns, m.publish_time_ns))
        assert e.value.reason in ("truncated", "corrupt_recording"), (cut, e.value)
        assert got == msgs[:expect_n], f"cut at {cut}: {len(got)} messages, expected {expect_n}"
    # an intact file salvages completely without error
    assert len(list(salvage_recording(io.BytesIO(data)))) == len(msgs)


def test_seeking_read_of_a_truncated_file_is_a_store_error(tmp_path):
    path = tmp_path / "m-1.mcap"
    _write(path, _payloads(20), 2048)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(StoreError) as e:
        list(read_recording(cut))
    assert e.value.reason == "corrupt_recording" and e.value.value == str(cut)
    with pytest.raises(StoreError):
        list(read_recording(tmp_path / "missing.mcap"))


def test_garbage_is_a_store_error_not_an_mcap_exception():
    for blob in (b"", b"garbage" * 10, bytes(range(256)) * 4):
        with pytest.raises(StoreError):
            list(salvage_recording(io.BytesIO(blob)))
