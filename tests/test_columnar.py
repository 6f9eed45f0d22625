"""Columnar decode gives every payload the verdict `codec.decode` gives it alone: the same
events, or the same error (reason, field, value, message) — on the fuzz corpus, on valid
payloads of every kind, on multi-row payloads and on micro-batches that mix them."""

from __future__ import annotations

import random
from dataclasses import replace

import pyarrow as pa
import pytest

from imrisk.schemas import SchemaError, decode, encode
from imrisk.schemas.codec import to_table
from imrisk.schemas.columnar import decode_many, flag_rows
from imrisk.schemas.testing import example_events

from fuzz_support import FAMILIES, ipc, mutate


def _verdict(payload, kind):
    try:
        return ("ok", decode(payload, kind))
    except SchemaError as err:
        return ("err", (err.reason, err.field, repr(err.value), str(err)))


def _columnar_verdicts(payloads, kinds):
    d = decode_many(payloads, kinds)
    out = []
    for i in range(len(payloads)):
        v = d.verdicts[i]
        if v.error is not None:
            e = v.error
            out.append(("err", (e.reason, e.field, repr(e.value), str(e))))
        else:
            out.append(("ok", d.events(i)))
    return out, d


def _corpus(seed: int, per_kind: int) -> list[tuple[bytes, str]]:
    rng = random.Random(seed)
    items = []
    for kind, ev in example_events().items():
        good = encode(ev)
        for _ in range(per_kind):
            for family in ("good", *FAMILIES):
                if family == "good":
                    p = encode(replace(ev, seq=rng.randrange(1, 10**6)))
                else:
                    p = mutate(rng, family, kind, good)
                # the key's kind: mostly the payload's own, sometimes another (a misrouted payload)
                k = kind if rng.random() < 0.9 else rng.choice(list(example_events()))
                items.append((p, k))
    rng.shuffle(items)
    return items


def test_columnar_verdicts_equal_codec_on_the_fuzz_corpus():
    items = _corpus(20261216, 60)  # 8 kinds x 6 families x 60 = 2880 payloads
    rng = random.Random(7)
    i = 0
    n_err = n_ok = 0
    while i < len(items):
        k = rng.choice([1, 7, 64, 300])  # micro-batches of mixed kinds and sizes
        part = items[i:i + k]
        i += k
        want = [_verdict(p, kind) for p, kind in part]
        got, _ = _columnar_verdicts([p for p, _ in part], [kind for _, kind in part])
        assert got == want
        n_err += sum(w[0] == "err" for w in want)
        n_ok += sum(w[0] == "ok" for w in want)
    assert n_err > 1500 and n_ok > 400  # both sides of the contract were exercised


def test_valid_payloads_take_the_fast_path_and_come_out_as_one_table_per_kind():
    ex = example_events("m-col")
    payloads, kinds = [], []
    for s in range(1, 51):
        for kind in ("detection", "outcome", "prediction"):
            payloads.append(encode(replace(ex[kind], seq=s)))
            kinds.append(kind)
    d = decode_many(payloads, kinds)
    assert d.fallbacks == 0
    assert all(v.error is None and v.rows == 1 for v in d.verdicts)
    for kind in ("detection", "outcome", "prediction"):
        t = d.tables[kind]
        assert t.num_rows == 50 and t.column("seq").to_pylist() == list(range(1, 51))
        assert t.schema.equals(to_table([ex[kind]]).schema)


def test_multi_row_payload_is_one_verdict_with_all_its_rows():
    d0 = example_events("m-col")["detection"]
    multi = encode([replace(d0, seq=s, interaction_id=s) for s in (1, 2, 3)])
    single = encode(replace(d0, seq=4, interaction_id=4))
    d = decode_many([multi, single], ["detection", "detection"])
    assert [(v.offset, v.rows) for v in d.verdicts] == [(0, 3), (3, 1)]
    assert [e.seq for e in d.events(0)] == [1, 2, 3]
    assert d.events(0) == decode(multi)


def test_one_bad_row_rejects_its_whole_payload_with_codecs_error_and_nothing_else():
    d0 = example_events("m-col")["detection"]
    table = to_table([replace(d0, seq=s) for s in (1, 2, 3)])
    i = table.schema.get_field_index("sigma_y_m")
    bad = ipc(table.set_column(i, table.schema.field(i), pa.array([0.1, -2.0, 0.1])))
    goods = [encode(replace(d0, seq=s)) for s in (10, 11)]
    d = decode_many([goods[0], bad, goods[1]], ["detection"] * 3)
    err = d.verdicts[1].error
    assert (err.reason, err.field, err.value) == ("negative_sigma", "sigma_y_m", -2.0)
    with pytest.raises(SchemaError) as one:
        decode(bad)
    assert str(one.value) == str(err)
    assert d.tables["detection"].column("seq").to_pylist() == [10, 11]
    assert [(v.offset, v.rows) for v in (d.verdicts[0], d.verdicts[2])] == [(0, 1), (1, 1)]


@pytest.mark.parametrize("mutate, reason", [
    (lambda t: ("est_qw", pa.array([0.5])), "non_unit_quaternion"),
    (lambda t: ("source", pa.array(["a b"])), "bad_key"),
    (lambda t: ("covariance", pa.array([[1.0] + [0.0] * 34 + [float("nan")]], pa.list_(pa.float64(), 36))), "non_finite"),
    (lambda t: ("covariance", pa.array([[0.0, 1.0] + [0.0] * 34], pa.list_(pa.float64(), 36))), "not_symmetric"),
    (lambda t: ("covariance", pa.array([[-1.0] + [0.0] * 35], pa.list_(pa.float64(), 36))), "negative_sigma"),
])
def test_each_row_rule_is_flagged_columnar_and_named_by_codec(mutate, reason):
    d0 = example_events("m-col")["detection"]
    table = to_table([d0])
    name, col = mutate(table)
    i = table.schema.get_field_index(name)
    bad = ipc(table.set_column(i, table.schema.field(i), col))
    assert flag_rows(table.set_column(i, table.schema.field(i), col).to_batches()[0], "detection").tolist() == [True]
    d = decode_many([bad], ["detection"])
    assert d.verdicts[0].error is not None and d.verdicts[0].error.reason == reason


def test_ids_follow_codecs_own_rule_even_where_it_is_surprising():
    # Python's "$" matches before a final newline, so codec accepts "pump\n": so does columnar
    d0 = replace(example_events("m-col")["detection"], object_key="pump\n")
    p = encode(d0)
    d = decode_many([p], ["detection"])
    assert d.events(0) == decode(p)
    t = to_table([d0])
    i = t.schema.get_field_index("object_key")
    bad = ipc(t.set_column(i, t.schema.field(i), pa.array(["pu mp"])))
    assert decode_many([bad], ["detection"]).verdicts[0].error.reason == "bad_key"


@pytest.mark.parametrize("rows", [1, 3, 40])
def test_columnar_encode_writes_codecs_bytes(rows):
    from imrisk.schemas import columnar
    for kind, ev in example_events("m-enc").items():
        evs = [replace(ev, seq=s) for s in range(1, rows + 1)]
        assert columnar.encode(evs) == encode(evs), kind


@pytest.mark.parametrize("rows", [1, 40])
def test_columnar_encode_refuses_what_codec_refuses_with_the_same_error(rows):
    from imrisk.schemas import columnar
    d = example_events("m-enc")["detection"]
    evs = [replace(d, seq=s) for s in range(1, rows + 1)]
    evs[-1] = replace(evs[-1], sigma=(0.1, -1.0, 0, 0, 0, 0))
    with pytest.raises(SchemaError) as want:
        encode(evs)
    with pytest.raises(SchemaError) as got:
        columnar.encode(evs)
    assert str(got.value) == str(want.value) and got.value.reason == "negative_sigma"


def test_version_2_rules_failure_mode_and_absent_poses_are_columnar_too():
    o = example_events("m-v2")["outcome"]
    real = replace(o, seq=1, end_pose=None, desired_pose=None, true_start_pose=None, fa_distance_m=None, sim_steps=None)
    d = decode_many([encode(real)], ["outcome"])
    assert d.fallbacks == 0 and d.events(0) == decode(encode(real))
    t = to_table([o])
    i = t.schema.get_field_index("failure_mode")
    bad_mode = ipc(t.set_column(i, t.schema.field(i), pa.array(["exploded"])))
    j = t.schema.get_field_index("end_qw")
    half_pose = ipc(t.set_column(j, t.schema.field(j), pa.array([None], pa.float64())))
    for p in (bad_mode, half_pose):
        got, _ = _columnar_verdicts([p], ["outcome"])
        assert got == [_verdict(p, "outcome")] and got[0][0] == "err"


def test_a_version_1_payload_is_judged_by_codec_and_comes_out_in_the_current_schema():
    from imrisk.schemas.codec import arrow_schema
    d0 = example_events("m-v1")["detection"]
    t1 = to_table([d0]).drop_columns(["sensor_t_ns"]).replace_schema_metadata(arrow_schema("detection", 1).metadata)
    t1 = t1.cast(arrow_schema("detection", 1))
    p = ipc(t1)
    d = decode_many([p], ["detection"])
    assert d.verdicts[0].error is None and d.events(0) == decode(p)
    assert d.tables["detection"].schema.equals(arrow_schema("detection"))
