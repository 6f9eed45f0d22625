"""Fuzzed payloads: every malformed one is rejected with a typed error, none crashes,
and the intake's counters add up to exactly what was fed."""

from __future__ import annotations

import random

import pyarrow as pa

from imrisk.schemas import SCHEMA_VERSION
from imrisk.schemas import arrow_schema, encode
from imrisk.schemas.codec import to_table
from imrisk.schemas.intake import DEAD_LETTER_PREFIX_BYTES, Admission, Intake
from imrisk.schemas.testing import example_events

N_PER_KIND = 300  # x 8 kinds x 5 mutation families ≈ 12,000 payloads


def _ipc(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as w:
        w.write_table(table)
    return sink.getvalue().to_pybytes()


def _bad_value_payload(rng: random.Random, kind: str) -> bytes:
    """Valid Arrow with the contract schema, but one value out of contract."""
    table = to_table([example_events()[kind]])
    floats = [f.name for f in table.schema if f.type == pa.float64() and not f.nullable]
    ids = ["source", "mission_id"]
    choice = rng.choice(["float", "id", "version"] if floats else ["id", "version"])
    if choice == "float":
        name = rng.choice(floats)
        v = rng.choice([float("nan"), float("inf"), -float("inf")])
        if name.startswith(("sigma_", "fa_distance")) and rng.random() < 0.5:
            v = -1.0 - rng.random()            # σ and distances are >= 0
        elif name.split("_")[-1] in ("qx", "qy", "qz", "qw"):
            v = rng.choice([v, 5.0])           # breaks the unit quaternion
        col = pa.array([v], pa.float64())
    elif choice == "id":
        name = rng.choice(ids)
        col = pa.array([rng.choice(["", "a/b", "x*", "with space", "é", "a" * 65])], pa.string())
    else:
        name = "schema_version"
        col = pa.array([rng.choice([0, 3, 99, 65535])], pa.uint16())
    i = table.schema.get_field_index(name)
    return _ipc(table.set_column(i, table.schema.field(i), col))


def _wrong_schema_payload(rng: random.Random, kind: str) -> bytes:
    table = to_table([example_events()[kind]])
    op = rng.choice(["drop", "retype", "extra", "nometa", "otherkind", "reorder"])
    if op == "drop":
        table = table.drop_columns([rng.choice(table.schema.names)])
    elif op == "retype":
        name = rng.choice([n for n in table.schema.names if table.schema.field(n).type != pa.string()])
        i = table.schema.get_field_index(name)
        table = table.set_column(i, pa.field(name, pa.string()), pa.array(["1"]))
    elif op == "extra":
        table = table.append_column("surprise", pa.array([1]))
    elif op == "nometa":
        table = table.replace_schema_metadata(None)
    elif op == "otherkind":
        other = rng.choice([k for k in example_events() if k != kind])
        table = table.replace_schema_metadata(arrow_schema(other).metadata)
    else:
        names = table.schema.names
        j = rng.randrange(1, len(names))
        order = names[j:] + names[:j]
        table = table.select(order)
    return _ipc(table)


def _truncated(rng: random.Random, good: bytes) -> bytes:
    # the last 8 bytes are the end-of-stream marker: a cut there leaves a complete stream
    return good[: rng.randrange(0, len(good) - 8)]


def _flipped(rng: random.Random, good: bytes) -> bytes:
    b = bytearray(good)
    for _ in range(rng.randint(1, 8)):
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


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
            for family in ("random", "truncate", "schema", "value", "flip"):
                if family == "random":
                    p = rng.randbytes(rng.randrange(0, 2000))
                elif family == "truncate":
                    p = _truncated(rng, good)
                elif family == "schema":
                    p = _wrong_schema_payload(rng, kind)
                elif family == "value":
                    p = _bad_value_payload(rng, kind)
                else:
                    p = _flipped(rng, good)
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
    bad = _ipc(table.set_column(i, table.schema.field(i), pa.array([-0.25])))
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
