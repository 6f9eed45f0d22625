"""Arrow wire format: schemas, encode, decode and validate.

A payload is one Arrow IPC *stream* (``application/vnd.apache.arrow.stream``): the schema
then one or more record batches, one row per event, all of one kind. The schema's
metadata carries ``imrisk.kind`` and ``imrisk.schema_version``; any Arrow library in any
language can read it. Decoding trusts nothing: the bytes must be Arrow, the schema must
equal the contract of its kind and version column for column, the buffers must pass
``validate(full=True)``, and the values must be in range (finite floats, σ ≥ 0, unit
quaternions, probabilities in [0, 1], ids that are key chunks). The first violation
raises `SchemaError` naming the field and the value; a rejected payload yields no event.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import pyarrow as pa

from .errors import SchemaError
from .events import (
    EVENT_TYPES, EXPERT_NAMES, JOINTS, POSE_NAMES, SCHEMA_VERSION, SIGMA_NAMES, TOL_EXPERT, TWIN_EXPERT, TWIN_STATUSES, Event, Pose,
)
from .vocabulary import FAILURE_MODES

MEDIA_TYPE = "application/vnd.apache.arrow.stream"
SUPPORTED_VERSIONS = (1, 2)
QUAT_TOL = 1e-6
_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")

__all__ = [
    "MEDIA_TYPE", "SUPPORTED_VERSIONS", "arrow_schema", "encode", "decode", "decode_one", "encode_reference",
    "decode_reference",
    "to_table", "from_table", "validate_table", "kind_of_schema",
]

STR, U64, I64, U32, U16, F64, BOOL, BIN = (
    pa.string(), pa.uint64(), pa.int64(), pa.uint32(), pa.uint16(), pa.float64(), pa.bool_(), pa.binary())
COV = pa.list_(pa.float64(), 36)
Q = pa.list_(pa.float64(), JOINTS)
P7 = pa.list_(pa.float64(), 7)


@dataclass(frozen=True)
class Col:
    name: str
    type: pa.DataType
    nullable: bool = False
    check: str | None = None  # "id" | "sigma" | "prob" | "nonneg" | "cov" | "failure_mode" | "twin_status"


@dataclass(frozen=True)
class Part:
    """How one dataclass attribute maps to Arrow columns."""

    attr: str
    cols: tuple[Col, ...]
    shape: str = "scalar"  # "scalar" | "pose" | "sigma" | "tuple"


def _scalar(attr, typ, nullable=False, check=None) -> Part:
    return Part(attr, (Col(attr, typ, nullable, check),))


def _pose(attr, prefix, nullable=False) -> Part:
    """A pose as 7 float columns; a nullable pose is all null (absent) or all set."""
    return Part(attr, tuple(Col(prefix + n, F64, nullable) for n in POSE_NAMES), "pose")


ENVELOPE = (
    _scalar("source", STR, check="id"),
    _scalar("seq", U64),
    _scalar("mission_id", STR, check="id"),
    _scalar("interaction_id", U64),
    _scalar("t_ns", I64),
    _scalar("schema_version", U16),
)

PAYLOAD: dict[str, tuple[Part, ...]] = {
    "detection": (
        _scalar("object_key", STR, check="id"), _scalar("task_key", STR, check="id"),
        _scalar("config_key", STR, check="id"),
        _pose("estimated_pose", "est_"),
        Part("sigma", tuple(Col(n, F64, check="sigma") for n in SIGMA_NAMES), "sigma"),
        Part("covariance", (Col("covariance", COV, nullable=True, check="cov"),), "tuple"),
        _scalar("n_candidates", U32), _scalar("perception", STR), _scalar("frame_id", STR),
    ),
    "prediction": (
        _scalar("detection_source", STR, check="id"), _scalar("detection_seq", U64),
        _scalar("model_key", STR), _scalar("model_version", U64), _scalar("status", STR),
        _scalar("p_success", F64, True, "prob"), _scalar("p_failure", F64, True, "prob"),
        _scalar("p_success_calibrated", F64, True, "prob"),
        _scalar("ood_score", F64, True), _scalar("ood_flag", BOOL),
        _scalar("expected_cost", F64, True, "nonneg"), _scalar("recommendation", STR),
        _scalar("reason", STR), _scalar("protocol", STR),
    ),
    "outcome": (
        _scalar("success", BOOL), _scalar("failure_mode", STR, check="failure_mode"),
        _scalar("fa_distance_m", F64, check="nonneg"),
        _pose("end_pose", "end_"), _pose("desired_pose", "desired_"), _pose("true_start_pose", "true_"),
        _scalar("sim_steps", U32), _scalar("worker", STR),
    ),
    "trajectory": (
        Part("t_s", (Col("t_s", pa.list_(F64)),), "tuple"),
        Part("q_rad", (Col("q_rad", pa.list_(Q)),), "tuple"),
        Part("object_pose", (Col("object_pose", pa.list_(P7)),), "tuple"),
    ),
    "metrics": (
        _scalar("model_key", STR), _scalar("n_outcomes", U64), _scalar("n_predicted", U64),
        _scalar("accuracy", F64, True, "prob"), _scalar("brier", F64, True, "nonneg"),
        _scalar("log_loss", F64, True, "nonneg"), _scalar("ece", F64, True, "nonneg"),
        _scalar("cm_ff", U64), _scalar("cm_fs", U64), _scalar("cm_sf", U64), _scalar("cm_ss", U64),
        _scalar("calibration_json", STR), _scalar("final", BOOL),
    ),
    "alert": (
        _scalar("model_key", STR), _scalar("alert_kind", STR), _scalar("message", STR),
        _scalar("value", F64, True),
    ),
    "deadletter": (
        _scalar("key_expr", STR), _scalar("reason", STR), _scalar("field_name", STR),
        _scalar("value", STR), _scalar("message", STR), _scalar("payload", BIN),
    ),
    "gap": (
        _scalar("observed_source", STR), _scalar("observed_kind", STR),
        _scalar("expected_seq", U64), _scalar("received_seq", U64),
    ),
}

# Version 2, additive: new columns go at the end of their kind; Outcome's simulation
# columns become nullable (a real operation has no f_a distance, poses or physics steps).
PAYLOAD_V2: dict[str, tuple[Part, ...]] = dict(PAYLOAD)
PAYLOAD_V2["detection"] = PAYLOAD["detection"] + (_scalar("sensor_t_ns", I64, True),)
PAYLOAD_V2["outcome"] = (
    _scalar("success", BOOL), _scalar("failure_mode", STR, check="failure_mode"),
    _scalar("fa_distance_m", F64, True, "nonneg"),
    _pose("end_pose", "end_", True), _pose("desired_pose", "desired_", True),
    _pose("true_start_pose", "true_", True),
    _scalar("sim_steps", U32, True), _scalar("worker", STR),
    _scalar("reported_by", STR, True), _scalar("note", STR, True),
)
# a DeadLetter keeps a bounded prefix of the payload (intake.DEAD_LETTER_PREFIX_BYTES) and
# says how long the payload was and its SHA-256
PAYLOAD_V2["deadletter"] = PAYLOAD["deadletter"] + (_scalar("payload_bytes", U64, True),
                                                    _scalar("payload_sha256", STR, True))

# the experts whose columns version 2 began with (EXPERT_NAMES lists them first)
_FIRST_EXPERTS = ("gnb", "gnb_log", "lr", "lr_log", "base")
assert EXPERT_NAMES[:len(_FIRST_EXPERTS)] == _FIRST_EXPERTS
# Version 2 (issue #14): the Prediction's experts and their weights; ``p_success`` /
# ``p_failure`` became the published (aggregated) probability, ``p_success_gnb`` is the
# paper's GNB (what ``p_success`` was in version 1).
PAYLOAD_V2["prediction"] = PAYLOAD["prediction"] + (
    tuple(_scalar(f"p_success_{e}", F64, True, "prob") for e in _FIRST_EXPERTS)
    + tuple(_scalar(f"weight_{e}", F64, True, "prob") for e in _FIRST_EXPERTS)
    + (_scalar("aggregation", STR, True), _scalar("ood_conformal_p", F64, True, "prob")))


# Version 2, physics twin (issue #14, ``mission run --twin K``): the Twin kind (new in
# version 2 only), and the twin expert's two columns at the very end of a Prediction.
# A version-2 Prediction written before them (without these two last columns) is still
# accepted (``OPTIONAL_TAIL``): they read as null, as a missing column does in the store.
PAYLOAD_V2["prediction"] = PAYLOAD_V2["prediction"] + (
    _scalar(f"p_success_{TWIN_EXPERT}", F64, True, "prob"), _scalar(f"weight_{TWIN_EXPERT}", F64, True, "prob"))
# Version 2, the grasp-tolerance expert (issue #14): its two columns after the twin's, the
# last of a Prediction; a Prediction written before them is accepted the same way.
PAYLOAD_V2["prediction"] = PAYLOAD_V2["prediction"] + (
    _scalar(f"p_success_{TOL_EXPERT}", F64, True, "prob"), _scalar(f"weight_{TOL_EXPERT}", F64, True, "prob"))
PAYLOAD_V2["twin"] = (
    _scalar("detection_source", STR, check="id"), _scalar("detection_seq", U64), _scalar("model_key", STR),
    _scalar("status", STR, check="twin_status"), _scalar("n_sims", U32), _scalar("n_success", U32),
    _scalar("seed", U64), _scalar("sim_s", F64, True, "nonneg"), _scalar("worker", STR), _scalar("reason", STR),
)
# Version 2 only (issue #18): a mission's announced plan. ``detection_sources`` is a
# comma-separated list of key chunks ("" = any source); ``outcome_sources`` (nullable, the
# last column: a plan written before it reads it as null = any) the comma-separated source
# prefixes its Outcomes and Trajectories come from.
PAYLOAD_V2["plan"] = (_scalar("interactions", U64), _scalar("detection_sources", STR, check="id_list"),
                      _scalar("outcome_sources", STR, True, check="id_list"))
#: (kind, version) -> how many last columns a payload may lack, each count one era of the
#: schema: a Prediction from before the tolerance expert lacks 2, from before the twin 4.
OPTIONAL_TAIL: dict[tuple[str, int], tuple[int, ...]] = {("prediction", 2): (2, 4), ("plan", 2): (1,)}

_BY_VERSION = {1: PAYLOAD, 2: PAYLOAD_V2}
_PARTS_V: dict[tuple[str, int], tuple[Part, ...]] = {
    (k, ver): ENVELOPE + v for ver, payload in _BY_VERSION.items() for k, v in payload.items()}
_PARTS: dict[str, tuple[Part, ...]] = {k: _PARTS_V[(k, SCHEMA_VERSION)] for k in PAYLOAD_V2}
_SCHEMAS: dict[str, pa.Schema] = {}


def _parts(kind: str, version: int = SCHEMA_VERSION) -> tuple[Part, ...]:
    parts = _PARTS_V.get((kind, version))
    if parts is None:
        raise SchemaError(f"kind {kind} has no version {version}", reason="unknown_version",
                          field="imrisk.schema_version", value=version)
    return parts


def arrow_schema(kind: str, version: int = SCHEMA_VERSION) -> pa.Schema:
    """The Arrow schema of `kind` in `version` (with its kind/version metadata)."""
    key = f"{kind}@{version}"
    if key not in _SCHEMAS:
        if kind not in _PARTS:
            raise SchemaError(f"known kinds: {', '.join(_PARTS)}", reason="unknown_kind", field="imrisk.kind", value=kind)
        if version not in SUPPORTED_VERSIONS or (kind, version) not in _PARTS_V:
            raise SchemaError(f"supported versions: {SUPPORTED_VERSIONS} ({kind}: from version 2)",
                              reason="unknown_version", field="imrisk.schema_version", value=version)
        fields = [pa.field(c.name, c.type, nullable=c.nullable) for p in _parts(kind, version) for c in p.cols]
        _SCHEMAS[key] = pa.schema(fields, metadata={"imrisk.kind": kind, "imrisk.schema_version": str(version)})
    return _SCHEMAS[key]


def kind_of_schema(schema: pa.Schema) -> tuple[str, int]:
    meta = schema.metadata or {}
    kind = meta.get(b"imrisk.kind", b"").decode("utf-8", "replace")
    if kind not in _PARTS:
        raise SchemaError("schema metadata imrisk.kind is missing or unknown", reason="unknown_kind",
                          field="imrisk.kind", value=kind or None)
    raw = meta.get(b"imrisk.schema_version", b"").decode("utf-8", "replace")
    try:
        version = int(raw)
    except ValueError:
        raise SchemaError("schema metadata imrisk.schema_version is not an integer", reason="unknown_version",
                          field="imrisk.schema_version", value=raw) from None
    if version not in SUPPORTED_VERSIONS or (kind, version) not in _PARTS_V:
        raise SchemaError(f"supported versions: {SUPPORTED_VERSIONS} ({kind}: from version 2)",
                          reason="unknown_version", field="imrisk.schema_version", value=version)
    return kind, version


# ----------------------------------------------------------------------------- encode

def _row(ev: Event, parts: Sequence[Part]) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for p in parts:
        v = getattr(ev, p.attr)
        if p.shape == "scalar":
            row[p.attr] = v
        elif p.shape == "pose":
            vals = (None,) * 7 if v is None else (v.x_m, v.y_m, v.z_m, v.qx, v.qy, v.qz, v.qw)
            for c, x in zip(p.cols, vals):
                row[c.name] = x
        elif p.shape == "sigma":
            for c, x in zip(p.cols, v):
                row[c.name] = x
        else:  # tuple
            row[p.attr] = None if v is None else [list(x) if isinstance(x, (tuple, list, np.ndarray)) else x for x in v]
    return row


def _rows(events: Sequence[Event]) -> tuple[str, list[dict[str, Any]]]:
    if not events:
        raise SchemaError("nothing to encode", reason="empty", field="events", value=0)
    kind = events[0].KIND
    for e in events:
        if e.KIND != kind:
            raise SchemaError("one payload holds one kind", reason="wrong_type", field="kind", value=e.KIND)
    parts = _PARTS[kind]
    return kind, [_row(e, parts) for e in events]


_STRUCTS: dict[str, pa.StructType] = {}


def _table(kind: str, rows: list[dict[str, Any]]) -> pa.Table:
    # One struct conversion for all columns, then split: ~3x cheaper than Table.from_pylist
    # for the one-row payloads a bus mostly carries (measured 112 -> 34 us per Prediction).
    schema = arrow_schema(kind)
    st = _STRUCTS.get(kind)
    if st is None:
        st = _STRUCTS[kind] = pa.struct(list(schema))
    try:
        arr = pa.array(rows, type=st)
        return pa.Table.from_batches([pa.RecordBatch.from_arrays(arr.flatten(), schema=schema)])
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, OverflowError) as exc:
        raise SchemaError(str(exc), reason="wrong_type", field=kind) from exc


def to_table(events: Sequence[Event]) -> pa.Table:
    """Events of one kind → an Arrow table with the contract schema (no value checks)."""
    return _table(*_rows(events))


def encode(events: Event | Sequence[Event]) -> bytes:
    """Events (one kind) → Arrow IPC stream bytes. Values are validated before sending,
    so a producer learns of a contract violation at its own boundary.

    One event is written by `onerow` (pure Python, the same bytes) when it can; anything
    it cannot tell goes through `encode_reference`, which gives the verdict."""
    if isinstance(events, Event):
        fast = _onerow.encode_one(events)
        if fast is not None:
            return fast
    return encode_reference(events)


def encode_reference(events: Event | Sequence[Event]) -> bytes:
    """`encode` by the reference path: rows → struct array → table, every check by
    `validate_rows`. The fast paths must agree with it byte for byte and error for error."""
    kind, rows = _rows([events] if isinstance(events, Event) else list(events))
    table = _table(kind, rows)
    validate_rows(rows, kind, table)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as w:
        w.write_table(table)
    return sink.getvalue().to_pybytes()


# ----------------------------------------------------------------------------- decode

def _first_bad(mask: np.ndarray, values: np.ndarray) -> Any:
    i = int(np.argmax(mask))
    v = values[i]
    return v.item() if hasattr(v, "item") else v


def _check_floats(name: str, arr: np.ndarray, check: str | None) -> None:
    if arr.size == 0:
        return
    bad = ~np.isfinite(arr)
    if bad.any():
        raise SchemaError("must be finite", reason="non_finite", field=name, value=_first_bad(bad, arr))
    if check in ("sigma", "nonneg"):
        bad = arr < 0
        if bad.any():
            raise SchemaError("must be >= 0", reason="negative_sigma" if check == "sigma" else "out_of_range",
                              field=name, value=_first_bad(bad, arr))
    elif check == "prob":
        bad = (arr < 0) | (arr > 1)
        if bad.any():
            raise SchemaError("must be in [0, 1]", reason="out_of_range", field=name, value=_first_bad(bad, arr))


def _plan(kind: str, version: int = SCHEMA_VERSION):
    """Per kind and version: (name, nullable, check, is_float, is_list) for every column, computed once."""
    plan = _PLANS.get((kind, version))
    if plan is None:
        plan = _PLANS[(kind, version)] = tuple(
            (c.name, c.nullable, c.check, c.type == F64, pa.types.is_list(c.type) and c.check != "cov")
            for p in _parts(kind, version) for c in p.cols)
    return plan


_PLANS: dict[tuple[str, int], tuple] = {}


def _check_value(name: str, v: Any, check: str | None, is_float: bool) -> None:
    if is_float:
        if not math.isfinite(v):
            raise SchemaError("must be finite", reason="non_finite", field=name, value=v)
        if check == "sigma" and v < 0:
            raise SchemaError("must be >= 0", reason="negative_sigma", field=name, value=v)
        if check == "nonneg" and v < 0:
            raise SchemaError("must be >= 0", reason="out_of_range", field=name, value=v)
        if check == "prob" and not 0.0 <= v <= 1.0:
            raise SchemaError("must be in [0, 1]", reason="out_of_range", field=name, value=v)
    elif check == "id" and not _ID.match(v):
        raise SchemaError("must be 1-64 chars of [A-Za-z0-9._-]", reason="bad_key", field=name, value=v)
    elif check == "id_list" and v and (v.count(",") >= 64 or not all(_ID.match(x) for x in v.split(","))):
        raise SchemaError("must be up to 64 comma-separated ids of 1-64 chars of [A-Za-z0-9._-]", reason="bad_key",
                          field=name, value=v[:200])
    elif check == "cov":
        check_covariance(v)
    elif check == "failure_mode" and v not in FAILURE_MODES:
        raise SchemaError(f"must be one of {', '.join(FAILURE_MODES)}", reason="out_of_range", field=name, value=v)
    elif check == "twin_status" and v not in TWIN_STATUSES:
        raise SchemaError(f"must be one of {', '.join(TWIN_STATUSES)}", reason="out_of_range", field=name, value=v)


def validate_rows(rows: Sequence[dict[str, Any]], kind: str, table: pa.Table | None = None,
                  version: int = SCHEMA_VERSION) -> None:
    """Value checks of the contract on rows (dicts of column → Python value) of `kind`."""
    plan = _plan(kind, version)
    poses = [p for p in _parts(kind, version) if p.shape == "pose"]
    for row in rows:
        for name, nullable, check, is_float, is_list in plan:
            v = row.get(name)  # (absent: an optional tail column, nullable)
            if v is None:
                if not nullable:
                    raise SchemaError("must not be null", reason="null", field=name, value=None)
            elif not is_list:
                _check_value(name, v, check, is_float)
        if row["schema_version"] not in SUPPORTED_VERSIONS:
            raise SchemaError(f"supported versions: {SUPPORTED_VERSIONS}", reason="unknown_version",
                              field="schema_version", value=row["schema_version"])
        for p in poses:
            vals = [row[c.name] for c in p.cols]
            if all(x is None for x in vals):
                continue  # an absent pose (nullable: the null check above let it through)
            if any(x is None for x in vals):
                bad = next(c.name for c, x in zip(p.cols, vals) if x is None)
                raise SchemaError("a pose is all null (absent) or all set", reason="null", field=bad, value=None)
            q = vals[3:]
            norm = math.sqrt(sum(x * x for x in q))
            if abs(norm - 1.0) > QUAT_TOL:
                raise SchemaError(f"quaternion norm {norm:.9g} is not 1 (tol {QUAT_TOL})",
                                  reason="non_unit_quaternion", field=p.attr, value=q)
        if kind == "twin":
            n, k = row["n_sims"], row["n_success"]
            if k > n:
                raise SchemaError(f"n_success must be <= n_sims ({n})", reason="out_of_range", field="n_success", value=k)
            if (row["status"] == "ok") != (n > 0):
                raise SchemaError("a twin is ok with n_sims >= 1, unavailable with n_sims = 0", reason="out_of_range",
                                  field="n_sims", value=n)
        if kind == "trajectory":
            lens = (len(row["t_s"]), len(row["q_rad"]), len(row["object_pose"]))
            if len(set(lens)) != 1:
                raise SchemaError("t_s, q_rad and object_pose need one entry per sample", reason="out_of_range",
                                  field="t_s", value=lens)
    if table is not None:
        for name, _, check, _, is_list in plan:
            if is_list:  # nested float lists: checked vectorised, with nulls inside rejected
                col = table.column(name).combine_chunks()
                while pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type):
                    col = col.flatten()
                if col.null_count:
                    raise SchemaError("must not hold nulls", reason="null", field=name, value=None)
                _check_floats(name, col.to_numpy(zero_copy_only=False).astype(np.float64, copy=False), check)


def validate_table(table: pa.Table, kind: str) -> None:
    """Value checks of the contract on a table already known to have `kind`'s schema."""
    validate_rows(table.to_pylist(), kind, table)


def check_covariance(cov: Sequence[float]) -> np.ndarray:
    """A 6x6 row-major covariance: finite, symmetric, non-negative diagonal. Returns it as (6, 6)."""
    c = np.asarray(cov, dtype=np.float64)
    if c.size != 36:
        raise SchemaError("a covariance has 36 values (6x6 row-major)", reason="out_of_range", field="covariance", value=c.size)
    c = c.reshape(6, 6)
    if not np.isfinite(c).all():
        raise SchemaError("must be finite", reason="non_finite", field="covariance", value=_first_bad(~np.isfinite(c.ravel()), c.ravel()))
    if (np.diag(c) < 0).any():
        i = int(np.argmax(np.diag(c) < 0))
        raise SchemaError("variances (diagonal) must be >= 0", reason="negative_sigma", field=f"covariance[{i},{i}]", value=float(c[i, i]))
    asym = np.abs(c - c.T)
    tol = 1e-9 * max(1.0, float(np.abs(c).max()))
    if (asym > tol).any():
        i, j = np.unravel_index(int(np.argmax(asym)), asym.shape)
        raise SchemaError(f"not symmetric: [{i},{j}]={c[i, j]!r} vs [{j},{i}]={c[j, i]!r}", reason="not_symmetric",
                          field="covariance", value=float(asym[i, j]))
    return c


def _check_schema(schema: pa.Schema, kind: str, version: int) -> None:
    want = arrow_schema(kind, version)
    if schema.equals(want, check_metadata=False):
        return
    for tail in OPTIONAL_TAIL.get((kind, version), ()):
        if len(schema) == len(want) - tail and schema.equals(pa.schema(list(want)[:-tail]), check_metadata=False):
            return  # written before its optional last columns: they read as null
    have = {f.name: f for f in schema}
    for f in want:
        g = have.get(f.name)
        if g is None:
            raise SchemaError(f"{kind} v{version} needs it", reason="missing_field", field=f.name, value=None)
        if g.type != f.type:
            raise SchemaError(f"expected {f.type}", reason="wrong_type", field=f.name, value=str(g.type))
        # nullability in a sender's schema is advisory: null values are checked per row
    wanted = set(want.names)
    extra = [n for n in have if n not in wanted]
    if extra:
        raise SchemaError(f"{kind} v{version} has no such field", reason="wrong_type", field=extra[0], value=None)
    if [f.name for f in schema] != want.names:
        raise SchemaError("fields are out of order", reason="wrong_type", field="schema", value=[f.name for f in schema])


def _event(kind: str, parts: Sequence[Part], row: dict[str, Any]) -> Event:
    kw: dict[str, Any] = {}
    for p in parts:
        if p.cols[0].name not in row:  # a column newer than the payload's version: the field's default
            continue
        if p.shape == "scalar":
            kw[p.attr] = row[p.attr]
        elif p.shape == "pose":
            vals = [row[c.name] for c in p.cols]
            kw[p.attr] = None if vals[0] is None else Pose(*vals)
        elif p.shape == "sigma":
            kw[p.attr] = tuple(row[c.name] for c in p.cols)
        else:
            v = row[p.attr]
            kw[p.attr] = None if v is None else tuple(tuple(x) if isinstance(x, list) else x for x in v)
    return EVENT_TYPES[kind](**kw)


def from_table(table: pa.Table, kind: str) -> list[Event]:
    """Rows → events. A table of an older version (fewer columns) gives the newer fields
    their defaults."""
    names = set(table.column_names)
    parts = tuple(p for p in _PARTS[kind] if all(c.name in names for c in p.cols))
    return [_event(kind, parts, r) for r in table.to_pylist()]


def decode(payload: bytes | bytearray | memoryview | pa.Buffer, expect_kind: str | None = None) -> list[Event]:
    """Arrow IPC stream bytes → the events they hold, or SchemaError (nothing half-decoded).

    A clean payload of the current version is read by `onerow` (one event without
    per-value Arrow calls; several column by column; Arrow still validates the bytes);
    anything else, and every reject, by `decode_reference`."""
    fast = _onerow.decode_one_fast(payload, expect_kind)
    if fast is not None:
        return [fast]
    rows = _onerow.decode_rows_fast(payload, expect_kind)  # several events (or a one-event payload it missed)
    if rows is not None:
        return rows
    return decode_reference(payload, expect_kind)


def decode_reference(payload: bytes | bytearray | memoryview | pa.Buffer, expect_kind: str | None = None) -> list[Event]:
    """`decode` by the reference path (schema compared, rows column by column, every check
    by `validate_rows`): the verdict the fast paths must agree with."""
    try:
        return _decode(payload, expect_kind)
    except SchemaError:
        raise
    except Exception as exc:  # Arrow trusts its input; anything it trips over is a bad payload
        raise SchemaError(f"payload cannot be read ({type(exc).__name__}: {exc})", reason="invalid_arrow",
                          field="payload", value=None) from None


_CONTINUATION = b"\xff\xff\xff\xff"  # every Arrow IPC stream message since format 0.15 starts with it


def _decode(payload, expect_kind: str | None) -> list[Event]:
    if not isinstance(payload, pa.Buffer) and bytes(payload[:4]) != _CONTINUATION:
        # cheap refusal of junk (a flood of it must cost microseconds, not Arrow's parse)
        raise SchemaError("not an Arrow IPC stream (no continuation marker)", reason="not_arrow", field="payload",
                          value=bytes(payload[:16]))
    try:
        reader = pa.ipc.open_stream(pa.py_buffer(payload) if not isinstance(payload, pa.Buffer) else payload)
        schema = reader.schema
        batches = list(reader)
    except (pa.ArrowInvalid, pa.ArrowException, OSError, ValueError, TypeError, IndexError, OverflowError, MemoryError) as exc:
        raise SchemaError(f"not an Arrow IPC stream ({exc})", reason="not_arrow", field="payload",
                          value=bytes(payload[:16]) if not isinstance(payload, pa.Buffer) else None) from None
    kind, version = kind_of_schema(schema)
    if expect_kind is not None and kind != expect_kind:
        raise SchemaError(f"expected a {expect_kind} payload", reason="unknown_kind", field="imrisk.kind", value=kind)
    _check_schema(schema, kind, version)
    for b in batches:
        try:
            b.validate(full=True)
        except pa.ArrowException as exc:
            raise SchemaError(f"Arrow buffers are invalid ({exc})", reason="invalid_arrow", field="payload", value=None) from None
    table = pa.Table.from_batches(batches, schema=schema)
    if table.num_rows == 0:
        raise SchemaError("payload holds no event", reason="empty", field="payload", value=0)
    names = schema.names  # column by column is ~40 % cheaper than Table.to_pylist here (measured)
    rows = [dict(zip(names, vals)) for b in batches for vals in zip(*[c.to_pylist() for c in b.columns])]
    validate_rows(rows, kind, table, version)
    parts = _parts(kind, version)  # a v1 payload leaves the v2 fields at their defaults (null)
    return [_event(kind, parts, r) for r in rows]


def decode_one(payload, expect_kind: str | None = None) -> Event:
    events = decode(payload, expect_kind)
    if len(events) != 1:
        raise SchemaError("expected exactly one event", reason="out_of_range", field="rows", value=len(events))
    return events[0]


# last: `onerow` reads this module's tables (the one-event paths `encode`/`decode` try first)
from . import onerow as _onerow  # noqa: E402
