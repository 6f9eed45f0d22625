"""The one-event fast paths (`onerow`) agree with codec's reference path, both ways:
`encode` writes `encode_reference`'s bytes or raises its error (reason, field, value,
message), and `decode` returns `decode_reference`'s events or raises its error — on the
example events, the fuzz families of tests/test_schemas_fuzz.py, bit flips of random
payloads and random events of every kind, valid and not."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import numpy as np
import pytest

from imrisk.schemas import SchemaError, codec, onerow
from imrisk.schemas.codec import decode, decode_one, decode_reference, encode, encode_reference
from imrisk.schemas.events import TWIN_STATUSES, Pose
from imrisk.schemas.testing import example_events
from imrisk.schemas.vocabulary import FAILURE_MODES

from fuzz_support import FAMILIES, flipped, mutate

FLAT_KINDS = [k for k in example_events() if k != "trajectory"]
ID_CHARS = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-"


def _outcome(fn, *args):
    """What a call gives: ("ok", value) or ("err", the error's type, reason, field, value, message)."""
    try:
        return ("ok", fn(*args))
    except SchemaError as err:
        return ("err", "SchemaError", err.reason, err.field, repr(err.value), str(err))
    except Exception as exc:  # the reference path's own failure, if any, must be the same too
        return ("err", type(exc).__name__, str(exc))


# ----------------------------------------------------------------------------- random events

def _id(rng: random.Random, bad: bool) -> str:
    if bad and rng.random() < 0.1:
        return rng.choice(["", "a b", "x/y", "é", "a" * 65, "pump\n", "ok,ok"])
    return "".join(rng.choice(ID_CHARS) for _ in range(rng.choice([1, 3, 9, 20, 64])))


def _text(rng: random.Random, bad: bool) -> str:
    if bad and rng.random() < 0.03:
        return "bad \ud800 surrogate"
    return rng.choice(["", "a", "sampled", "p_failure 0.30 < 0.40", "ünïcødé ✓ 漢字", "x" * rng.randrange(0, 300)])


def _float(rng: random.Random, check: str | None, bad: bool):
    r = rng.random()
    if bad and r < 0.04:
        return rng.choice([math.nan, math.inf, -math.inf])
    if bad and r < 0.08:
        return -rng.random() - 1e-300 if check in ("sigma", "nonneg") else (1.0 + 1e-12 if check == "prob" else -5.0)
    if bad and r < 0.11:
        return rng.choice([0, 1, np.float64(0.5), True, 2**60])  # types Arrow converts (or refuses)
    if check == "prob":
        return rng.choice([0.0, 1.0, rng.random()])
    if check in ("sigma", "nonneg"):
        return rng.choice([0.0, -0.0, rng.random() * 10 ** rng.randrange(-6, 6)])
    return rng.uniform(-1e6, 1e6)


def _int(rng: random.Random, lo: int, hi: int, bad: bool):
    if bad and rng.random() < 0.04:
        return rng.choice([lo - 1, hi + 1, 1.5, None])
    return rng.choice([lo, hi, rng.randrange(lo, hi + 1)])


def _pose(rng: random.Random, nullable: bool, bad: bool):
    if nullable and rng.random() < 0.3:
        return None
    q = np.array([rng.gauss(0, 1) for _ in range(4)])
    q = q / np.linalg.norm(q)
    vals = [rng.uniform(-2, 2) for _ in range(3)] + [float(x) for x in q]
    if bad and rng.random() < 0.08:
        vals[6] += rng.choice([1e-3, 1e-7, 2e-6, math.nan])  # inside or outside QUAT_TOL
    if rng.random() < 0.05:
        return Pose(0.8, 0.05, 0.02, 0, 1, 0, 0)  # ints in a float column (as in example_events)
    return Pose(*vals)


def _cov(rng: random.Random, bad: bool):
    r = rng.random()
    if r < 0.3:
        return None
    scale = 10 ** rng.randrange(-8, 4)
    a = np.array([[rng.gauss(0, 1) for _ in range(6)] for _ in range(6)]) * scale
    c = a @ a.T
    vals = [float(x) for x in c.ravel()]
    if bad and r < 0.45:
        i, j = rng.sample(range(6), 2)
        tol = 1e-9 * max(1.0, max(abs(x) for x in vals))
        vals[6 * i + j] += tol * rng.choice([0.5, 1.0, 1.5, 3.0])  # either side of the symmetry tolerance
    elif bad and r < 0.5:
        vals[rng.choice([0, 7, 14, 21, 28, 35])] = -1.0
    elif bad and r < 0.55:
        vals[rng.randrange(36)] = rng.choice([math.nan, math.inf])
    elif bad and r < 0.58:
        return rng.choice([tuple(vals[:35]), vals, np.array(vals)])
    return tuple(vals)


_INT_RANGE = {codec.U64: (0, 2**64 - 1), codec.I64: (-2**63, 2**63 - 1), codec.U32: (0, 2**32 - 1),
              codec.U16: (0, 2**16 - 1)}


def random_event(rng: random.Random, kind: str, bad: bool = False):
    """A random event of `kind` built from its columns; with ``bad``, sometimes out of contract."""
    ev = example_events()[kind]
    kw = {}
    for p in codec._PARTS[kind]:
        c = p.cols[0]
        if p.shape == "pose":
            kw[p.attr] = _pose(rng, c.nullable, bad)
        elif p.shape == "sigma":
            s = tuple(_float(rng, "sigma", bad) for _ in range(6))
            kw[p.attr] = list(s) if bad and rng.random() < 0.03 else s
        elif p.attr == "covariance":
            kw[p.attr] = _cov(rng, bad)
        elif c.nullable and rng.random() < 0.3:
            kw[p.attr] = None
        elif p.attr == "schema_version":
            kw[p.attr] = rng.choice([2] * 8 + [1, 0, 3]) if bad else 2
        elif c.check == "id":
            kw[p.attr] = _id(rng, bad)
        elif c.check == "id_list":
            kw[p.attr] = ",".join(_id(rng, bad) for _ in range(rng.choice([0, 1, 3, 64 if bad else 2])))
        elif c.check == "failure_mode":
            kw[p.attr] = rng.choice(FAILURE_MODES + (("exploded",) if bad else ()))
        elif c.check == "twin_status":
            kw[p.attr] = rng.choice(TWIN_STATUSES)
        elif c.type == codec.F64:
            kw[p.attr] = _float(rng, c.check, bad)
        elif c.type in _INT_RANGE:
            kw[p.attr] = _int(rng, *_INT_RANGE[c.type], bad)
        elif c.type == codec.BOOL:
            kw[p.attr] = rng.random() < 0.5 if not (bad and rng.random() < 0.05) else 1
        elif c.type == codec.BIN:
            kw[p.attr] = rng.randbytes(rng.choice([0, 1, 7, 256]))
        else:
            kw[p.attr] = _text(rng, bad)
    if kind == "twin" and not bad:  # a twin is ok with 1 <= n_success... n_sims, unavailable with none
        n = rng.randrange(0, 64)
        kw.update(n_sims=n, n_success=rng.randrange(0, n + 1), status="ok" if n else "unavailable")
    return replace(ev, **kw)


# ----------------------------------------------------------------------------- the tests

def test_every_flat_kind_has_a_fast_path_and_trajectory_keeps_the_reference():
    assert all(onerow.supports(k) for k in FLAT_KINDS)
    assert not onerow.supports("trajectory")


@pytest.mark.parametrize("kind", list(example_events()))
def test_example_events_encode_to_the_reference_bytes_and_decode_equal(kind):
    ev = example_events()[kind]
    p = encode_reference(ev)
    assert encode(ev) == p
    assert decode(p) == decode_reference(p) == [ev]
    assert decode_one(p) == ev


def test_random_valid_events_of_every_kind_take_the_fast_path_and_agree_both_ways():
    rng = random.Random(20261222)
    fast_enc = fast_dec = n = 0
    for _ in range(300):
        for kind in FLAT_KINDS:
            ev = random_event(rng, kind)
            want = _outcome(encode_reference, ev)
            assert _outcome(encode, ev) == want, kind
            assert want[0] == "ok", (kind, want)
            n += 1
            fast_enc += onerow.encode_one(ev) is not None
            p = want[1]
            assert _outcome(decode_reference, p, kind) == ("ok", [ev]), kind
            assert _outcome(decode, p, kind) == ("ok", [ev]), kind
            fast_dec += onerow.decode_one_fast(p, kind) is not None
    assert fast_enc > 0.9 * n and fast_dec > 0.9 * n  # the fast paths did answer


def test_random_events_out_of_contract_get_the_reference_error_or_bytes():
    rng = random.Random(17)
    errors = oks = 0
    reasons = set()
    for _ in range(600):
        for kind in FLAT_KINDS:
            ev = random_event(rng, kind, bad=True)
            want = _outcome(encode_reference, ev)
            assert _outcome(encode, ev) == want, (kind, ev)
            if want[0] == "err":
                errors += 1
                reasons.add(want[2])
            else:
                oks += 1
                assert _outcome(decode, want[1]) == _outcome(decode_reference, want[1])
    assert errors > 500 and oks > 500
    assert {"non_finite", "negative_sigma", "out_of_range", "bad_key", "non_unit_quaternion", "not_symmetric",
            "wrong_type", "unknown_version", "null"} <= reasons


def test_fuzz_families_and_flips_decode_to_the_reference_verdict():
    rng = random.Random(20261213)
    n_err = n_ok = 0
    kinds = list(example_events())
    for kind, ev in example_events().items():
        goods = [encode(ev)] + [encode(random_event(rng, kind)) for _ in range(20)] if kind != "trajectory" else [encode(ev)]
        for _ in range(120):
            good = rng.choice(goods)
            for family in (*FAMILIES, "flip_random"):
                p = flipped(rng, good) if family == "flip_random" else mutate(rng, family, kind, good)
                expect = kind if rng.random() < 0.9 else rng.choice(kinds)  # sometimes misrouted
                for k in (expect, None):
                    want = _outcome(decode_reference, p, k)
                    assert _outcome(decode, p, k) == want, (kind, family)
                    one = _outcome(decode_one, p, k)
                    assert one == (("ok", want[1][0]) if want[0] == "ok" and len(want[1]) == 1 else one) if want[0] == "ok" \
                        else one == want
                    n_err += want[0] == "err"
                    n_ok += want[0] == "ok"
    assert n_err > 5000 and n_ok > 100


def test_the_covariance_rule_is_codecs_to_the_last_bit_of_the_tolerance():
    d = example_events()["detection"]
    base = [float(i == j) * 2.0 for i in range(6) for j in range(6)]
    tol = 1e-9 * 2.0
    for delta in (0.0, tol / 2, tol, math.nextafter(tol, 1.0), 2 * tol, -tol, -math.nextafter(tol, 1.0)):
        cov = list(base)
        cov[1] += delta
        ev = replace(d, covariance=tuple(cov))
        assert _outcome(encode, ev) == _outcome(encode_reference, ev), delta


def _body_span(p: bytes) -> tuple[int, int]:
    """(start, end) of the one batch message's body in a one-event payload."""
    n = 8 + int.from_bytes(p[4:8], "little")
    b0 = n + 8 + int.from_bytes(p[n + 4:n + 8], "little")
    return b0, len(p) - 8


def test_trusted_metadata_skips_arrow_and_keeps_the_reference_verdict_for_every_corrupted_body_byte(monkeypatch):
    """Once Arrow has judged a batch metadata, payloads with the same metadata are read
    without it (`onerow._TRUSTED`); every corruption Arrow would catch in such a body (a
    null's bits, a null string's offsets, string offsets, UTF-8) must still get the
    reference path's verdict. Every body byte of events with null strings, null poses, a
    null and a present covariance, set to 0x00, 0xFF, 0x80 and flipped in its low bit."""
    import pyarrow as pa

    rng = random.Random(4)
    monkeypatch.setattr(onerow, "_TRUSTED", {})  # a fresh cache: earlier tests' random metadata fills it
    calls = []
    real = pa.ipc.read_message
    monkeypatch.setattr(pa.ipc, "read_message", lambda *a: (calls.append(1), real(*a))[1])
    n_err = n_ok = 0
    for kind in FLAT_KINDS:
        for _ in range(2):
            ev = random_event(rng, kind)
            p = encode(ev)
            assert decode_one(p) == ev  # seeds the trust (Arrow judged it)
            calls.clear()
            assert onerow.decode_one_fast(p, kind) == ev
            assert not calls, kind  # the trusted path: Arrow was not asked
            b0, b1 = _body_span(p)
            for i in range(b0, b1):
                for v in {0x00, 0xFF, 0x80, p[i] ^ 1}:
                    q = p[:i] + bytes([v]) + p[i + 1:]
                    want = _outcome(decode_reference, q, kind)
                    assert _outcome(decode, q, kind) == want, (kind, i, v)
                    n_err += want[0] == "err"
                    n_ok += want[0] == "ok"
    assert n_err > 1000 and n_ok > 1000


def test_a_trusted_metadata_does_not_carry_over_to_another_kind_or_a_longer_body():
    d = example_events()["detection"]
    p = encode(d)
    assert decode_one(p) == d
    b0, b1 = _body_span(p)
    longer = p[:b1] + bytes(8) + p[b1:]  # 8 bytes more than the metadata's body length
    assert _outcome(decode, longer) == _outcome(decode_reference, longer)
    assert all(k[0] == onerow._BY_PREFIX[encode(example_events()[k[0]])[:8 + int.from_bytes(
        encode(example_events()[k[0]])[4:8], "little")]].kind for k in onerow._TRUSTED)


def test_the_metadata_caches_keep_the_newest_when_full(monkeypatch):
    monkeypatch.setattr(onerow, "MAX_LAYOUTS", 4)
    monkeypatch.setattr(onerow, "_TRUSTED", {})
    monkeypatch.setattr(onerow, "_LAYOUTS", {})
    d = example_events()["detection"]
    for n in range(1, 8):  # frame ids of 7 lengths: 7 batch metadata
        ev = replace(d, frame_id="f" * n)
        p = encode(ev)
        assert decode_one(p) == ev
        assert len(onerow._TRUSTED) <= 4 and len(onerow._LAYOUTS) <= 4
    b0 = _body_span(p)[0]
    n0 = 8 + int.from_bytes(p[4:8], "little")
    assert ("detection", p[n0 + 8:b0]) in onerow._TRUSTED  # the newest is kept


def test_a_remembered_message_layout_writes_the_reference_bytes():
    """After the first event of a layout (its nulls and string lengths), `encode_one`
    packs the body from a template: the bytes must stay the reference path's."""
    rng = random.Random(11)
    used = 0
    for kind in FLAT_KINDS:
        pl = onerow._plan(kind)
        for _ in range(40):
            ev = random_event(rng, kind)
            for seq in (1, 2**40, 7):  # the same layout, other values
                e = replace(ev, seq=seq)
                assert encode(e) == encode_reference(e), kind
        used += len(pl.templates)
        assert 0 < len(pl.templates) <= onerow.MAX_TEMPLATES
    assert used >= len(FLAT_KINDS)


def test_a_batch_decoders_arrow_read_seeds_the_trust_and_feed_many_then_reads_without_arrow(monkeypatch):
    """A recorder sees batches: `columnar.decode_many`'s own Arrow read of a one-row
    payload seeds `onerow._TRUSTED`, so the next such payloads take `decode_trusted`."""
    from imrisk.schemas.batch_intake import feed_many
    from imrisk.schemas.columnar import decode_many
    from imrisk.schemas.intake import Intake

    monkeypatch.setattr(onerow, "_TRUSTED", {})
    d = example_events("m-t")["detection"]
    evs = [replace(d, source="cam-1", seq=i, interaction_id=i) for i in range(1, 9)]
    ps = [encode(e) for e in evs]
    assert onerow.decode_trusted(ps[0], "detection") is None  # not judged yet
    assert decode_many(ps[:4], ["detection"] * 4).fallbacks == 0
    assert [onerow.decode_trusted(p, "detection") for p in ps] == evs
    fed = feed_many(Intake(lambda e, k: None, component="t"), [(p, "imrisk/m-t/detection/cam-1") for p in ps])
    assert [e for e, _ in fed.events] == evs and fed.loose == evs and fed.tables == {}


def _bad_row_payload(rng: random.Random, kind: str, events: list) -> bytes:
    """Valid Arrow of several rows with the contract schema, one value of one row out of contract."""
    import pyarrow as pa

    from fuzz_support import ipc

    table = codec.to_table(events)
    r = rng.randrange(table.num_rows)
    floats = [f.name for f in table.schema if f.type == pa.float64()]
    name = rng.choice(floats + ["source", "mission_id", "schema_version"])
    col = table.column(name).to_pylist()
    if name == "schema_version":
        col[r] = rng.choice([0, 3, 99])
    elif name in ("source", "mission_id"):
        col[r] = rng.choice(["", "a/b", "with space", "a" * 65])
    else:
        col[r] = rng.choice([math.nan, math.inf, -1.0, None, 5.0])
    i = table.schema.get_field_index(name)
    return ipc(table.set_column(i, table.schema.field(i), pa.array(col, table.schema.field(i).type)))


def test_several_events_decode_column_by_column_to_the_reference_verdict():
    """`decode_rows_fast`: random valid payloads of 2-40 rows decode to the reference's events
    (and take the fast path); one bad value in one row, a null inside a covariance, bit flips
    and truncations get the reference's error (reason, field, value, message) or events."""
    rng = random.Random(20261222)
    fast = n = n_err = 0
    for _ in range(40):
        for kind in FLAT_KINDS:
            evs = [random_event(rng, kind) for _ in range(rng.randrange(2, 41))]
            good = encode_reference(evs)
            assert encode(evs) == good
            assert _outcome(decode, good, kind) == _outcome(decode_reference, good, kind) == ("ok", evs), kind
            got = onerow.decode_rows_fast(good, kind)
            fast += got is not None
            n += 1
            assert got is None or got == evs
            for p in (_bad_row_payload(rng, kind, evs), flipped(rng, good), flipped(rng, good),
                      good[: rng.randrange(16, len(good))]):
                for k in (kind, None):
                    want = _outcome(decode_reference, p, k)
                    assert _outcome(decode, p, k) == want, kind
                    n_err += want[0] == "err"
    assert fast == n and n_err > 1500
    d = example_events()["detection"]
    cov = [float(i == j) for i in range(6) for j in range(6)]
    import pyarrow as pa

    from fuzz_support import ipc
    table = codec.to_table([replace(d, seq=1, covariance=tuple(cov)), replace(d, seq=2, covariance=tuple(cov))])
    i = table.schema.get_field_index("covariance")
    f = table.schema.field(i)
    holed = pa.array([cov, cov[:7] + [None] + cov[8:]], f.type)
    p = ipc(table.set_column(i, f, holed))
    assert onerow.decode_rows_fast(p) is None
    assert _outcome(decode, p) == _outcome(decode_reference, p) and _outcome(decode, p)[0] == "err"


def test_the_written_out_constructors_make_what_the_loop_makes():
    rng = random.Random(5)
    for kind in FLAT_KINDS:
        pl = onerow._plan(kind)
        for _ in range(50):
            ev = random_event(rng, kind)
            vals = onerow._values(pl, ev)
            assert vals is not None
            assert onerow._event(pl, vals) == onerow._event_by_loop(pl, vals) == ev


def test_the_written_out_value_readers_read_what_the_loop_reads():
    """`_values` (written out per kind) against `_values_by_loop` on events in and out of
    contract: wrong pose and sigma types, lists for tuples, ints in float columns."""
    rng = random.Random(11)
    nones = 0
    for _ in range(200):
        for kind in FLAT_KINDS:
            pl = onerow._plan(kind)
            ev = random_event(rng, kind, bad=rng.random() < 0.7)
            got, want = onerow._values(pl, ev), onerow._values_by_loop(pl, ev)
            assert got == want and [type(v) for v in got or ()] == [type(v) for v in want or ()], (kind, ev)
            nones += got is None
    assert nones > 20  # the refusals were exercised


def test_columns_of_the_current_contract_become_the_events_codec_makes():
    from imrisk.schemas.columnar import events_of

    rng = random.Random(6)
    for kind in FLAT_KINDS:
        evs = [random_event(rng, kind) for _ in range(30)]
        t = codec.to_table(evs)
        names = t.schema.names
        by_dict = [codec._event(kind, codec._PARTS[kind], dict(zip(names, vals)))
                   for vals in zip(*[c.to_pylist() for c in t.columns])]
        assert events_of(t, kind) == by_dict == evs
        assert onerow.events_from_columns(kind, names[:-1], [c.to_pylist() for c in t.columns][:-1]) is None


def test_a_rows_digest_from_its_columns_is_its_events_digest():
    """An intake remembers a digest per accepted row to tell a conflicting duplicate: read from
    the columns (the recorder makes no event of a row) it must be the digest of the event
    any one-by-one path makes of that row, and differ when any value differs."""
    rng = random.Random(7)
    for kind in FLAT_KINDS:
        evs = [random_event(rng, kind) for _ in range(30)]
        t = codec.to_table(evs)
        cols = onerow.columns_of(kind, t.schema.names, [c.to_pylist() for c in t.columns])
        assert onerow.digests_of_columns(kind, cols) == [onerow.digest(e) for e in evs]
        assert [onerow.event_of_row(kind, cols, r) for r in range(len(evs))] == evs
        for e in evs[:5]:  # one value changed: another digest; the one-event decode: the same
            other = replace(e, seq=e.seq + 1)
            assert onerow.digest(other) != onerow.digest(e)
            assert onerow.digest(decode(encode(e))[0]) == onerow.digest(e)
            row = onerow.trusted_row(encode(e), kind)  # trusted once decode has read this metadata
            assert row is not None and hash(tuple(row)) == onerow.digest(e) and onerow.event_of_values(kind, row) == e
    traj = example_events()["trajectory"]  # a kind this module does not cover keeps the event's hash
    assert onerow.digests_of_columns("trajectory", []) is None and onerow.digest(traj) == hash(traj)


def test_the_written_out_row_checks_give_the_rules_verdict():
    """`row_ok` (a checker written out per kind) says what the rule pickers say, on valid
    rows and on rows with one value out of contract: None where one is required, NaN and
    infinities, negatives, probabilities above 1, bad ids and id lists, an unknown failure
    mode, a quaternion off the unit sphere, half a pose, an asymmetric or negative-diagonal
    covariance, an inconsistent twin."""
    rng = random.Random(8)
    seen = {True: 0, False: 0}
    for kind in FLAT_KINDS:
        pl = onerow._plan(kind)
        for i in range(400):
            vals = onerow._values(pl, random_event(rng, kind, bad=i % 2 == 1))
            if vals is None:
                continue
            if i % 4 == 3:  # one value made odd, of its column's type
                j = rng.randrange(len(vals))
                t = pl.pytypes[j]
                odd = {float: [math.nan, math.inf, -math.inf, -1.0, 1.5, -0.0, 0.5], str: ["", "bad id!", "x" * 65, "a,b"],
                       int: [0, 1, 3, -1], bool: [True, False], bytes: [b""]}.get(t)
                if odd is None and vals[j] is not None:  # the covariance
                    vals[j] = tuple(rng.choice([x, x + 1e-3, -x, x]) for x in vals[j])
                else:
                    vals[j] = rng.choice((odd or []) + [None])
            verdict = onerow._row_ok_by_rules(pl, vals)
            assert onerow.row_ok(pl, vals) == verdict, (kind, vals)
            seen[verdict] += 1
    assert seen[True] > 500 and seen[False] > 500, seen


def test_decoded_events_become_the_table_to_table_makes_column_by_column():
    """The segment writer's table of events it buffered one by one: column by column from
    their values, the very table `codec.to_table` makes; anything else is left to it."""
    rng = random.Random(9)
    for kind in FLAT_KINDS:
        evs = [decode(encode(random_event(rng, kind)))[0] for _ in range(40)]
        t = onerow.table_of_events(evs)
        assert t.equals(codec.to_table(evs)) and t.schema.equals(codec.to_table(evs).schema, check_metadata=True)
    ex = example_events()
    assert onerow.table_of_events([]) is None
    assert onerow.table_of_events([ex["detection"], ex["outcome"]]) is None  # mixed kinds: to_table's error
    assert onerow.table_of_events([ex["trajectory"]]) is None  # nested lists: to_table's way
    assert onerow.table_of_events([replace(ex["detection"], estimated_pose="not a pose")]) is None


def test_several_random_events_encode_to_codecs_bytes_or_its_error():
    """`columnar.encode` of several events (a batching producer, the predictor's output)
    builds the batch from their values column by column: codec's bytes for valid events,
    codec's error (its reason and field) for out-of-contract ones."""
    from imrisk.schemas import columnar

    rng = random.Random(10)
    outcomes = {"ok": 0, "err": 0}
    for kind in FLAT_KINDS:
        for i in range(30):
            evs = [random_event(rng, kind, bad=i % 3 == 2) for _ in range(rng.choice([2, 5, 40]))]
            want = _outcome(encode_reference, evs)
            got = _outcome(columnar.encode, evs)
            assert got == want, kind
            outcomes[want[0]] += 1
    assert outcomes["ok"] > 100 and outcomes["err"] > 20, outcomes
