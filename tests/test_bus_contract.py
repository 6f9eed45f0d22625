"""One contract suite for the bus port, run over the in-memory double and over real zenoh
(two sessions on loopback): what a service may rely on when it publishes and subscribes."""

from __future__ import annotations

import contextlib
from dataclasses import replace

import pytest

from imrisk.schemas import SchemaError
from imrisk.schemas.keys import key_matches, mission_events
from imrisk.schemas.memory_bus import MemoryBus
from imrisk.schemas.testing import example_events, wait_until


@contextlib.contextmanager
def _memory(endpoint):
    bus = MemoryBus("contract")
    yield bus, bus


@contextlib.contextmanager
def _zenoh(endpoint):
    from imrisk.schemas.transport.bus import Bus, BusConfig

    with Bus.open(BusConfig(listen=(endpoint,)), "contract-pub") as pub, \
         Bus.open(BusConfig(mode="client", connect=(endpoint,)), "contract-sub") as sub:
        yield pub, sub


def _ready(publisher) -> bool:
    zpub = getattr(publisher, "_pub", None)  # the zenoh publisher: wait until the subscriber is matched
    return zpub is None or zpub.matching_status.matching


@pytest.fixture(params=["memory", pytest.param("zenoh", marks=pytest.mark.integration)])
def buses(request):
    from imrisk.schemas.testing import loopback_endpoint

    with (_memory if request.param == "memory" else _zenoh)(loopback_endpoint()) as pair:
        yield pair


def _det(i):
    return replace(example_events("m-1")["detection"], interaction_id=i)


def test_published_events_arrive_once_in_order_stamped(buses):
    pub_bus, sub_bus = buses
    sub = sub_bus.subscribe(mission_events("m-1", "detection"))
    pub = pub_bus.publisher("m-1", "detection", "cam-1")
    assert wait_until(lambda: _ready(pub))
    sent = [*pub.put([_det(1), _det(2)]), *pub.put(_det(3))]
    assert [(e.source, e.seq, e.mission_id) for e in sent] == [("cam-1", 1, "m-1"), ("cam-1", 2, "m-1"), ("cam-1", 3, "m-1")]
    got = []
    assert wait_until(lambda: got.extend(sub.queue.get_nowait() for _ in range(sub.queue.qsize())) or len(got) >= 3)
    assert [e for e, _ in got] == sent
    assert {k for _, k in got} == {"imrisk/m-1/detection/cam-1"}
    assert sub.counters["duplicates"] == 0 and sub.counters["gaps"] == 0


def test_a_subscriber_sees_only_its_key_expression(buses):
    pub_bus, sub_bus = buses
    sub = sub_bus.subscribe(mission_events("m-1", "detection"))
    other = sub_bus.subscribe(mission_events(None, None))
    pubs = [pub_bus.publisher("m-2", "detection", "cam-1"), pub_bus.publisher("m-1", "outcome", "sim-1"),
            pub_bus.publisher("m-1", "detection", "cam-1")]
    assert wait_until(lambda: all(_ready(p) for p in pubs))
    pubs[0].put(replace(_det(1), mission_id="m-2"))
    pubs[1].put(example_events("m-1")["outcome"])
    pubs[2].put(_det(1))
    assert wait_until(lambda: other.queue.qsize() == 3)
    assert wait_until(lambda: sub.queue.qsize() == 1)
    assert sub.queue.get_nowait()[1] == "imrisk/m-1/detection/cam-1"


def test_one_publisher_per_stream_so_seqs_keep_counting(buses):
    pub_bus, _ = buses
    a = pub_bus.publisher("m-1", "detection", "cam-1")
    assert pub_bus.publisher("m-1", "detection", "cam-1") is a
    a.put(_det(1))
    assert pub_bus.publisher("m-1", "detection", "cam-1").put(_det(2))[0].seq == 2


def test_an_invalid_event_is_refused_before_anything_is_sent(buses):
    pub_bus, sub_bus = buses
    sub = sub_bus.subscribe(mission_events("m-1", None))
    pub = pub_bus.publisher("m-1", "detection", "cam-1")
    with pytest.raises(SchemaError):
        pub.put(example_events("m-1")["outcome"])  # wrong kind for this stream
    with pytest.raises(SchemaError):
        pub.put(replace(_det(1), sigma=(0.01, -1.0, 0.0, 0.0, 0.0, 0.0)))  # a negative σ
    assert wait_until(lambda: _ready(pub))
    assert pub.put(_det(1))[0].seq == 1  # no seq was used by the refused puts
    assert wait_until(lambda: sub.queue.qsize() == 1)


def test_a_queryable_answers_every_asker_and_an_error_reaches_the_asker_typed(buses):
    from imrisk.schemas.errors import ImriskError
    server, client = buses

    def respond(payload: bytes) -> bytes:
        if payload == b"bad":
            raise SchemaError("refused", reason="not_arrow", field="payload", value=payload)
        return payload[::-1]
    server.answer("imrisk/m-1/rank", respond, "rank")
    assert wait_until(lambda: client.ask("imrisk/m-1/rank", b"abc") == [b"cba"], timeout=30)
    assert client.ask("imrisk/*/rank", b"xy") == [b"yx"]
    with pytest.raises(ImriskError) as e:
        client.ask("imrisk/m-1/rank", b"bad")
    assert "not_arrow" in str(e.value) and "payload" in str(e.value)


def test_key_matches_follows_zenoh_wildcards():
    assert key_matches("imrisk/*/detection/*", "imrisk/m-1/detection/cam-1")
    assert key_matches("imrisk/**", "imrisk/m-1/detection/cam-1")
    assert key_matches("imrisk/m-1/**", "imrisk/m-1")
    assert not key_matches("imrisk/*/detection/*", "imrisk/m-1/outcome/cam-1")
    assert not key_matches("imrisk/*/detection", "imrisk/m-1/detection/cam-1")
    assert not key_matches("imrisk/**", "imrisk/@cache/m-1/detection/cam-1")  # verbatim chunks
    assert key_matches("imrisk/@cache/**", "imrisk/@cache/m-1/detection/cam-1")
