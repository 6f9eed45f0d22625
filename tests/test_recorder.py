"""The recorder in-process over real zenoh sessions: history, dedupe across restarts,
dead letters and gaps, replay to the bus, and the CLI commands."""

from __future__ import annotations

from imrisk.schemas.testing import wait_until
import argparse
import hashlib
import json
import subprocess
import sys
import time
from dataclasses import replace

import pytest

from imrisk.consumers.services.recorder import Recorder
from imrisk.schemas import StoreError
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.intake import Intake
from imrisk.schemas.testing import example_events
from imrisk.schemas.transport.history import fetch_history
from imrisk.storage import connect, list_segments, query, read_mission

pytestmark = pytest.mark.integration  # real zenoh sessions or processes


def _wait(pred, timeout=10.0):
    return wait_until(pred, timeout)


def _publish(bus, n, mission="m-1", source="cam-1", kinds=("detection", "outcome"), first_id=1):
    ex = example_events(mission)
    pubs = {k: bus.publisher(mission, k, source) for k in kinds}
    for i in range(first_id, first_id + n):
        for k in kinds:
            pubs[k].put(replace(ex[k], interaction_id=i))
    return pubs


@pytest.fixture
def buses(endpoint):
    with Bus.open(BusConfig(listen=(endpoint,)), component="recorder") as a, \
         Bus.open(BusConfig(connect=(endpoint,)), component="client") as b:
        yield a, b


def test_history_over_the_bus_includes_unflushed_events_in_stream_order(tmp_path, buses):
    a, b = buses
    with Recorder(a, tmp_path, flush_events=10_000, flush_ms=60_000) as rec:
        time.sleep(0.5)
        _publish(b, 25)
        _publish(b, 5, source="cam-0", first_id=100)  # one detection per interaction
        assert _wait(lambda: rec.writer.pending() == 60)
        assert list_segments(tmp_path) == []  # nothing written yet: history must flush first
        got = fetch_history(b, "m-1", "detection", timeout_s=5)
        assert [(e.source, e.seq) for e in got] == [("cam-0", s) for s in range(1, 6)] + [("cam-1", s) for s in range(1, 26)]
        assert [e.seq for e in fetch_history(b, "m-1", "detection", since=20, source="cam-1")] == [21, 22, 23, 24, 25]
        assert fetch_history(b, "m-1", "outcome", since=25) == []
        # format=arrow replies are normal wire payloads, one per batch on its own key
        from imrisk.schemas import decode
        got = []
        for r in b.session.get("imrisk/m-1/history/outcome/**?since=0;format=arrow", timeout=5):
            assert str(r.ok.key_expr).startswith("imrisk/m-1/history/outcome/")
            got += decode(r.ok.payload.to_bytes(), expect_kind="outcome")
        assert len(got) == 30
        with pytest.raises(StoreError) as e:
            fetch_history(b, "m-1", "detection", since=-3)
        assert e.value.reason == "history_error" and "since" in str(e.value)


def test_a_plain_get_on_history_returns_json_lines_and_logs_no_error(tmp_path, buses, caplog):
    """What the stock zenoh-python ``z_get -s imrisk/m-1/history/detection`` does: a plain
    ``session.get(selector, target=BEST_MATCHING, timeout=10)``, then
    ``reply.ok.payload.to_string()`` for each reply (it would crash on a non-UTF-8 payload)."""
    import logging

    import zenoh
    a, b = buses
    caplog.set_level(logging.DEBUG, logger="imrisk")
    with Recorder(a, tmp_path, flush_ms=50) as rec:
        time.sleep(0.5)
        _publish(b, 12)
        _publish(b, 3, source="cam-0", first_id=100)  # one detection per interaction
        assert _wait(lambda: rec.intake.counters["in.detection"] == 15)
        for selector, sources in (("imrisk/m-1/history/detection", ["cam-0"] * 3 + ["cam-1"] * 12),
                                  ("imrisk/m-1/history/detection/**", ["cam-0"] * 3 + ["cam-1"] * 12),
                                  ("imrisk/m-1/history/detection/cam-0", ["cam-0"] * 3),
                                  ("imrisk/m-1/history/detection?since=10;source=cam-1", ["cam-1"] * 2)):
            replies = list(b.session.get(selector, target=zenoh.QueryTarget.BEST_MATCHING, timeout=10))
            assert all(r.ok is not None for r in replies), selector
            rows = [json.loads(line) for r in replies for line in r.ok.payload.to_string().splitlines()]
            assert sorted(r["source"] for r in rows) == sources, selector
            assert all(r["mission_id"] == "m-1" and isinstance(r["sigma_x_m"], float) for r in rows)
        (only,) = list(b.session.get("imrisk/m-1/history/detection", timeout=10))
        assert str(only.ok.key_expr) == "imrisk/m-1/history/detection"
        (bad,) = list(b.session.get("imrisk/m-1/history/detection?since=x", timeout=10))
        assert bad.ok is None and "since" in bad.err.payload.to_string()
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING and r.name.startswith("imrisk")], \
        [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]


def test_history_of_every_mission_and_what_a_one_mission_server_answers(tmp_path, buses, endpoint):
    from imrisk.schemas.transport.history import history_servers
    a, b = buses
    with Recorder(a, tmp_path / "all", flush_ms=50) as rec:
        time.sleep(0.5)
        _publish(b, 4, mission="m-1")
        _publish(b, 3, mission="m-2")
        assert _wait(lambda: rec.stats().get("intake.in.detection", 0) == 7)
        got = fetch_history(b, None, "detection", timeout_s=5)
        assert [(e.mission_id, e.seq) for e in got] == [("m-1", s) for s in range(1, 5)] + [("m-2", s) for s in range(1, 4)]
        assert history_servers(b, None) and history_servers(b, "m-2")  # an all-missions server serves both
        with pytest.raises(StoreError) as e:
            fetch_history(b, None, "detection", since=2)  # seqs count per mission
        assert "since" in str(e.value)
    with Recorder(a, tmp_path / "one", mission_id="m-2", flush_ms=50) as rec:
        time.sleep(0.5)
        _publish(b, 2, mission="m-2", source="cam-9")
        _publish(b, 2, mission="m-3", source="cam-9")
        assert _wait(lambda: rec.stats().get("intake.in.detection", 0) == 2)
        assert history_servers(b, None) == []  # it cannot answer for every mission ...
        assert [e.mission_id for e in fetch_history(b, None, "detection", timeout_s=5)] == ["m-2", "m-2"]  # ... only its own


def test_history_pages_in_batches_of_1000(tmp_path, buses):
    a, b = buses
    with Recorder(a, tmp_path, flush_events=500) as rec:
        time.sleep(0.5)
        pub = b.publisher("m-1", "detection", "cam-1")
        d = example_events("m-1")["detection"]
        for i in range(0, 2500, 250):
            pub.put([replace(d, interaction_id=i + j) for j in range(250)])
        assert _wait(lambda: rec.stats().get("intake.in.detection", 0) == 2500)
        assert [e.seq for e in fetch_history(b, "m-1", "detection")] == list(range(1, 2501))


def test_restart_seeds_dedupe_from_the_store_so_redelivery_is_not_stored_twice(tmp_path, endpoint):
    for round_ in range(2):
        with Bus.open(BusConfig(listen=(endpoint,)), component="recorder") as a, \
             Bus.open(BusConfig(connect=(endpoint,)), component="pub") as b:
            rec = Recorder(a, tmp_path, flush_ms=50).start()
            time.sleep(0.5)
            _publish(b, 20 + 10 * round_)  # round 1 re-sends 1..20 and adds 21..30
            new = 20 if round_ == 0 else 10
            assert _wait(lambda: rec.stats().get("intake.in.outcome", 0) == new)
            rec.close()
            st = rec.stats()
    assert st["intake.duplicates"] == 40 and st["intake.in.detection"] == 10
    con = connect(tmp_path, dedupe=False)
    rows = query(con, "SELECT seq FROM detections ORDER BY seq").to_pylist()
    assert [r["seq"] for r in rows] == list(range(1, 31))


def test_dead_letters_and_gaps_are_stored_under_their_kinds_with_seqs_continued(tmp_path, endpoint):
    for round_ in range(2):
        with Bus.open(BusConfig(listen=(endpoint,)), component="recorder") as a, \
             Bus.open(BusConfig(connect=(endpoint,)), component="pub") as b:
            with Recorder(a, tmp_path, flush_ms=50) as rec:
                time.sleep(0.5)
                b.session.put("imrisk/m-1/detection/bad-1", b"\x00" * 12)
                p = b.publisher("m-1", "detection", f"cam-{round_}", first_seq=5)  # 1..4 missing
                p.put(example_events("m-1")["detection"])
                assert _wait(lambda: rec.stats().get("own.gap", 0) == 1 and rec.stats().get("own.deadletter", 0) == 1)
    con = connect(tmp_path)
    dl = query(con, "SELECT source, seq, reason, key_expr, payload FROM deadletters ORDER BY seq").to_pylist()
    assert [(r["source"], r["seq"], r["reason"]) for r in dl] == [("recorder", 1, "not_arrow"), ("recorder", 2, "not_arrow")]
    assert dl[0]["payload"] == b"\x00" * 12 and dl[0]["key_expr"] == "imrisk/m-1/detection/bad-1"
    gaps = query(con, "SELECT seq, observed_source, expected_seq, received_seq FROM gaps ORDER BY seq").to_pylist()
    assert gaps == [{"seq": 1, "observed_source": "cam-0", "expected_seq": 1, "received_seq": 5},
                    {"seq": 2, "observed_source": "cam-1", "expected_seq": 1, "received_seq": 5}]


def _first_try_mistakes(mission: str, source: str) -> dict[str, tuple[bytes, str, str]]:
    """The issue's first-try mistakes of a third-party client → (payload, reason, field)."""
    import pyarrow as pa

    from imrisk.schemas import arrow_schema
    from imrisk.schemas.codec import to_table
    from imrisk.storage.history import encode_table
    det = replace(example_events(mission)["detection"], source=source, seq=1)
    good = to_table([det])
    schema = arrow_schema("detection")
    out = {}
    out["no_kind"] = (encode_table(good.replace_schema_metadata({"imrisk.schema_version": "2"})), "unknown_kind",
                      "imrisk.kind")
    i = schema.get_field_index("seq")
    t = good.set_column(i, pa.field("seq", pa.int64(), False), pa.array([1], pa.int64()))
    out["seq_int64"] = (encode_table(t), "wrong_type", "seq")
    out["missing_nullable"] = (encode_table(good.drop_columns(["covariance"])), "missing_field", "covariance")
    i = schema.get_field_index("covariance")
    t = good.set_column(i, pa.field("covariance", pa.list_(pa.float64()), True),
                        pa.array([[0.0] * 36], pa.list_(pa.float64())))
    out["list_not_fixed"] = (encode_table(t), "wrong_type", "covariance")
    return out


def test_dead_letters_are_published_on_the_contract_key_once_each(tmp_path, endpoint):
    """A client sees its own rejections on imrisk/<mission>/deadletter/*: reason, field,
    value and the key it published on; each is stored once."""
    from imrisk.schemas import decode
    mistakes = _first_try_mistakes("m-1", "vessel-1")
    seen = []
    with Bus.open(BusConfig(listen=(endpoint,)), component="recorder") as a, \
         Bus.open(BusConfig(connect=(endpoint,)), component="pub") as b:
        sub = b.session.declare_subscriber("imrisk/m-1/deadletter/*", lambda s: seen.append(
            (str(s.key_expr), decode(s.payload.to_bytes(), expect_kind="deadletter"))))
        with Recorder(a, tmp_path, flush_ms=50) as rec:
            time.sleep(0.5)
            for payload, _, _ in mistakes.values():
                b.session.put("imrisk/m-1/detection/vessel-1", payload)
            assert _wait(lambda: len(seen) == len(mistakes))
            time.sleep(0.3)  # nothing more comes (no echo, no second publisher)
            assert len(seen) == len(mistakes)
            st = rec.stats()
        sub.undeclare()
    assert st["own.deadletter"] == 4 and st.get("intake.duplicates", 0) == 0
    got = [(k, e) for k, evs in seen for e in evs]
    assert {k for k, _ in got} == {"imrisk/m-1/deadletter/recorder"}
    assert [e.seq for _, e in got] == [1, 2, 3, 4]
    for (_, dl), (name, (payload, reason, field)) in zip(got, mistakes.items()):
        assert (dl.reason, dl.field_name, dl.key_expr) == (reason, field, "imrisk/m-1/detection/vessel-1"), name
        # a bounded prefix of the payload, with its length and hash (#18)
        assert dl.payload == payload[:256] and dl.payload_bytes == len(payload)
        assert dl.payload_sha256 == hashlib.sha256(payload).hexdigest()
    assert got[1][1].value == "'int64'"  # the value at fault, as text
    con = connect(tmp_path)
    rows = query(con, "SELECT seq, reason FROM deadletters ORDER BY seq").to_pylist()
    assert [(r["seq"], r["reason"]) for r in rows] == [(1, "unknown_kind"), (2, "wrong_type"), (3, "missing_field"),
                                                       (4, "wrong_type")]


def test_replay_to_the_bus_republishes_the_recording_with_its_timing(tmp_path, endpoint):
    from imrisk.ops.cmd_replay_bus import replay_to_bus

    with Bus.open(BusConfig(listen=(endpoint,)), component="recorder") as a, \
         Bus.open(BusConfig(connect=(endpoint,)), component="pub") as b:
        with Recorder(a, tmp_path, flush_ms=50) as rec:
            time.sleep(0.5)
            p = b.publisher("m-1", "detection", "cam-1")
            for i in range(5):
                p.put(replace(example_events("m-1")["detection"], interaction_id=i))
                time.sleep(0.1)
            assert _wait(lambda: rec.stats().get("intake.in.detection", 0) == 5)
    recorded = list(read_mission(tmp_path, "m-1"))
    assert len(recorded) == 5
    got = []
    with Bus.open(BusConfig(listen=(endpoint,)), component="sub") as a, \
         Bus.open(BusConfig(connect=(endpoint,)), component="replay") as b:
        a.session.declare_subscriber("imrisk/m-1/*/*", lambda s: got.append((str(s.key_expr), s.payload.to_bytes(), time.monotonic())))
        time.sleep(0.5)
        sleeps = []
        n = replay_to_bus(b, tmp_path, "m-1", speed=2.0, sleep=lambda s: (sleeps.append(s), time.sleep(s)))
        assert n == 5 and _wait(lambda: len(got) == 5)
        assert [(k, p) for k, p, _ in got] == [(m.key_expr, m.payload) for m in recorded]
        span = got[-1][2] - got[0][2]
        rec_span = (recorded[-1].log_time_ns - recorded[0].log_time_ns) / 1e9
        assert rec_span / 2 * 0.7 < span < rec_span / 2 * 1.5 + 0.05  # ~0.2 s at speed 2
        got.clear()
        replay_to_bus(b, tmp_path, "m-1", speed=0, sleep=lambda s: pytest.fail("speed 0 never sleeps"))
        assert _wait(lambda: len(got) == 5)
        got.clear()
        assert replay_to_bus(b, tmp_path, "m-1", speed=0, kinds=("outcome", "prediction")) == 0  # only detections recorded
        assert replay_to_bus(b, tmp_path, "m-1", speed=0, kinds=("detection",)) == 5
        assert _wait(lambda: len(got) == 5)
    with pytest.raises(StoreError) as e:
        replay_to_bus(None, tmp_path, "m-nope", speed=1)
    assert e.value.reason == "no_recording"


# ------------------------------------------------------------------ CLI

def _parse(module, argv):
    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return p.parse_args(argv)


@pytest.fixture
def small_store(tmp_path, buses):
    a, b = buses
    with Recorder(a, tmp_path, flush_ms=50) as rec:
        time.sleep(0.5)
        _publish(b, 12)
        assert _wait(lambda: rec.stats().get("intake.in.outcome", 0) == 12)
    return tmp_path


def test_sql_formats_and_errors(small_store, tmp_path_factory, capsys):
    from imrisk.ops import cmd_sql

    q = "SELECT interaction_id, sigma_x_m, success FROM interactions ORDER BY interaction_id"
    assert cmd_sql.run(_parse(cmd_sql, ["--store", str(small_store), q])) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["interaction_id", "sigma_x_m", "success"] and out[-1] == "(12 rows)"
    assert cmd_sql.run(_parse(cmd_sql, ["--store", str(small_store), q, "--format", "json"])) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 12 and rows[0] == {"interaction_id": 1, "sigma_x_m": 0.01, "success": True}
    assert cmd_sql.run(_parse(cmd_sql, ["--store", str(small_store), "SELECT * FROM detections", "--format", "csv"])) == 0
    assert capsys.readouterr().out.count("\n") == 13
    out = tmp_path_factory.mktemp("o") / "r.parquet"
    assert cmd_sql.run(_parse(cmd_sql, ["--store", str(small_store), q, "--format", "parquet", "--out", str(out)])) == 0
    import pyarrow.parquet as pq
    assert pq.read_table(out).num_rows == 12


def test_sql_cli_bad_sql_and_bad_args_exit_2_without_traceback(small_store):
    def cli(*argv, stdin=None):
        return subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "sql", *argv], input=stdin,
                              capture_output=True, text=True, timeout=60)
    r = cli("--store", str(small_store), "SELEKT 1")
    assert r.returncode == 2 and "bad_sql" in r.stderr and "Traceback" not in r.stderr
    r = cli("--store", str(small_store / "nope"), "SELECT 1")
    assert r.returncode == 2 and "no_store" in r.stderr
    r = cli("--store", str(small_store), "SELECT 1", "--format", "xml")
    assert r.returncode == 2 and "invalid choice" in r.stderr
    r = cli("--store", str(small_store), "SELECT 1", "--format", "parquet")
    assert r.returncode == 2 and "--out" in r.stderr
    # the prompt with piped stdin: statements end at ';', errors reported, .quit stops
    r = cli("--store", str(small_store), "--format", "csv",
            stdin="SELECT count(*) AS n\n  FROM detections;\nSELEKT;\nSELECT 2 AS two;\n.quit\nSELECT 3;\n")
    assert r.returncode == 2 and "bad_sql" in r.stderr and "Traceback" not in r.stderr
    assert r.stdout.split() == ["n", "12", "two", "2"]


def test_recorder_and_replay_cli_bad_args_exit_2(tmp_path):
    def cli(command, *argv):
        return subprocess.run([sys.executable, "-m", "imrisk.ops.cli", command, *argv], capture_output=True, text=True,
                              timeout=60)
    r = cli("recorder", "--store", str(tmp_path), "--flush-events", "0")
    assert r.returncode == 2 and "--flush-events" in r.stderr
    r = cli("recorder", "--store", str(tmp_path), "--max-segments-per-s", "-1")
    assert r.returncode == 2 and "--max-segments-per-s" in r.stderr and "-1" in r.stderr
    r = cli("recorder", "--store", str(tmp_path), "--mcap-part-mib", "0")
    assert r.returncode == 2 and "--mcap-part-mib" in r.stderr and "0" in r.stderr
    r = cli("recorder", "--store", str(tmp_path), "--mission", "a/b")
    assert r.returncode == 2 and "bad_key" in r.stderr
    r = cli("recorder")
    assert r.returncode == 2 and "--store" in r.stderr
    r = cli("replay", "--store", str(tmp_path), "--mission", "m-1", "--to-bus")
    assert r.returncode == 2 and "no_recording" in r.stderr
    r = cli("replay", "--store", str(tmp_path / "x"), "--mission", "m-1", "--to-bus")
    assert r.returncode == 2 and "no_store" in r.stderr
    r = cli("replay", "--store", str(tmp_path), "--mission", "m-1")
    assert r.returncode == 2 and "--to-bus" in r.stderr
    r = cli("replay", "--store", str(tmp_path), "--mission", "m-1", "--to-bus", "--kinds", "detection,nope")
    assert r.returncode == 2 and "--kinds" in r.stderr and "nope" in r.stderr


def test_close_under_load_stores_every_event_it_accepted(tmp_path, buses):
    """zenoh runs callbacks for samples it had queued even after undeclare returns
    (hundreds under load): close must not accept those after its final flush."""
    import threading
    a, b = buses
    rec = Recorder(a, tmp_path, flush_ms=20).start()
    time.sleep(0.5)
    pub = b.publisher("m-1", "detection", "cam-1")
    d = example_events("m-1")["detection"]
    stop = threading.Event()

    def flood():
        while not stop.is_set():
            pub.put(replace(d, interaction_id=pub.next_seq))
    t = threading.Thread(target=flood)
    t.start()
    try:
        assert _wait(lambda: rec.stats().get("intake.in.detection", 0) > 2000, 20)
        rec.close()
        time.sleep(0.5)  # late callbacks arrive now
    finally:
        stop.set()
        t.join()
    st = rec.stats()
    assert st["pending"] == 0 and st.get("errors", 0) == 0, st
    n = query(connect(tmp_path, dedupe=False), "SELECT count(*) AS n FROM detections").to_pylist()[0]["n"]
    assert n == st["intake.in.detection"], "every accepted event is stored"


def test_an_empty_history_ends_and_no_server_is_not_an_empty_history(tmp_path, buses):
    a, b = buses
    with pytest.raises(StoreError) as e:  # nobody serves history: no end, an error naming the key
        fetch_history(b, "m-1", "detection", timeout_s=2)
    assert e.value.reason == "history_unanswered" and e.value.value == "imrisk/m-1/history/detection/**"
    with Recorder(a, tmp_path):
        time.sleep(0.5)
        assert fetch_history(b, "m-1", "detection", timeout_s=5) == []  # empty, ended
        ends = [r.ok for r in b.session.get("imrisk/m-1/history/detection/**?end=1", timeout=5)]
        assert [str(s.key_expr).rsplit("/", 2)[1] for s in ends] == ["~end"]
        assert ends[0].attachment.to_bytes() == b'{"history_end": 0}' and ends[0].payload.to_bytes() == b""
        (plain,) = list(b.session.get("imrisk/m-1/history/detection", timeout=5))  # z_get: one reply, even empty
        assert plain.ok.payload.to_bytes() == b"" and plain.ok.attachment.to_bytes() == b'{"history_end": 0}'
