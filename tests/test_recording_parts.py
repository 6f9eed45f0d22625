"""Recorder restarts continue the mission's recording in a new part and leave no empty
file (issue #13): a reader sees one timeline across the parts. A long recording is cut
into parts of ``mcap_part_bytes`` the same way (issue #17: the writer's chunk index
stays one part's)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from imrisk.consumers.services.recorder import Recorder
from imrisk.schemas import ConfigError, decode, encode
from imrisk.schemas.testing import example_events, wait_until
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.storage import McapLog, read_mission, recording_paths
from imrisk.storage.check import check_store
from imrisk.storage.mcap_log import in_use, open_next_recording, read_recording
from imrisk.schemas.testing import loopback_endpoint

pytestmark = pytest.mark.integration  # real zenoh sessions

M = "m-parts"


def _incarnation(store, endpoint, first, n, **kw):
    """One recorder run: a fresh publisher (no cache to recover from) sends interactions
    first..first+n-1 (n may be 0); the recorder stores them and closes cleanly."""
    ex = example_events(M)["detection"]
    with Bus.open(BusConfig(listen=(endpoint,)), component="recorder") as a:
        with Recorder(a, store, mission_id=M, flush_ms=10, recover=False, **kw) as rec:
            if n:
                with Bus.open(BusConfig(connect=(endpoint,)), component="cam") as b:
                    pub = b.publisher(M, "detection", f"cam-{first}")

                    def first_arrived():  # re-sent until the subscription matched (each put is a new seq)
                        pub.put(replace(ex, interaction_id=first))
                        return wait_until(lambda: rec.stats().get("received", 0) > 0, 0.2)
                    assert wait_until(first_arrived, 10)
                    for i in range(first + 1, first + n):
                        pub.put(replace(ex, interaction_id=i))
                    assert wait_until(lambda: rec.stats().get("intake.in.detection", 0) >= n, 10), rec.stats()


def test_restarts_continue_the_recording_without_empty_parts_and_read_as_one_timeline(tmp_path, endpoint):
    store = tmp_path / "store"
    _incarnation(store, endpoint, 100, 5)
    _incarnation(store, endpoint, 200, 0)          # a run that records nothing leaves no file
    assert [p.name for p in recording_paths(store, M)] == [f"{M}.mcap"]
    # a recorder killed before its first chunk: a header-only part, its lock gone with it
    crashed = McapLog(store / "recordings" / f"{M}+1.mcap", mission_id=M)
    crashed._f.flush()
    crashed._f.close()
    assert [p.reason for p in check_store(store).problems] == ["empty"]
    _incarnation(store, endpoint, 300, 5)          # removes the empty part, writes the next one
    assert [p.name for p in recording_paths(store, M)] == [f"{M}.mcap", f"{M}+1.mcap"]
    assert check_store(store).ok

    msgs = list(read_mission(store, M))
    times = [m.log_time_ns for m in msgs]
    assert times == sorted(times)                   # one timeline across the parts
    iids = [e.interaction_id for m in msgs for e in decode(m.payload)]
    assert sorted(set(iids)) == [*range(100, 105), *range(300, 305)]
    assert iids.index(300) > max(i for i, v in enumerate(iids) if v < 200)  # part 1 after part 0


def test_a_part_being_written_is_never_tidied_away(tmp_path):
    store = tmp_path / "store"
    live = open_next_recording(store, M)
    assert in_use(live.path)
    other = open_next_recording(store, M)           # e.g. a second recorder of the mission
    assert live.path.exists() and other.path != live.path
    assert check_store(store).ok                    # live parts are not "empty"
    live.close()
    other.close()
    assert recording_paths(store, M) == []          # both closed without a message: gone


def test_a_long_recording_goes_on_in_parts_of_mcap_part_bytes_read_as_one_timeline(tmp_path, endpoint):
    store = tmp_path / "store"
    part = 4 * len(encode([replace(example_events(M)["detection"], interaction_id=1, seq=1)]))  # ~4 payloads
    _incarnation(store, endpoint, 1, 18, mcap_part_bytes=part)
    parts = recording_paths(store, M)
    assert [p.name for p in parts] == [f"{M}.mcap"] + [f"{M}+{k}.mcap" for k in range(1, len(parts))]
    assert len(parts) >= 3
    sizes = [[len(m.payload) for m in read_recording(p)] for p in parts]  # the seeking reader: each part finished
    assert all(sum(s) - s[-1] < part for s in sizes)   # a part takes payloads while it holds less than the bound
    assert all(sum(s) >= part for s in sizes[:-1])     # and ends once it holds the bound
    assert check_store(store).ok
    msgs = list(read_mission(store, M))
    assert sum(map(len, sizes)) == len(msgs)
    times = [m.log_time_ns for m in msgs]
    assert times == sorted(times)                   # one timeline across the parts
    iids = [e.interaction_id for m in msgs for e in decode(m.payload)]
    assert sorted(set(iids)) == list(range(1, 19)) and iids == sorted(iids)


@pytest.mark.parametrize("bad", [0, -1, True, 1.5, "1"])
def test_mcap_part_bytes_must_be_a_positive_int(tmp_path, bad):
    with Bus.open(BusConfig(listen=(loopback_endpoint(),)), component="recorder") as a:
        with pytest.raises(ConfigError) as e:
            Recorder(a, tmp_path / "store", mcap_part_bytes=bad)
    assert e.value.field == "mcap_part_bytes" and repr(bad) in str(e.value)


def test_a_part_that_fails_to_finish_is_counted_and_the_recording_goes_on_in_the_next(tmp_path, endpoint, monkeypatch):
    store = tmp_path / "store"
    part = 4 * len(encode([replace(example_events(M)["detection"], interaction_id=1, seq=1)]))
    real_close, calls = McapLog.close, []

    def close(self):
        calls.append(self.path.name)
        if len(calls) == 1:  # the first part's end: the disk refuses its summary
            raise OSError(28, "No space left on device")
        real_close(self)
    monkeypatch.setattr(McapLog, "close", close)
    ex = example_events(M)["detection"]
    with Bus.open(BusConfig(listen=(endpoint,)), component="recorder") as a:
        with Recorder(a, store, mission_id=M, flush_ms=10, recover=False, mcap_part_bytes=part) as rec:
            with Bus.open(BusConfig(connect=(endpoint,)), component="cam") as b:
                pub = b.publisher(M, "detection", "cam-1")

                def first_arrived():
                    pub.put(replace(ex, interaction_id=1))
                    return wait_until(lambda: rec.stats().get("received", 0) > 0, 0.2)
                assert wait_until(first_arrived, 10)
                for i in range(2, 13):
                    pub.put(replace(ex, interaction_id=i))
                assert wait_until(lambda: rec.stats().get("intake.in.detection", 0) >= 12, 10), rec.stats()
        stats = rec.stats()
    assert calls[0] == f"{M}.mcap" and stats["mcap.part_errors"] == 1 and stats["mcap.parts_ended"] >= 1
    later = [p for p in recording_paths(store, M) if p.name != f"{M}.mcap"]
    assert len(later) >= 2
    got = [e.interaction_id for p in later for m in read_recording(p) for e in decode(m.payload)]
    assert got and got == sorted(got) and got[-1] == 12  # written on after the failure, in order
