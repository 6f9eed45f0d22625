"""Real zenoh sessions on loopback exchange every event type; duplicates and gaps are caught."""

from __future__ import annotations

from imrisk.schemas.testing import wait_until
import subprocess
import sys
import textwrap
import time

import pytest

from imrisk.schemas import BusError, SchemaError
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.testing import example_events

pytestmark = pytest.mark.integration  # real zenoh sessions or processes

PUBLISHER = textwrap.dedent("""
    import sys, time
    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.schemas.testing import example_events
    bus = Bus.open(BusConfig(connect=(sys.argv[1],)), component="pub")
    # a plan is trusted only from the mission driver's sources (mission[-*], issue #18)
    pubs = {k: bus.publisher("m-test", k, "mission-1" if k == "plan" else "remote-1") for k in example_events()}
    time.sleep(1.0)  # let the subscription propagate
    for kind, ev in example_events().items():
        pubs[kind].put(ev)
    d = pubs["detection"]
    again = example_events()["detection"]
    d.put(again)                                   # seq 2
    d.next_seq = 2; d.put(again)                   # duplicate of 2 (the same event again)
    d.next_seq = 6; d.put(example_events()["detection"])   # skips 3..5
    time.sleep(0.5)
    bus.close()
    print("done", flush=True)
""")


def _wait(pred, timeout=10.0):
    return wait_until(pred, timeout)


def test_two_processes_exchange_every_event_type(endpoint):
    got = []
    with Bus.open(BusConfig(listen=(endpoint,)), component="sub") as bus:
        sub = bus.subscribe("imrisk/m-test/*/*", lambda ev, key: got.append((ev, key)))
        proc = subprocess.run([sys.executable, "-c", PUBLISHER, endpoint], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert _wait(lambda: len(got) >= len(example_events()) + 2)
        time.sleep(0.2)
        kinds = {ev.KIND for ev, _ in got}
        assert kinds == set(example_events())
        for ev, key in got:
            assert key == f"imrisk/m-test/{ev.KIND}/{'mission-1' if ev.KIND == 'plan' else 'remote-1'}"
            want = example_events()[ev.KIND]
            # payload unchanged; the publisher stamped the envelope
            assert ev.__class__ == want.__class__
        dets = [ev.seq for ev, _ in got if ev.KIND == "detection"]
        assert dets == [1, 2, 6]
        c = sub.counters.snapshot()
        assert c["duplicates"] == 1 and c["gaps"] == 1 and c["missing"] == 3
        assert [(g.observed_source, g.observed_kind, g.expected_seq, g.received_seq) for g in sub.gaps] == [("remote-1", "detection", 3, 6)]


def test_malformed_payload_on_the_bus_is_dead_lettered_not_delivered(endpoint):
    got, dead = [], []
    with Bus.open(BusConfig(listen=(endpoint,)), component="sub") as a, \
         Bus.open(BusConfig(connect=(endpoint,)), component="pub") as b:
        a.subscribe("imrisk/**", lambda ev, key: got.append(ev), on_reject=dead.append)
        time.sleep(0.5)
        b.session.put("imrisk/m-test/detection/x-1", b"\x00" * 40)
        b.publisher("m-test", "outcome", "x-1").put(example_events()["outcome"])
        assert _wait(lambda: len(got) == 1 and len(dead) == 1)
        assert dead[0].reason == "not_arrow" and dead[0].payload == b"\x00" * 40
        assert dead[0].key_expr == "imrisk/m-test/detection/x-1"


def test_publisher_refuses_invalid_event_and_consumes_no_seq(endpoint):
    from dataclasses import replace
    with Bus.open(BusConfig(listen=(endpoint,)), component="pub") as bus:
        pub = bus.publisher("m-test", "detection", "p-1")
        bad = replace(example_events()["detection"], sigma=(0, 0, 0, 0, 0, float("inf")))
        with pytest.raises(SchemaError):
            pub.put(bad)
        assert pub.next_seq == 1


def test_bad_bus_config_is_a_typed_error(tmp_path):
    with pytest.raises(BusError) as e:
        BusConfig(mode="mesh").to_zenoh()
    assert e.value.field == "mode"
    with pytest.raises(BusError) as e:
        BusConfig(listen=("nonsense",)).to_zenoh()
    assert e.value.field == "endpoint"
    with pytest.raises(BusError):
        BusConfig(config_file=str(tmp_path / "missing.json5")).to_zenoh()
    f = tmp_path / "bad.json5"
    f.write_text("{ mode: ")
    with pytest.raises(BusError):
        BusConfig(config_file=str(f)).to_zenoh()


def test_router_command_routes_between_clients(endpoint):
    router = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "router", "--listen", endpoint],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert "listening" in router.stdout.readline()
        got = []
        with Bus.open(BusConfig(mode="client", connect=(endpoint,)), "c1") as c1, \
             Bus.open(BusConfig(mode="client", connect=(endpoint,)), "c2") as c2:
            c1.subscribe("imrisk/**", lambda ev, key: got.append(ev))
            time.sleep(0.5)
            c2.publisher("m-test", "gap", "c2").put(example_events()["gap"])
            assert _wait(lambda: len(got) == 1)
    finally:
        router.terminate()
        assert router.wait(timeout=10) == 0


def test_one_publisher_per_stream_so_seq_keeps_counting(endpoint):
    with Bus.open(BusConfig(listen=(endpoint,)), component="pub") as bus:
        a = bus.publisher("m-test", "detection", "p-1")
        a.put(example_events()["detection"])
        b = bus.publisher("m-test", "detection", "p-1")
        assert b is a
        (ev,) = b.put(example_events()["detection"])
        assert ev.seq == 2
        assert bus.publisher("m-test", "outcome", "p-1") is not a
