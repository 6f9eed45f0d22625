"""Seq integrity and bounded rejects at the intake (pure: no zenoh, no files).

STYLE 14: anything an outsider controls is bounded — seq jumps, payload sizes, rates —
capped, counted and dead-lettered with a reason; missing seqs are kept as ranges.
"""

from __future__ import annotations

import hashlib
import tracemalloc
from dataclasses import replace

import pytest

from imrisk.schemas import encode
from imrisk.schemas.intake import (DEAD_LETTER_PREFIX_BYTES, MAX_SEQ_JUMP, Admission, Intake, SeqRanges, SeqTracker)
from imrisk.schemas.testing import example_events

KEY = "imrisk/m-test/detection/perception-1"


def _det(seq, iid=None, source="perception-1", **kw):
    d = example_events()["detection"]
    return replace(d, source=source, seq=seq, interaction_id=seq if iid is None else iid, **kw)


def _intake(**kw):
    got = []
    it = Intake(lambda ev, key: got.append(ev), component="rec", **kw)
    return it, got


def test_seq_ranges_hold_a_gap_of_2_to_the_62_in_two_ints():
    r = SeqRanges()
    r.add(4, 2**62 - 1)
    assert len(r) == 1 and r.count == 2**62 - 4 and 10**18 in r and 3 not in r
    assert r.discard(10) and list(r) == [(4, 9), (11, 2**62 - 1)]
    assert not r.discard(10)
    r.add(10, 10)
    assert list(r) == [(4, 2**62 - 1)]
    assert r.clip(1, 6) == [(4, 6)] and r.count_below(6) == 2


def test_seq_ranges_are_capped_by_forgetting_the_oldest():
    r = SeqRanges(max_ranges=3)
    forgotten = sum(r.add(a, a) for a in (2, 4, 6, 8))
    assert list(r) == [(4, 4), (6, 6), (8, 8)] and forgotten == 1


def test_a_seq_jump_beyond_the_window_changes_nothing_about_the_stream():
    t = SeqTracker(max_jump=1000)
    s = "m/detection/p"
    assert [t.offer(s, q)[2] for q in (1, 2, 3)] == ["new"] * 3
    before = (dict(t.next_seq), {k: list(v) for k, v in t.missing.items()})
    assert t.offer(s, 2**62) == (False, None, "seq_jump")
    assert (dict(t.next_seq), {k: list(v) for k, v in t.missing.items()}) == before
    assert t.offer(s, 4)[:2] == (True, None)          # the real stream goes on
    assert t.offer(s, 1004) == (True, (5, 1004), "gap")  # an honest gap (within the window) is a gap
    assert t.offer(s, 7)[2] == "fill"


def test_the_default_window_is_honest_and_finite():
    # 2**24 seqs: 4.6 hours of a 1 kHz stream; 2**62 is far beyond it
    assert 3600 * 1000 * 4 < MAX_SEQ_JUMP < 2**62


def test_a_forged_seq_2_to_the_62_detection_is_dead_lettered_with_an_alert_and_later_ones_delivered():
    alerts = []
    it, got = _intake(on_alert=alerts.append)
    for s in range(1, 13):
        it.feed(encode(_det(s)), KEY)
    assert it.feed(encode(_det(2**62, iid=13)), KEY) == []
    for s in range(13, 41):
        it.feed(encode(_det(s)), KEY)
    assert [e.seq for e in got] == list(range(1, 41))
    (dl,) = it.dead_letters
    assert (dl.reason, dl.field_name, dl.value) == ("seq_jump", "seq", str(2**62))
    assert [a.alert_kind for a in alerts] == ["seq_jump"] and alerts[0].mission_id == "m-test"
    assert it.counters["gaps"] == 0 and it.counters["missing"] == 0
    assert it.wanted("m-test/detection/perception-1", 1, 2**62) == ([(41, 40 + MAX_SEQ_JUMP)], 0)


def test_a_cache_claiming_seq_2_to_the_62_is_asked_for_nothing_beyond_the_window():
    it, _ = _intake()
    it.feed(encode(_det(1)), KEY)
    assert it.wanted("m-test/detection/perception-1", 2**62, 2**62) == ([], 0)


def test_the_same_source_and_seq_with_a_different_event_is_a_conflict_not_a_silent_drop():
    alerts = []
    it, got = _intake(on_alert=alerts.append)
    d = _det(1)
    assert len(it.feed(encode(d), KEY)) == 1
    assert it.feed(encode(d), KEY) == []                     # the same event again: a duplicate
    assert it.feed(encode(replace(d, sigma=(0.5,) * 6)), KEY) == []  # a different one: a conflict
    c = it.counters.snapshot()
    assert c["duplicates"] == 1 and c["conflicts"] == 1 and c["rejects.conflict"] == 1
    assert [dl.reason for dl in it.dead_letters] == ["conflict"] and [a.alert_kind for a in alerts] == ["conflict"]
    assert len(got) == 1 and got[0].sigma == d.sigma


def test_a_second_detection_for_an_interaction_from_another_source_is_a_conflict():
    it, got = _intake()
    forged = _det(1, iid=7, source="cam-2", sigma=(0.0,) * 6)
    assert len(it.feed(encode(forged), "imrisk/m-test/detection/cam-2")) == 1  # first: accepted
    real = _det(1, iid=7)
    assert it.feed(encode(real), KEY) == []
    assert it.counters["rejects.conflict"] == 1 and it.dead_letters[-1].reason == "conflict"
    assert "already has a detection from cam-2" in it.dead_letters[-1].message
    # its seq counts as seen: fetched again from a cache it is a plain duplicate, not a new reject
    assert it.feed(encode(real), KEY) == [] and it.counters["rejects.conflict"] == 1
    assert len(it.feed(encode(_det(2, iid=8)), KEY)) == 1  # the stream goes on without a gap
    assert it.counters["gaps"] == 0


def test_dead_letters_keep_a_bounded_prefix_with_length_and_hash():
    it, _ = _intake()
    junk = bytes(range(256)) * 4096  # 1 MiB, not Arrow
    it.feed(junk, KEY)
    (dl,) = it.dead_letters
    assert dl.reason == "not_arrow" and dl.payload == junk[:DEAD_LETTER_PREFIX_BYTES]
    assert dl.payload_bytes == len(junk) and dl.payload_sha256 == hashlib.sha256(junk).hexdigest()
    assert encode(dl)  # a valid v2 event


def test_payloads_over_the_size_limit_are_dropped_unread_and_counted():
    it, _ = _intake(admission=Admission(max_payload_bytes=1000))
    big = encode(_det(1, covariance=None))
    assert len(big) > 1000
    assert it.feed(big, KEY) == []
    c = it.counters.snapshot()
    assert c["dropped.too_large"] == 1 and c["rejects.too_large"] == 1
    assert it.dead_letters[0].payload_bytes == len(big)


def test_a_source_over_its_byte_rate_is_dropped_and_counted_and_others_are_not():
    now = [0.0]
    adm = Admission(bytes_per_s=10_000, burst_bytes=20_000, clock=lambda: now[0])
    it, got = _intake(admission=adm)
    p = encode(_det(1))
    n = 0
    while it.counters["dropped.over_rate"] == 0:
        it.feed(encode(_det(n + 1)), KEY)
        n += 1
    assert n == 20_000 // len(p) + 1 and len(got) == n - 1
    assert len(it.feed(encode(_det(1, iid=500, source="cam-9")), "imrisk/m-test/detection/cam-9")) == 1
    now[0] += 1.0  # refilled: the dropped one (its seq untouched) is accepted when it comes again
    assert len(it.feed(encode(_det(n)), KEY)) == 1


def test_dead_letters_per_source_are_rate_limited_and_the_rest_only_counted():
    now = [0.0]
    it, _ = _intake(admission=Admission(dead_letters_per_s=1, dead_letter_burst=5, clock=lambda: now[0]))
    for _ in range(50):
        it.feed(b"junk" * 100, KEY)
    assert len(it.dead_letters) == 5
    c = it.counters.snapshot()
    assert c["rejects"] == 50 and c["dead_letters_suppressed"] == 45


def test_the_in_memory_dead_letter_list_is_bounded_in_bytes():
    it, _ = _intake(admission=Admission(dead_letter_burst=1e9, burst_bytes=1e12),
                    keep_dead_letter_bytes=10 * DEAD_LETTER_PREFIX_BYTES)
    for i in range(100):
        it.feed(bytes([i]) * (1024 * 1024), KEY)
    assert sum(len(d.payload) for d in it.dead_letters) <= 10 * DEAD_LETTER_PREFIX_BYTES
    assert len(it.dead_letters) == 10 and it.counters["rejects"] == 100


def test_a_flood_of_1_mib_rejects_keeps_the_intake_small():
    """1000 rejected 1 MiB payloads: what the intake keeps is bounded (measured with tracemalloc)."""
    it, _ = _intake()
    junk = [bytes([i % 256]) * (1024 * 1024) for i in range(4)]
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    for i in range(1000):
        it.feed(junk[i % 4], KEY)
    kept = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    c = it.counters.snapshot()  # each one rejected, or dropped unread once the source's byte budget is spent
    assert c["rejects"] + c["dropped.over_rate"] == 1000 and c["dropped.over_rate"] > 0
    assert kept < 2 * 1024 * 1024, kept
