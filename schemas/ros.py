"""ROS 2 messages without ROS: definitions, CDR, RIHS01 type hashes, and the mapping
``geometry_msgs/msg/PoseWithCovarianceStamped`` → `Detection`.

Pure: no zenoh, no files. One source of truth per message type — its ``.msg`` text
(:data:`MSG_TEXT`) — from which this module derives

- the ``ros2msg`` schema text an MCAP ``ros2`` profile file carries (:func:`msgdef`),
- the REP 2011 type description and its ``RIHS01_<sha256>`` hash (:func:`type_hash`),
- a CDR (XCDR1, plain, little-endian out; both endiannesses in) encoder and decoder
  (:func:`encode_cdr`, :func:`decode_cdr`) over nested ``dict`` values.

Limits: only the primitive types, fixed arrays and unbounded sequences that the
messages below use (no bounded strings/sequences, no wstring, no default values).
Decoding trusts nothing: a payload that is short, has a bad encapsulation header, an
oversized length or a string without its NUL raises `SchemaError` naming the field.

Mapping (see docs/ros2.md): position and orientation are kept, the 6x6 covariance
(ROS order x, y, z, rotation about X, Y, Z) is kept whole, σ = sqrt(diagonal).
A covariance must be finite, symmetric, with a non-negative diagonal; an all-zero
covariance is ROS's "unknown" and is rejected (``reason="unknown_covariance"``); a zero
variance on some axes is legal (σ = 0 on those axes).
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from imrisk.schemas.codec import check_covariance
from imrisk.schemas.errors import SchemaError
from imrisk.schemas.events import Detection, Pose, now_ns
from imrisk.schemas.vocabulary import DEFAULT_CONFIG_KEY, DEFAULT_OBJECT_KEY, DEFAULT_TASK_KEY

__all__ = [
    "POSE_COV_STAMPED", "FLOAT64_MULTI_ARRAY", "BOOL", "MSG_TEXT", "msgdef", "type_description",
    "type_hash", "dds_type_name", "encode_cdr", "decode_cdr", "PoseCovMsg", "pose_cov_from_ros",
    "encode_pose_cov", "decode_pose_cov", "detection_from_pose_cov", "pose_cov_from_detection",
    "PREDICTION_LAYOUT", "RECOMMENDATION_CODES", "prediction_to_array", "encode_prediction",
    "ODOMETRY", "DIAGNOSTIC_ARRAY", "POSE_TYPES", "prediction_to_diagnostics", "encode_prediction_diagnostics",
    "OFFERED_QOS_YAML", "channel_metadata",
    "DEFAULT_OBJECT_KEY", "DEFAULT_TASK_KEY", "DEFAULT_CONFIG_KEY", "check_topic", "rotation_block_in_body_frame", "stamp_of",
]


POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
BOOL = "std_msgs/msg/Bool"
ODOMETRY = "nav_msgs/msg/Odometry"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
POSE_TYPES = (POSE_COV_STAMPED, ODOMETRY)
"""Message types a pose estimate is read from (bags, the bridge): both carry a header and
a ``PoseWithCovariance`` at ``.pose``; Odometry's twist is ignored."""

# The interface definitions of ROS 2 (rosidl .msg syntax; comments dropped). Constants
# and default values would not enter the type hash; none of these types has any.
MSG_TEXT: dict[str, str] = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/msg/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/msg/PoseWithCovariance": "Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "std_msgs/Header header\nPoseWithCovariance pose\n",
    "std_msgs/msg/Bool": "bool data\n",
    "std_msgs/msg/MultiArrayDimension": "string label\nuint32 size\nuint32 stride\n",
    "std_msgs/msg/MultiArrayLayout": "MultiArrayDimension[] dim\nuint32 data_offset\n",
    "std_msgs/msg/Float64MultiArray": "MultiArrayLayout layout\nfloat64[] data\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Twist": "Vector3 linear\nVector3 angular\n",
    "geometry_msgs/msg/TwistWithCovariance": "Twist twist\nfloat64[36] covariance\n",
    "nav_msgs/msg/Odometry": ("std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
                              "geometry_msgs/TwistWithCovariance twist\n"),
    "diagnostic_msgs/msg/KeyValue": "string key\nstring value\n",
    "diagnostic_msgs/msg/DiagnosticStatus": ("byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\n"
                                             "string name\nstring message\nstring hardware_id\nKeyValue[] values\n"),
    "diagnostic_msgs/msg/DiagnosticArray": "std_msgs/Header header\nDiagnosticStatus[] status\n",
}

# REP 2011 / type_description_interfaces FieldType ids.
_TYPE_ID = {
    "nested": 1, "int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7,
    "int64": 8, "uint64": 9, "float32": 10, "float64": 11, "char": 3, "bool": 15, "byte": 16,
    "string": 17,
}
_ARRAY, _SEQUENCE = 48, 144
_PRIM = {  # struct code, size
    "bool": ("?", 1), "byte": ("B", 1), "char": ("B", 1), "int8": ("b", 1), "uint8": ("B", 1),
    "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4), "uint32": ("I", 4),
    "int64": ("q", 8), "uint64": ("Q", 8), "float32": ("f", 4), "float64": ("d", 8),
}
MAX_SEQUENCE = 1 << 20  # elements; anything larger in a payload is rejected, not allocated


@dataclass(frozen=True, slots=True)
class _Field:
    name: str
    type: str            # a primitive name, "string", or a full "pkg/msg/Name"
    array: int | None    # None scalar, n > 0 fixed array, -1 unbounded sequence


def _parse(full_name: str, text: str) -> tuple[_Field, ...]:
    pkg = full_name.split("/")[0]
    fields = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        typ, name = line.split()[:2]
        if "=" in name:  # a constant: not a field
            continue
        array = None
        if typ.endswith("]"):
            typ, _, n = typ[:-1].partition("[")
            array = int(n) if n else -1
        if typ not in _PRIM and typ != "string":
            p, _, n = typ.rpartition("/")
            typ = f"{p or pkg}/msg/{n}"
        fields.append(_Field(name, typ, array))
    return tuple(fields)


FIELDS: dict[str, tuple[_Field, ...]] = {k: _parse(k, v) for k, v in MSG_TEXT.items()}


def _known(type_name: str) -> tuple[_Field, ...]:
    try:
        return FIELDS[type_name]
    except KeyError:
        raise SchemaError(f"known types: {', '.join(FIELDS)}", reason="unknown_kind", field="type_name",
                          value=type_name) from None


def _deps(type_name: str) -> list[str]:
    """Nested types `type_name` refers to, transitively, in first-use order."""
    out: list[str] = []

    def walk(t: str) -> None:
        for f in _known(t):
            if "/" in f.type and f.type not in out:
                out.append(f.type)
                walk(f.type)
    walk(type_name)
    return out


def msgdef(type_name: str) -> str:
    """The ``ros2msg`` schema text for an MCAP ``ros2`` file: the type's own definition,
    then each dependency after a line of 80 ``=`` and ``MSG: pkg/Name`` (as ros2 bag writes)."""
    parts = [MSG_TEXT[type_name] if type_name in MSG_TEXT else _known(type_name)]
    for d in _deps(type_name):
        pkg, _, name = d.split("/")
        parts.append("=" * 80 + f"\nMSG: {pkg}/{name}\n" + MSG_TEXT[d])
    return "\n".join(parts)


def _describe(type_name: str) -> dict[str, Any]:
    fields = []
    for f in _known(type_name):
        nested = "/" in f.type
        tid = _TYPE_ID["nested" if nested else f.type]
        if f.array == -1:
            tid += _SEQUENCE
        elif f.array:
            tid += _ARRAY
        fields.append({"name": f.name, "type": {
            "type_id": tid, "capacity": f.array if f.array and f.array > 0 else 0,
            "string_capacity": 0, "nested_type_name": f.type if nested else ""}})
    return {"type_name": type_name, "fields": fields}


def type_description(type_name: str) -> dict[str, Any]:
    """REP 2011's hashable type description: the type, then every referenced type sorted
    by name; field order as defined; no default values."""
    return {"type_description": _describe(type_name),
            "referenced_type_descriptions": [_describe(d) for d in sorted(_deps(type_name))]}


def type_hash(type_name: str) -> str:
    """``RIHS01_`` + sha256 hex of the type description serialised as JSON with Python's
    default separators (", ", ": ") and keys in definition order (REP 2011)."""
    text = json.dumps(type_description(type_name), separators=(", ", ": "), ensure_ascii=True)
    return "RIHS01_" + hashlib.sha256(text.encode()).hexdigest()


def dds_type_name(type_name: str) -> str:
    """``geometry_msgs/msg/Pose`` → ``geometry_msgs::msg::dds_::Pose_`` (rmw_zenoh's key chunk)."""
    pkg, sub, name = type_name.split("/")
    return f"{pkg}::{sub}::dds_::{name}_"


def check_topic(topic: Any, field: str = "topic") -> str:
    """A ROS 2 topic name: starts with ``/``, tokens of ``[A-Za-z0-9_]`` not starting with a
    digit, no ``//``, no trailing ``/``. (Relative names and ``~`` are not accepted here.)"""
    ok = isinstance(topic, str) and topic.startswith("/") and len(topic) > 1 and not topic.endswith("/")
    if ok:
        for tok in topic[1:].split("/"):
            if not tok or tok[0].isdigit() or not all(c.isalnum() and c.isascii() or c == "_" for c in tok):
                ok = False
                break
    if not ok:
        raise SchemaError("a ROS 2 topic looks like /object_pose (tokens of [A-Za-z0-9_], absolute)",
                          reason="bad_key", field=field, value=topic)
    return topic


# ----------------------------------------------------------------------------- CDR

def _get(value: Any, name: str) -> Any:
    if isinstance(value, Mapping):
        return value[name]
    return getattr(value, name)


def _write(buf: bytearray, type_name: str, value: Any, path: str) -> None:
    for f in FIELDS[type_name]:
        v = _get(value, f.name)
        p = f"{path}.{f.name}" if path else f.name
        if f.array is None:
            _write_one(buf, f.type, v, p)
            continue
        v = list(v)
        if f.array > 0 and len(v) != f.array:
            raise SchemaError(f"needs exactly {f.array} elements", reason="out_of_range", field=p, value=len(v))
        if f.array == -1:
            _align(buf, 4)
            buf += struct.pack("<I", len(v))
        if f.type in _PRIM and v:
            code, size = _PRIM[f.type]
            _align(buf, size)
            buf += struct.pack(f"<{len(v)}{code}", *v)
        else:
            for i, x in enumerate(v):
                _write_one(buf, f.type, x, f"{p}[{i}]")


def _align(buf: bytearray, size: int) -> None:
    pad = -(len(buf) - 4) % size
    if pad:
        buf += b"\0" * pad


def _write_one(buf: bytearray, typ: str, v: Any, path: str) -> None:
    if typ in _PRIM:
        code, size = _PRIM[typ]
        _align(buf, size)
        try:
            buf += struct.pack("<" + code, v)
        except struct.error as exc:
            raise SchemaError(f"not a {typ} ({exc})", reason="wrong_type", field=path, value=v) from None
    elif typ == "string":
        raw = str(v).encode("utf-8")
        _align(buf, 4)
        buf += struct.pack("<I", len(raw) + 1) + raw + b"\0"
    else:
        _write(buf, typ, v, path)


def encode_cdr(type_name: str, value: Any) -> bytes:
    """A message value (nested mappings or objects with the field attributes) → CDR bytes
    with the 4-byte encapsulation header ``00 01 00 00`` (CDR little-endian)."""
    _known(type_name)
    buf = bytearray(b"\x00\x01\x00\x00")
    _write(buf, type_name, value, "")
    return bytes(buf)


class _Reader:
    __slots__ = ("data", "pos", "end")

    def __init__(self, data: bytes, little: bool):
        self.data = data
        self.pos = 4
        self.end = "<" if little else ">"

    def take(self, size: int, align: int, path: str, need: str) -> int:
        if align > 1:
            self.pos += -(self.pos - 4) % align
        start = self.pos
        if start + size > len(self.data):
            raise SchemaError(f"CDR payload ends at byte {len(self.data)}, {need} needs bytes up to {start + size}",
                              reason="truncated", field=path, value=len(self.data))
        self.pos = start + size
        return start


def _read(r: _Reader, type_name: str, path: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in FIELDS[type_name]:
        p = f"{path}.{f.name}" if path else f.name
        if f.array is None:
            out[f.name] = _read_one(r, f.type, p)
            continue
        n = f.array
        if n == -1:
            at = r.take(4, 4, p, "the sequence length")
            n = struct.unpack_from(r.end + "I", r.data, at)[0]
            if n > MAX_SEQUENCE:
                raise SchemaError(f"sequence length over {MAX_SEQUENCE}", reason="out_of_range", field=p, value=n)
        if f.type in _PRIM:
            code, size = _PRIM[f.type]
            at = r.take(size * n, size if n else 1, p, f"{n} x {f.type}")
            out[f.name] = list(struct.unpack_from(f"{r.end}{n}{code}", r.data, at))
        else:
            out[f.name] = [_read_one(r, f.type, f"{p}[{i}]") for i in range(n)]
    return out


def _read_one(r: _Reader, typ: str, path: str) -> Any:
    if typ in _PRIM:
        code, size = _PRIM[typ]
        at = r.take(size, size, path, typ)
        return struct.unpack_from(r.end + code, r.data, at)[0]
    if typ == "string":
        at = r.take(4, 4, path, "the string length")
        n = struct.unpack_from(r.end + "I", r.data, at)[0]
        if n > MAX_SEQUENCE:
            raise SchemaError(f"string length over {MAX_SEQUENCE}", reason="out_of_range", field=path, value=n)
        at = r.take(n, 1, path, f"a string of {n} bytes")
        raw = r.data[at:at + n]
        if n == 0 or raw[-1] != 0:
            raise SchemaError("a CDR string ends with its NUL byte", reason="wrong_type", field=path, value=bytes(raw[-8:]))
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError:
            raise SchemaError("not UTF-8", reason="wrong_type", field=path, value=bytes(raw[:16])) from None
    return _read(r, typ, path)


def decode_cdr(type_name: str, data: bytes | bytearray | memoryview) -> dict[str, Any]:
    """CDR bytes (with encapsulation header; little- or big-endian plain CDR) → nested dicts.

    Raises SchemaError: ``truncated`` (the bytes end inside ``field``), ``wrong_type``
    (bad header, a string without NUL or not UTF-8), ``out_of_range`` (a length over
    :data:`MAX_SEQUENCE`). Trailing bytes after the message (alignment padding) are allowed.
    """
    _known(type_name)
    data = bytes(data)
    if len(data) < 4:
        raise SchemaError("shorter than the 4-byte CDR encapsulation header", reason="truncated",
                          field="encapsulation", value=len(data))
    if data[0] != 0 or data[1] not in (0, 1):
        raise SchemaError("encapsulation must be CDR_BE (00 00) or CDR_LE (00 01)", reason="wrong_type",
                          field="encapsulation", value=data[:4].hex())
    return _read(_Reader(data, data[1] == 1), type_name, "")


# ----------------------------------------------------------------------------- PoseWithCovarianceStamped

@dataclass(frozen=True, slots=True)
class PoseCovMsg:
    """The content of one PoseWithCovarianceStamped, in SI units and ROS order.

    ``stamp_ns``: header.stamp as UTC integer ns; ``position_m``: (x, y, z);
    ``orientation``: quaternion (x, y, z, w) as sent; ``covariance``: 36 row-major values.
    """

    stamp_ns: int
    frame_id: str
    position_m: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    covariance: tuple[float, ...]


def pose_cov_from_ros(msg: Any) -> PoseCovMsg:
    """From a decoded message: our `decode_cdr` dicts or mcap-ros2-support's objects."""
    h, pc = _get(msg, "header"), _get(msg, "pose")
    st, pose = _get(h, "stamp"), _get(pc, "pose")
    p, q = _get(pose, "position"), _get(pose, "orientation")
    return PoseCovMsg(
        stamp_ns=int(_get(st, "sec")) * 1_000_000_000 + int(_get(st, "nanosec")),
        frame_id=str(_get(h, "frame_id")),
        position_m=(float(_get(p, "x")), float(_get(p, "y")), float(_get(p, "z"))),
        orientation=(float(_get(q, "x")), float(_get(q, "y")), float(_get(q, "z")), float(_get(q, "w"))),
        covariance=tuple(float(x) for x in _get(pc, "covariance")),
    )


def _as_ros_value(m: PoseCovMsg) -> dict[str, Any]:
    sec, nsec = divmod(int(m.stamp_ns), 1_000_000_000)
    return {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": m.frame_id},
            "pose": {"pose": {"position": dict(zip("xyz", m.position_m)),
                              "orientation": dict(zip("xyzw", m.orientation))},
                     "covariance": list(m.covariance)}}


_PCS_BODY = struct.Struct("<7d36d")


def encode_pose_cov(m: PoseCovMsg) -> bytes:
    """PoseWithCovarianceStamped → CDR (fast path; byte-identical to `encode_cdr`)."""
    sec, nsec = divmod(int(m.stamp_ns), 1_000_000_000)
    if not -(1 << 31) <= sec < (1 << 31):
        raise SchemaError("header.stamp.sec is an int32", reason="out_of_range", field="header.stamp.sec", value=sec)
    if len(m.covariance) != 36:
        raise SchemaError("needs exactly 36 elements", reason="out_of_range", field="pose.covariance",
                          value=len(m.covariance))
    raw = m.frame_id.encode("utf-8")
    head = b"\x00\x01\x00\x00" + struct.pack("<iII", sec, nsec, len(raw) + 1) + raw + b"\0"
    head += b"\0" * (-(len(head) - 4) % 8)
    return head + _PCS_BODY.pack(*m.position_m, *m.orientation, *m.covariance)


def decode_pose_cov(data: bytes | bytearray | memoryview, type_name: str = POSE_COV_STAMPED) -> PoseCovMsg:
    """CDR PoseWithCovarianceStamped (or nav_msgs/msg/Odometry: its header and
    ``pose``; the twist is not used) → `PoseCovMsg` (SchemaError on malformed bytes)."""
    if type_name not in POSE_TYPES:
        raise SchemaError(f"pose estimates come as {', '.join(POSE_TYPES)}", reason="wrong_type", field="type_name",
                          value=type_name)
    return pose_cov_from_ros(decode_cdr(type_name, data))


def _unit_quaternion(q: Sequence[float], tol: float) -> tuple[float, float, float, float]:
    if not all(math.isfinite(x) for x in q):
        raise SchemaError("must be finite", reason="non_finite", field="pose.pose.orientation", value=tuple(q))
    n = math.sqrt(sum(x * x for x in q))
    if abs(n - 1.0) > tol:
        raise SchemaError(f"quaternion norm {n:.9g} is not 1 (tolerance {tol})", reason="non_unit_quaternion",
                          field="pose.pose.orientation", value=tuple(q))
    return tuple(x / n for x in q)  # type: ignore[return-value]


def detection_from_pose_cov(m: PoseCovMsg, *, mission_id: str, interaction_id: int,
                            object_key: str = DEFAULT_OBJECT_KEY, task_key: str = DEFAULT_TASK_KEY,
                            config_key: str = DEFAULT_CONFIG_KEY, perception: str = "ros2",
                            t_ns: int | None = None, sensor_t_ns: int | None = None,
                            quaternion_tol: float = 1e-3) -> Detection:
    """One PoseWithCovarianceStamped → one Detection (source/seq left to the publisher).

    Two clocks, two fields: ``t_ns`` is the UTC wall time of publication (now unless
    given: the contract's meaning); ``sensor_t_ns`` is the message's header.stamp unless
    given (ROS sim time stays sim time; a bag passes its log time for a zero stamp).
    The quaternion is renormalised if its norm is within ``quaternion_tol`` of 1 (float
    noise of the sender), rejected otherwise. Raises SchemaError for a non-finite
    position (``non_finite``), a covariance that is non-finite, has a negative variance,
    is not symmetric (the codec's `check_covariance` reasons), or is all zero
    (``unknown_covariance``: ROS's "covariance unknown").
    """
    for name, v in zip("xyz", m.position_m):
        if not math.isfinite(v):
            raise SchemaError("must be finite", reason="non_finite", field=f"pose.pose.position.{name}", value=v)
    q = _unit_quaternion(m.orientation, quaternion_tol)
    cov = _check_ros_covariance(m.covariance)
    sigma = tuple(float(math.sqrt(cov[i, i])) for i in range(6))
    return Detection(
        mission_id=mission_id, interaction_id=interaction_id, t_ns=now_ns() if t_ns is None else t_ns,
        sensor_t_ns=m.stamp_ns if sensor_t_ns is None else sensor_t_ns,
        object_key=object_key, task_key=task_key, config_key=config_key,
        estimated_pose=Pose(*m.position_m, *q), sigma=sigma,  # type: ignore[arg-type]
        covariance=tuple(float(x) for x in cov.ravel()), n_candidates=0, perception=perception,
        frame_id=m.frame_id)


def _check_ros_covariance(cov: Sequence[float]) -> np.ndarray:
    try:
        c = check_covariance(cov)
    except SchemaError as err:  # name the ROS field, keep the codec's reason and value
        field = "pose.covariance" + err.field[len("covariance"):] if err.field.startswith("covariance") else err.field
        raise SchemaError(str(err).split(": ", 1)[-1], reason=err.reason, field=field, value=err.value) from None
    if not c.any():
        raise SchemaError("all zero: ROS's 'covariance unknown'; imrisk needs a covariance",
                          reason="unknown_covariance", field="pose.covariance", value=0.0)
    return c


def pose_cov_from_detection(d: Detection) -> PoseCovMsg:
    """A Detection → PoseWithCovarianceStamped content (for export).

    header.stamp = the sensor's stamp (``sensor_t_ns``) when the detection has one, else
    its publication time ``t_ns``. The full covariance when the detection has one whose diagonal is σ² (σ is what the
    model saw); otherwise diag(σ²) with zero off-diagonals."""
    if d.covariance is not None and all(
            math.isclose(math.sqrt(max(d.covariance[7 * i], 0.0)), d.sigma[i], rel_tol=1e-9, abs_tol=1e-15)
            for i in range(6)):
        cov = tuple(float(x) for x in d.covariance)
    else:
        cov = tuple(float(d.sigma[i]) ** 2 if i == j else 0.0 for i in range(6) for j in range(6))
    p = d.estimated_pose
    return PoseCovMsg(stamp_of(d), d.frame_id, (p.x_m, p.y_m, p.z_m), (p.qx, p.qy, p.qz, p.qw), cov)


def stamp_of(d: Detection) -> int:
    """The time a detection is about: its sensor stamp if it has one, else its publication time."""
    return d.t_ns if d.sensor_t_ns is None else int(d.sensor_t_ns)


def rotation_block_in_body_frame(covariance: Sequence[float], quaternion_xyzw: Sequence[float]) -> np.ndarray:
    """The 3x3 rotation covariance expressed about the object's own axes: ``Rᵀ Σ_fixed R``.

    ROS's rotation covariance is about the fixed axes of ``header.frame_id``; imrisk's
    perception (producers/perception.py) measures σ_roll/pitch/yaw as rotation vectors in
    the estimated object's frame. The two diagonals agree when R is the identity or the
    block is isotropic; otherwise use this (docs/ros2.md).
    """
    from scipy.spatial.transform import Rotation

    c = np.asarray(covariance, dtype=np.float64).reshape(6, 6)[3:, 3:]
    r = Rotation.from_quat(list(quaternion_xyzw)).as_matrix()
    return r.T @ c @ r


# ----------------------------------------------------------------------------- predictions

RECOMMENDATION_CODES = {"proceed": 0.0, "re-observe": 1.0, "abort": 2.0}
PREDICTION_LAYOUT = ("p_success", "p_failure", "expected_cost", "recommendation", "ood_score",
                     "model_version", "interaction_id", "p_success_calibrated")
"""``std_msgs/msg/Float64MultiArray`` data layout of a prediction (docs/ros2.md): one
dimension labelled ``imrisk_prediction_v1``, size 8, stride 8; a null value is NaN;
recommendation 0 proceed, 1 re-observe, 2 abort."""
PREDICTION_LABEL = "imrisk_prediction_v1"


def prediction_to_array(p: Any) -> dict[str, Any]:
    """A Prediction → the Float64MultiArray value of :data:`PREDICTION_LAYOUT`."""
    def f(x: float | None) -> float:
        return math.nan if x is None else float(x)
    data = [f(p.p_success), f(p.p_failure), f(p.expected_cost), RECOMMENDATION_CODES.get(p.recommendation, math.nan),
            f(p.ood_score), float(p.model_version), float(p.interaction_id), f(p.p_success_calibrated)]
    n = len(data)
    return {"layout": {"dim": [{"label": PREDICTION_LABEL, "size": n, "stride": n}], "data_offset": 0}, "data": data}


def encode_prediction(p: Any) -> bytes:
    return encode_cdr(FLOAT64_MULTI_ARRAY, prediction_to_array(p))


DIAGNOSTIC_LEVELS = {"proceed": 0, "re-observe": 1, "abort": 2}  # OK, WARN, ERROR
DIAGNOSTIC_NAME = "imrisk/prediction"


def prediction_to_diagnostics(p: Any, *, stamp_ns: int, frame_id: str) -> dict[str, Any]:
    """A Prediction → a ``diagnostic_msgs/msg/DiagnosticArray`` value with a header (docs/ros2.md).

    ``header.stamp`` = `stamp_ns` (the stamp of the detection it answers), ``frame_id`` that
    detection's frame; one status: ``level`` OK/WARN/ERROR for proceed/re-observe/abort,
    ``name`` ``imrisk/prediction``, ``message`` the recommendation and reason,
    ``hardware_id`` the model key, ``values`` = the :data:`PREDICTION_LAYOUT` numbers as
    text (null = ``nan``) then ``status``, ``mission_id``, ``detection_source``,
    ``detection_seq``, ``ood_flag``."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    nums = dict(zip(PREDICTION_LAYOUT, prediction_to_array(p)["data"]))
    values = [{"key": k, "value": repr(float(v))} for k, v in nums.items()]
    values += [{"key": "status", "value": str(p.status)}, {"key": "mission_id", "value": str(p.mission_id)},
               {"key": "detection_source", "value": str(p.detection_source)},
               {"key": "detection_seq", "value": str(int(p.detection_seq))},
               {"key": "ood_flag", "value": "true" if p.ood_flag else "false"}]
    return {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id},
            "status": [{"level": DIAGNOSTIC_LEVELS.get(p.recommendation, 1), "name": DIAGNOSTIC_NAME,
                        "message": f"{p.recommendation}: {p.reason}"[:1000], "hardware_id": str(p.model_key),
                        "values": values}]}


def encode_prediction_diagnostics(p: Any, *, stamp_ns: int, frame_id: str) -> bytes:
    return encode_cdr(DIAGNOSTIC_ARRAY, prediction_to_diagnostics(p, stamp_ns=stamp_ns, frame_id=frame_id))


_INFINITE = "    sec: 9223372036\n    nsec: 854775807\n"
OFFERED_QOS_YAML = (
    "- history: keep_last\n  depth: 10\n  reliability: reliable\n  durability: volatile\n"
    "  deadline:\n" + _INFINITE + "  lifespan:\n" + _INFINITE + "  liveliness: automatic\n"
    "  liveliness_lease_duration:\n" + _INFINITE + "  avoid_ros_namespace_conventions: false\n")
"""The ``offered_qos_profiles`` channel metadata rosbag2 (Jazzy and later) writes: one
profile, rclcpp's default (reliable, volatile, keep-last 10, infinite durations)."""


def channel_metadata(type_name: str) -> dict[str, str]:
    """MCAP channel metadata as rosbag2 writes it: the QoS YAML and the RIHS01 type hash."""
    return {"offered_qos_profiles": OFFERED_QOS_YAML, "topic_type_hash": type_hash(type_name)}
