"""Every event round-trips encode → decode unchanged (property tests)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from imrisk.schemas import SCHEMA_VERSION
from imrisk.schemas import (
    SCHEMA_VERSION, Detection, Outcome, Pose, Prediction, SchemaError, Trajectory, arrow_schema, decode, decode_one, encode,
    event_key, parse_event_key,
)
from imrisk.schemas.testing import example_events
from imrisk.schemas.vocabulary import FAILURE_MODES

ids = st.from_regex(r"^[A-Za-z0-9._-]{1,20}$", fullmatch=True)
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
u64 = st.integers(0, 2**64 - 1)


@st.composite
def unit_quats(draw):
    v = np.array([draw(st.floats(-1, 1)) for _ in range(4)])
    n = np.linalg.norm(v)
    if n < 1e-3:
        v, n = np.array([0.0, 0.0, 0.0, 1.0]), 1.0
    return tuple(float(x) for x in v / n)


@st.composite
def poses(draw):
    q = draw(unit_quats())
    return Pose(draw(finite), draw(finite), draw(finite), *q)


def envelope(draw):
    return dict(mission_id=draw(ids), interaction_id=draw(u64), source=draw(ids), seq=draw(u64),
                t_ns=draw(st.integers(-2**63, 2**63 - 1)))


@st.composite
def detections(draw):
    sigma = tuple(draw(st.floats(0, 10, allow_nan=False)) for _ in range(6))
    cov = draw(st.none() | st.just(tuple(float(i == j) * 0.01 for i in range(6) for j in range(6))))
    return Detection(**envelope(draw), object_key=draw(ids), task_key=draw(ids), config_key=draw(ids),
                     estimated_pose=draw(poses()), sigma=sigma, covariance=cov,
                     n_candidates=draw(st.integers(0, 2**32 - 1)), perception=draw(st.text(max_size=10)),
                     sensor_t_ns=draw(st.none() | st.integers(-2**63, 2**63 - 1)))


probs = st.none() | st.floats(0, 1)


@st.composite
def predictions(draw):
    return Prediction(**envelope(draw), detection_source=draw(ids), detection_seq=draw(u64), model_key=draw(st.text()),
                      model_version=draw(u64), status=draw(st.sampled_from(["ok", "untrained", "one_class"])),
                      p_success=draw(probs), p_failure=draw(probs), p_success_calibrated=draw(probs),
                      ood_score=draw(st.none() | finite), ood_flag=draw(st.booleans()),
                      expected_cost=draw(st.none() | st.floats(0, 1e9)), recommendation=draw(st.text()),
                      reason=draw(st.text()))


@st.composite
def outcomes(draw):
    return Outcome(**envelope(draw), success=draw(st.booleans()), failure_mode=draw(st.sampled_from(FAILURE_MODES)),
                   fa_distance_m=draw(st.none() | st.floats(0, 100)), end_pose=draw(st.none() | poses()),
                   desired_pose=draw(st.none() | poses()), true_start_pose=draw(st.none() | poses()),
                   sim_steps=draw(st.none() | st.integers(0, 2**32 - 1)), worker=draw(st.text()),
                   reported_by=draw(st.none() | st.text(max_size=12)), note=draw(st.none() | st.text(max_size=40)))


@st.composite
def trajectories(draw):
    n = draw(st.integers(0, 5))
    q = tuple(tuple(draw(st.floats(-3, 3)) for _ in range(9)) for _ in range(n))
    o = tuple(tuple([draw(finite) for _ in range(3)] + list(draw(unit_quats()))) for _ in range(n))
    return Trajectory(**envelope(draw), t_s=tuple(draw(finite) for _ in range(n)), q_rad=q, object_pose=o)


@settings(max_examples=150, deadline=None)
@given(st.one_of(detections(), predictions(), outcomes(), trajectories()))
def test_every_event_roundtrips_unchanged(ev):
    assert decode_one(encode(ev)) == ev


@settings(max_examples=40, deadline=None)
@given(st.lists(detections(), min_size=1, max_size=8))
def test_a_payload_of_many_events_roundtrips(evs):
    assert decode(encode(evs)) == evs


@pytest.mark.parametrize("kind", list(example_events()))
def test_example_of_each_kind_roundtrips(kind):
    ev = example_events()[kind]
    assert decode_one(encode(ev), expect_kind=kind) == ev


def test_schema_carries_kind_and_version_metadata():
    s = arrow_schema("detection")
    assert s.metadata[b"imrisk.kind"] == b"detection"
    assert s.metadata[b"imrisk.schema_version"] == str(SCHEMA_VERSION).encode()
    assert s.names[:6] == ["source", "seq", "mission_id", "interaction_id", "t_ns", "schema_version"]


def _v1_prediction_payload() -> bytes:
    """A version-1 Prediction as a version-1 client sends it: the v1 columns only."""
    import pyarrow as pa
    schema = arrow_schema("prediction", 1)
    row = {"source": "pred-1", "seq": 3, "mission_id": "m-old", "interaction_id": 3, "t_ns": 5, "schema_version": 1,
           "detection_source": "cam", "detection_seq": 3, "model_key": "a/b/c", "model_version": 2, "status": "ok",
           "p_success": 0.7, "p_failure": 0.3, "p_success_calibrated": None, "ood_score": None, "ood_flag": False,
           "expected_cost": 3.0, "recommendation": "re-observe", "reason": "r", "protocol": "prequential"}
    table = pa.Table.from_pylist([row], schema=schema)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, schema) as w:
        w.write_table(table)
    return sink.getvalue().to_pybytes()


def test_schema_v2_prediction_adds_nullable_expert_columns_after_v1():
    v1, v2 = arrow_schema("prediction", 1), arrow_schema("prediction", 2)
    assert v2.names[:len(v1.names)] == v1.names
    added = v2.names[len(v1.names):]
    assert "p_success_gnb" in added and "weight_base" in added and "ood_conformal_p" in added
    assert all(v2.field(n).nullable for n in added)


def test_a_version_1_prediction_still_decodes_with_the_new_fields_null():
    ev = decode_one(_v1_prediction_payload(), expect_kind="prediction")
    assert ev.schema_version == 1 and ev.p_success == 0.7
    assert ev.p_success_gnb is None and ev.weight_gnb is None and ev.aggregation is None


def test_a_version_1_schema_with_version_2_columns_is_rejected():
    import pyarrow as pa
    bad = arrow_schema("prediction", 2).with_metadata({"imrisk.kind": "prediction", "imrisk.schema_version": "1"})
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, bad) as w:
        w.write_table(bad.empty_table())
    with pytest.raises(SchemaError) as e:
        decode(sink.getvalue().to_pybytes())
    assert e.value.field == "p_success_gnb"


def test_keys_build_and_parse_in_one_place():
    k = event_key("m-2026-12-13", "detection", "perception-1")
    assert k == "imrisk/m-2026-12-13/detection/perception-1"
    p = parse_event_key(k)
    assert (p.mission_id, p.kind, p.source) == ("m-2026-12-13", "detection", "perception-1")
    for bad in ["imrisk/m/*/x", "imrisk/m/detection", "other/m/detection/x", "imrisk/m/bogus/x", "imrisk/a b/detection/x"]:
        with pytest.raises(SchemaError) as e:
            parse_event_key(bad)
        assert e.value.reason == "bad_key"
    with pytest.raises(SchemaError, match="mission_id"):
        event_key("m/1", "detection", "x")


def test_encode_refuses_invalid_values_naming_the_field():
    d = example_events()["detection"]
    from dataclasses import replace
    with pytest.raises(SchemaError) as e:
        encode(replace(d, sigma=(0.01, -0.1, 0, 0, 0, 0)))
    assert e.value.reason == "negative_sigma" and e.value.field == "sigma_y_m" and e.value.value == -0.1
    with pytest.raises(SchemaError) as e:
        encode(replace(d, estimated_pose=Pose(0, 0, 0, 0, 0, 0, 2.0)))
    assert e.value.reason == "non_unit_quaternion" and e.value.field == "estimated_pose"
    with pytest.raises(SchemaError) as e:
        encode(replace(d, sigma=(math.nan, 0, 0, 0, 0, 0)))
    assert e.value.reason == "non_finite" and e.value.field == "sigma_x_m"


# ----------------------------------------------------------------------------- schema version 2

def _ipc(table) -> bytes:
    import pyarrow as pa
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as w:
        w.write_table(table)
    return sink.getvalue().to_pybytes()


def test_v2_real_outcome_needs_no_simulation_fields():
    oc = Outcome(mission_id="m-1", interaction_id=3, source="operator", seq=1, success=False,
                 failure_mode="unknown", reported_by="operator-anna", note="gripper slipped?")
    back = decode_one(encode(oc))
    assert back == oc
    assert back.fa_distance_m is None and back.end_pose is None and back.sim_steps is None


@pytest.mark.parametrize("mode", ["failed", "", "None", "Dropped"])
def test_failure_mode_outside_the_vocabulary_is_rejected(mode):
    oc = Outcome(mission_id="m-1", interaction_id=1, source="op", seq=1, success=False, failure_mode=mode)
    with pytest.raises(SchemaError) as e:
        encode(oc)
    assert e.value.reason == "out_of_range" and e.value.field == "failure_mode" and e.value.value == mode


def test_a_half_null_pose_is_rejected():
    import pyarrow as pa
    oc = Outcome(mission_id="m-1", interaction_id=1, source="op", seq=1, success=True, failure_mode="none",
                 end_pose=Pose(0.8, 0.05, 0.02))
    row = arrow_schema("outcome")
    table = pa.Table.from_pylist([{**{f.name: None for f in row}, **_row_of(oc), "end_qw": None}], schema=row)
    with pytest.raises(SchemaError) as e:
        decode(_ipc(table))
    assert e.value.reason == "null" and e.value.field == "end_qw"


def _row_of(ev):
    from imrisk.schemas.codec import to_table
    return to_table([ev]).to_pylist()[0]


@pytest.mark.parametrize("kind", ["detection", "outcome"])
def test_v1_payloads_still_decode_with_the_new_fields_null(kind):
    import pyarrow as pa
    ev = example_events()[kind]
    v1 = arrow_schema(kind, 1)
    row = {k: v for k, v in _row_of(ev).items() if k in v1.names}
    row["schema_version"] = 1
    back = decode_one(_ipc(pa.Table.from_pylist([row], schema=v1)))
    assert back.schema_version == 1
    if kind == "detection":
        assert back.sensor_t_ns is None and back.sigma == ev.sigma
    else:
        assert back.reported_by is None and back.note is None and back.end_pose == ev.end_pose


def test_v1_outcome_with_a_null_pose_is_still_rejected():
    """Version 1 did not allow nulls there; a v1 payload is judged by v1's rules."""
    import pyarrow as pa
    ev = example_events()["outcome"]
    v1 = arrow_schema("outcome", 1)
    row = {k: v for k, v in _row_of(ev).items() if k in v1.names}
    row["schema_version"] = 1
    row["fa_distance_m"] = None
    with pytest.raises(SchemaError) as e:
        decode_one(_ipc(pa.Table.from_pylist([row], schema=v1)))
    assert e.value.reason == "null" and e.value.field == "fa_distance_m"


def test_rank_key_of_one_mission_and_of_every_mission():
    from imrisk.schemas.keys import rank_key
    assert rank_key(None) == "imrisk/*/rank" and rank_key("m-1") == "imrisk/m-1/rank"
    with pytest.raises(SchemaError):
        rank_key("*")


def test_a_version_1_deadletter_still_decodes_with_its_whole_payload():
    """v2 DeadLetters keep a payload prefix plus length and hash; a v1 one (whole payload,
    no such columns) stays readable: the new fields read as None."""
    import pyarrow as pa
    from imrisk.schemas.codec import to_table
    dl = example_events()["deadletter"]
    v1 = arrow_schema("deadletter", 1)
    assert "payload_bytes" not in v1.names and "payload_bytes" in arrow_schema("deadletter").names
    t = to_table([dl]).select(v1.names).cast(v1)
    t = t.set_column(t.schema.get_field_index("schema_version"), v1.field("schema_version"),
                     pa.array([1], pa.uint16()))
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, v1) as w:
        w.write_table(t)
    got = decode_one(sink.getvalue().to_pybytes(), expect_kind="deadletter")
    assert got.schema_version == 1 and got.payload == dl.payload
    assert got.payload_bytes is None and got.payload_sha256 is None


def test_stamping_equals_dataclasses_replace_for_every_kind():
    """A publisher stamps events without re-running ``__init__``: that is only the same as
    ``dataclasses.replace`` while no event kind has a ``__post_init__`` or a non-init field."""
    import dataclasses

    from imrisk.schemas.events import EVENT_TYPES, stamp_events

    ex = example_events("m-a")
    assert set(ex) == set(EVENT_TYPES)
    for kind, cls in EVENT_TYPES.items():
        assert not hasattr(cls, "__post_init__"), kind
        assert all(f.init for f in dataclasses.fields(cls)), kind
        out = stamp_events([ex[kind], ex[kind]], kind=kind, mission_id="m-b", source="src-2", first_seq=7)
        assert out == [dataclasses.replace(ex[kind], mission_id="m-b", source="src-2", seq=s) for s in (7, 8)]
        assert type(out[0]) is cls and out[0] is not ex[kind]
        with pytest.raises(dataclasses.FrozenInstanceError):
            out[0].seq = 1
