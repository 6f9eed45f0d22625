"""Fuzzed payloads: every malformed one is rejected with a typed error, none crashes,
and the intake's counters add up to exactly what was fed."""

from __future__ import annotations

import random

import pyarrow as pa

from imrisk.schemas import encode
from imrisk.schemas.codec import to_table
from imrisk.schemas.intake import DEAD_LETTER_PREFIX_BYTES, Admission, Intake
from imrisk.schemas.testing import example_events

from fuzz_support import FAMILIES, ipc, mutate

N_PER_KIND = 300  # x 8 kinds x 5 mutation families ≈ 12,000 payloads


def test_fuzzed_payloads_are_rejected_with_typed_errors_and_counted():
    rng = random.Random(20261213)
    intake = Intake(component="fuzz", admission=Admission(dead_letter_burst=1e9))  # every reject kept
    accepted = []
    intake.handler = lambda ev, key: accepted.append(ev)
    fed = 0
    must_reject = 0
    flips = 0
    for kind, ev in example_events().items():
        key = f"imrisk/m-test/{kind}/example-1"
        good = encode(ev)
        for _ in range(N_PER_KIND):
            for family in FAMILIES:
                p = mutate(rng, family, kind, good)
                before = intake.counters["rejects"], intake.counters["duplicates"]
                out = intake.feed(p, key)  # must never raise
                fed += 1
                rejected = intake.counters["rejects"] - before[0]
                duplicate = intake.counters["duplicates"] - before[1]
                # every payload is exactly one of: rejected, delivered, or a duplicate
                assert (rejected == 1) + bool(out) + (duplicate > 0 and not out) == 1
                if family == "flip":
                    flips += 1
                    # a flip may land in a value and still give a valid event: then it is
                    # delivered only if it passes the whole contract (re-encodes unchanged)
                    for e in out:
                        encode(e)
                else:
                    must_reject += 1
                    assert rejected == 1 and out == [], (family, kind)
    c = intake.counters.snapshot()
    assert fed >= 10_000
    by_reason = sum(v for k, v in c.items() if k.startswith("rejects."))
    assert by_reason == c["rejects"]
    assert c["rejects"] >= must_reject
    assert c["rejects"] < fed  # flips that stay valid (rare) are delivered, not rejected
    assert len(intake.dead_letters) == min(1000, c["rejects"])
    # dead letters keep a bounded prefix of the payload, its length and hash, and say why
    dl = intake.dead_letters[-1]
    assert dl.reason and dl.message and isinstance(dl.payload, bytes)
    assert len(dl.payload) <= DEAD_LETTER_PREFIX_BYTES and dl.payload_bytes >= len(dl.payload)
    assert len(dl.payload_sha256) == 64


def test_each_rejection_names_field_and_value():
    d = example_events()["detection"]
    table = to_table([d])
    i = table.schema.get_field_index("sigma_pitch_rad")
    bad = ipc(table.set_column(i, table.schema.field(i), pa.array([-0.25])))
    intake = Intake()
    assert intake.feed(bad, "imrisk/m-test/detection/example-1") == []
    dl = intake.dead_letters[0]
    assert (dl.reason, dl.field_name, dl.value) == ("negative_sigma", "sigma_pitch_rad", "-0.25")
    assert intake.counters["rejects.negative_sigma"] == 1


def test_envelope_must_match_its_key():
    good = encode(example_events()["detection"])
    intake = Intake()
    assert intake.feed(good, "imrisk/m-test/detection/someone-else") == []
    assert intake.counters["rejects.key_mismatch"] == 1
    assert intake.feed(good, "imrisk/m-test/outcome/example-1") == []
    assert intake.counters["rejects.unknown_kind"] == 1
    assert len(intake.feed(good, "imrisk/m-test/detection/example-1")) == 1


def test_duplicates_dropped_gaps_reported_late_fill_accepted_once():
    from dataclasses import replace
    d = example_events()["detection"]
    intake = Intake()
    key = "imrisk/m-test/detection/example-1"
    feed = lambda seq: intake.feed(encode(replace(d, seq=seq)), key)
    assert len(feed(1)) == 1 and len(feed(2)) == 1
    assert feed(2) == []                       # duplicate
    assert len(feed(5)) == 1                   # gap 3..4
    assert [(g.expected_seq, g.received_seq) for g in intake.gaps] == [(3, 5)]
    assert len(feed(3)) == 1 and feed(3) == []  # late fill once
    c = intake.counters.snapshot()
    assert c["duplicates"] == 2 and c["gaps"] == 1 and c["missing"] == 2
