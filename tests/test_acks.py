"""Acknowledgements, the pure part (issue #18, `schemas/acks.py`): the ack payload and a
publisher's ledger of what no recorder has acknowledged yet. The bus part (a recorder's
acks, a put the router drops) is tested against the real locked-down router in
tests/test_denials.py."""

from __future__ import annotations

import json

import pytest

from imrisk.schemas.acks import MAX_ACK_RANGES, Ack, AckLedger, encode_ack, parse_ack
from imrisk.schemas.errors import SchemaError
from imrisk.schemas.keys import ack_key, event_key_of_ack

S = "m-1/detection/cam-1"


def test_an_ack_round_trips_and_covers_what_it_says():
    ack = parse_ack(encode_ack(10, [(3, 4), (7, 7)]))
    assert ack == Ack(10, ((3, 4), (7, 7)))
    assert [s for s in range(1, 13) if ack.covers(s)] == [1, 2, 5, 6, 8, 9, 10]


def test_an_ack_with_too_many_missing_ranges_acknowledges_only_below_the_first_unlisted():
    missing = [(2 * i, 2 * i) for i in range(1, MAX_ACK_RANGES + 10)]
    ack = parse_ack(encode_ack(1000, missing))
    assert len(ack.missing) == MAX_ACK_RANGES and ack.last == 2 * (MAX_ACK_RANGES + 1) - 1
    assert not any(ack.covers(s) for s, _ in missing)  # never acknowledges a seq it did not receive


@pytest.mark.parametrize("raw, field", [
    (b"nope", "ack"), (b"[1]", "ack"), (b'{"missing": []}', "last"), (b'{"last": -1}', "last"),
    (b'{"last": true}', "last"), (b'{"last": 5, "missing": [[4, 6]]}', "missing"),
    (b'{"last": 5, "missing": [[3, 2]]}', "missing"), (b'{"last": 5, "missing": [3]}', "missing"),
    (json.dumps({"last": 500, "missing": [[i, i] for i in range(1, MAX_ACK_RANGES + 2)]}).encode(), "missing"),
])
def test_a_bad_ack_is_a_typed_error_naming_the_field(raw, field):
    with pytest.raises(SchemaError) as err:
        parse_ack(raw)
    assert err.value.reason == "bad_ack" and err.value.field == field


def test_the_ledger_reports_what_is_overdue_and_forgets_what_is_acknowledged():
    led = AckLedger()
    for seq in range(1, 6):
        led.sent(S, seq, seq, t=0.1 * seq)  # within merge_s: one range, the first put's time
    led.sent(S, 6, 6, t=20.0)
    assert led.pending(S) == 6
    assert led.overdue(10.0, deadline_s=5.0) == {S: (1, 5, 9.9)}
    led.ack(S, Ack(3))
    assert led.pending(S) == 3 and led.overdue(10.0, 5.0)[S][:2] == (4, 5)
    led.ack(S, Ack(6, ((5, 5),)))  # 5 never arrived
    assert led.pending(S) == 1 and led.overdue(30.0, 5.0)[S][:2] == (5, 5)
    led.ack(S, Ack(6))
    assert led.pending() == 0 and led.overdue(100.0, 5.0) == {}


def test_a_put_keeps_its_own_time_when_the_earlier_ones_are_acknowledged():
    led = AckLedger(merge_s=1.0)
    for seq in range(1, 101):
        led.sent(S, seq, seq, t=float(seq))  # one put a second: never merged across seconds
    led.ack(S, Ack(95))
    assert led.overdue(101.0, deadline_s=10.0) == {}  # 96..100 were put 1..5 s ago


def test_the_ledger_is_bounded_per_stream():
    led = AckLedger(max_ranges=8)
    for seq in range(1, 200, 2):  # every other seq: no two puts consecutive
        led.sent(S, seq, seq, t=float(seq))
    assert len(led._pending[S]) == 8
    assert led.overdue(1000.0, 1.0)[S][:2] == (1, 199)  # the oldest merged, the earliest time kept


def test_ack_keys_mirror_event_keys_outside_the_event_space():
    assert ack_key("imrisk/m-1/detection/cam-1") == "imrisk/@ack/m-1/detection/cam-1"
    assert ack_key("imrisk/*/detection/perception-$*") == "imrisk/@ack/*/detection/perception-$*"
    assert event_key_of_ack("imrisk/@ack/m-1/detection/cam-1") == "imrisk/m-1/detection/cam-1"
    with pytest.raises(SchemaError):
        event_key_of_ack("imrisk/@cache/m-1/detection/cam-1")


def test_a_superseded_put_is_forgotten_and_pending_is_exact():
    led = AckLedger()
    led.sent(S, 1, 5, t=0.0)
    assert led.is_pending(S, 3) and not led.is_pending(S, 6)
    led.forget(S, 3)
    assert not led.is_pending(S, 3) and led.pending(S) == 4
    for seq in (1, 2, 4, 5):
        led.forget(S, seq)
    assert led.pending() == 0 and led.overdue(100.0, 1.0) == {}


@pytest.mark.parametrize("raw, message", [(b"\xff{", "not JSON"), (b"[1, 2]", "must be a JSON object")])
def test_acks_and_cache_heads_reject_what_is_not_a_json_object_naming_their_field(raw, message):
    from imrisk.schemas.transport.recovery import _parse_head
    for parse, reason, field in ((parse_ack, "bad_ack", "ack"), (_parse_head, "bad_head", "head")):
        with pytest.raises(SchemaError) as e:
            parse(raw)
        assert (e.value.reason, e.value.field) == (reason, field) and message in str(e.value)
