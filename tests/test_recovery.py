"""End-to-end repair from the publishers' caches (schemas.recovery), with real zenoh.

zenoh's reliability is per hop: a subscriber that is down, or whose router restarts,
misses what is published meanwhile. These tests show the caches close that hole —
each event arrives exactly once — and say plainly what they cannot do.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace

import pytest

from imrisk.schemas.transport.bus import Bus, BusConfig, PayloadCache
from imrisk.schemas.intake import Intake
from imrisk.schemas.testing import example_events, wait_until

pytestmark = pytest.mark.integration  # real zenoh sessions or processes

M = "m-rec"


def _det(i: int):
    return replace(example_events(M)["detection"], interaction_id=i)


# ------------------------------------------------------------------ pure parts
def test_wanted_is_what_the_intake_has_not_accepted():
    it = Intake(lambda ev, key: None)
    st = f"{M}/detection/p"
    assert it.wanted(st, 1, 5) == ([(1, 5)], 0)  # never seen: all of it
    for seq in (1, 2, 5, 6):  # 3, 4 missing
        it.tracker.offer(st, seq)
    assert it.wanted(st, 1, 9) == ([(3, 4), (7, 9)], 0)
    assert it.wanted(st, 4, 6) == ([(4, 4)], 1)  # seq 3 is no longer cached anywhere
    assert it.wanted(st, 1, 6) == ([(3, 4)], 0)
    it.tracker.offer(st, 3)
    assert it.wanted(st, 1, 7) == ([(4, 4), (7, 7)], 0)
    assert it.wanted(f"{M}/detection/q", 10, 12) == ([(10, 12)], 9)  # 1..9 evicted before we came


def test_payload_cache_is_bounded_in_bytes_and_answers_ranges():
    c = PayloadCache(max_bytes=30)
    for i in range(1, 6):
        c.add(2 * i - 1, 2 * i, bytes([i]) * 10)  # payload i holds seqs 2i-1, 2i
    assert c.head() == {"first": 5, "last": 10, "payloads": 3, "bytes": 30}
    assert c.range(6, 7) == [bytes([3]) * 10, bytes([4]) * 10]
    assert c.range(1, 4) == []
    assert PayloadCache(0).head() is None


# ------------------------------------------------------------------ with zenoh
@pytest.fixture
def router_bus(endpoint):
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="router") as bus:
        yield bus


def _client(endpoint, name):
    return Bus.open(BusConfig(mode="client", connect=(endpoint,)), component=name)


def test_a_late_subscriber_gets_everything_the_cache_holds_exactly_once(router_bus, endpoint):
    with _client(endpoint, "pub") as pb:
        pub = pb.publisher(M, "detection", "perc-1")
        for i in range(1, 41):
            pub.put([_det(i)] if i % 2 else [_det(i)] * 1)
        pub.put([_det(41), _det(42), _det(43)])  # one payload, three events
        got = []
        with _client(endpoint, "sub") as sb:
            sub = sb.subscribe(f"imrisk/{M}/detection/*", lambda ev, k: got.append(ev.seq), recover=True,
                               recover_interval_s=0.2)
            assert wait_until(lambda: len(got) >= 43, 10)
            for i in range(44, 51):
                pub.put(_det(i))
            assert wait_until(lambda: len(got) >= 50, 10)
            time.sleep(0.6)  # more sweeps: nothing arrives twice
            assert sorted(got) == list(range(1, 51))
            assert sub.counters["recovered"] == 43 and sub.counters["duplicates"] == 0


def test_cache_queries_with_bad_parameters_get_an_error_naming_the_field(router_bus, endpoint):
    with _client(endpoint, "pub") as pb, _client(endpoint, "ask") as ask:
        pb.publisher(M, "detection", "perc-1").put(_det(1))
        time.sleep(0.3)
        for sel, field in ((f"imrisk/@cache/{M}/detection/perc-1?from=x", "from"),
                           (f"imrisk/@cache/{M}/detection/perc-1?from=1;to=-3", "to")):
            rs = list(ask.session.get(sel, timeout=3))
            assert [r.ok for r in rs if r.ok] == []
            errs = [r.err.payload.to_string() for r in rs if r.err]
            assert len(errs) == 1 and field in errs[0], errs
        head = [json.loads(r.ok.payload.to_bytes()) for r in ask.session.get(f"imrisk/@cache/{M}/*/*?head", timeout=3) if r.ok]
        assert head == [{"first": 1, "last": 1, "payloads": 1, "bytes": head[0]["bytes"]}]
        # the event space never sees the caches: a wildcard over it matches no cache key
        assert list(ask.session.get(f"imrisk/{M}/*/*", timeout=1)) == []


def test_what_no_cache_holds_any_more_is_counted_not_invented(router_bus, endpoint):
    with _client(endpoint, "pub") as pb:
        pub = pb.publisher(M, "detection", "perc-1")
        pub.cache.max_bytes = 3 * len(pub.put(_det(1)) and pub.cache.range(1, 1)[0])  # about three payloads
        for i in range(2, 11):
            pub.put(_det(i))
        got = []
        with _client(endpoint, "sub") as sb:
            sub = sb.subscribe(f"imrisk/{M}/detection/*", lambda ev, k: got.append(ev.seq), recover=True,
                               recover_interval_s=0.2)
            assert wait_until(lambda: len(got) >= 3 and sub.recovery.unrecoverable, 5)
            time.sleep(0.5)
            assert sorted(got) == [8, 9, 10]
            assert sub.recovery.stats() == {"recovery.unrecoverable": 7}


def test_a_consumer_with_a_backlog_gets_its_gaps_now_and_its_tails_later(router_bus, endpoint):
    """A consumer behind on its own queue already holds every stream's tail: a sweep then
    fetches only the gaps a later event revealed; the tail once the backlog is gone."""
    from imrisk.schemas.transport.recovery import Recovery

    with _client(endpoint, "pub") as pb, _client(endpoint, "sub") as sb:
        pub = pb.publisher(M, "detection", "perc-1")
        for i in range(1, 11):
            pub.put(_det(i))
        got = []
        it = Intake(lambda ev, k: got.append(ev.seq))
        key = pub.key
        for seq in (1, 2, 3, 6):  # 4, 5: a gap; 7..10: the tail (in the backlog, say)
            it.feed(pub.cache.range(seq, seq)[0], key)
        behind = [True]
        rec = Recovery(sb.session, it, f"imrisk/{M}/detection/*", backlog=lambda: behind[0])
        assert wait_until(lambda: rec.heads().get(key) == (1, 10), 5)
        rec.sweep()  # the gap; the tail is not settled yet (it was not held one sweep ago)
        assert sorted(got) == [1, 2, 3, 4, 5, 6]
        rec.sweep()  # the tail is settled now, but the consumer is behind: deferred
        assert sorted(got) == [1, 2, 3, 4, 5, 6] and it.counters["recovery.deferred"] >= 1
        behind[0] = False
        rec.sweep()
        assert sorted(got) == list(range(1, 11)) and it.counters["duplicates"] == 0


def _router(endpoint):
    p = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "router", "--listen", endpoint],
                         stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().startswith("imrisk router")
    return p


@pytest.mark.slow
def test_a_router_restart_loses_nothing_for_subscriber_and_recorder(tmp_path, endpoint):
    from imrisk.consumers.services.recorder import Recorder
    from imrisk.storage import connect, query

    router = _router(endpoint)
    got = []
    try:
        with _client(endpoint, "pub") as pb, _client(endpoint, "sub") as sb, _client(endpoint, "rec") as rb:
            rec = Recorder(rb, tmp_path / "store", flush_ms=50, recover_interval_s=0.3).start()
            sb.subscribe(f"imrisk/{M}/detection/*", lambda ev, k: got.append(ev.seq), recover=True, recover_interval_s=0.3)
            time.sleep(0.5)
            pub = pb.publisher(M, "detection", "perc-1")
            for i in range(1, 101):
                pub.put(_det(i))
                time.sleep(0.002)
                if i == 40:
                    router.send_signal(signal.SIGKILL)
                    router.wait()
                if i == 70:
                    router = _router(endpoint)
            assert wait_until(lambda: len(got) >= 100, 20), len(got)
            rec_ok = wait_until(lambda: rec.stats().get("intake.in.detection", 0) >= 100, 20)
            rec.close()
            assert rec_ok
            time.sleep(0.3)
        assert sorted(got) == list(range(1, 101))
        rows = query(connect(tmp_path / "store", dedupe=False), "SELECT seq FROM detections ORDER BY seq").to_pylist()
        assert [r["seq"] for r in rows] == list(range(1, 101))
    finally:
        router.terminate()
        router.wait(timeout=10)


def test_a_session_keeps_all_its_caches_within_one_budget():
    with Bus.open(BusConfig(), component="budget") as bus:
        bus.cache_budget = 50_000
        pubs = [bus.publisher(M, "detection", f"p{k}") for k in range(3)]
        for i in range(1, 61):
            pubs[0].put(_det(i))
            if i % 3 == 0:
                pubs[1].put(_det(i))
        pubs[2].put(_det(1))
        sizes = [p.cache.bytes for p in pubs]
        assert sum(sizes) <= 50_000
        assert bus.cache_bytes() == sum(sizes) == sum(len(x[2]) for p in pubs for x in p.cache._items) > 0
        assert pubs[2].cache.head()["payloads"] == 1  # the small, new stream kept its payload
        assert pubs[0].cache.head()["last"] == 60  # the newest is always kept


def test_rogue_cache_replies_are_counted_and_rejected_and_good_streams_still_recover(router_bus, endpoint):
    """The cache protocol is a boundary too: fuzzed heads and payloads from a queryable that
    is not an imrisk publisher never crash the subscriber nor reach its handler."""
    import random

    from imrisk.schemas.codec import encode
    rng = random.Random(5)
    good = encode(replace(_det(1), source="evil", seq=1))
    heads = [b"", b"\xff\xfe", b"[]", b"null", b'{"first": "1", "last": 2}', b'{"first": 0, "last": 2}',
             b'{"first": 5, "last": 2}', b'{"first": true, "last": 2}', b'{"first": 1}',
             b'{"first": 1, "last": 99999999999999999999999}']
    heads += [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))) for _ in range(30)]
    bodies = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200))) for _ in range(20)]
    bodies += [good[:k] for k in range(0, len(good), max(1, len(good) // 15))]
    state = {"head": 0}

    evil, evil2 = f"imrisk/@cache/{M}/detection/evil", f"imrisk/@cache/{M}/detection/evil2"

    def rogue(q):
        if q.parameters.get("head") is not None:
            q.reply(evil, heads[state["head"] % len(heads)])
            state["head"] += 1
        else:
            for b in bodies:
                q.reply(evil, b)

    def rogue2(q):  # a valid head, so its garbage bodies are fetched
        if q.parameters.get("head") is not None:
            q.reply(evil2, b'{"first": 1, "last": 3}')
        else:
            state["bodies"] = state.get("bodies", 0) + 1
            for b in bodies:
                q.reply(evil2, b)

    with _client(endpoint, "rogue") as rb, _client(endpoint, "pub") as pb, _client(endpoint, "sub") as sb:
        rb.declare(rb.session.declare_queryable(evil, rogue))
        rb.declare(rb.session.declare_queryable(evil2, rogue2))
        pub = pb.publisher(M, "detection", "perc-1")
        for i in range(1, 6):
            pub.put(_det(i))
        got = []
        sub = sb.subscribe(f"imrisk/{M}/detection/*", lambda ev, k: got.append((ev.source, ev.seq)), recover=True,
                           recover_interval_s=0.1)
        assert wait_until(lambda: state["head"] >= len(heads) and len(got) >= 5 and state.get("bodies"), 20)
        time.sleep(0.3)
        c = sub.counters.snapshot()
    assert sorted(got) == [("perc-1", s) for s in range(1, 6)]  # nothing from the rogue streams
    assert c["recovery.bad_replies"] >= len(heads) - 1  # every malformed head counted (some sweeps repeat)
    assert c["rejects"] >= len(bodies) - 1  # every fetched garbage payload dead-lettered
    assert all(dl.reason for dl in sub.dead_letters)
