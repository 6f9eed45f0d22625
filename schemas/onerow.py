"""One-event payloads without per-value Arrow calls: the same bytes and verdicts as codec's reference path.

A bus mostly carries payloads of one event, and there the reference path
(`codec.encode_reference`, `codec.decode_reference`: rows → struct array → table, and
back column by column) spends its time in one Arrow call per value. This module writes
and reads the one record batch of such a payload in plain Python (`struct`), for every
kind whose columns are flat (strings, binary, integers, floats, bools, the 6x6
covariance; not Trajectory's nested lists):

- **encode** (`encode_one`): the event's values are checked by the contract's rules
  (`row_ok`, the rules of `codec.validate_rows` written over one row, with a pure-Python
  covariance check), then the batch message is written from the kind's metadata
  template (the flatbuffer of a one-row batch has a fixed layout: only the node null
  counts, buffer offsets/lengths and the body length change) and the body. The bytes
  are codec's own: the schema message `pyarrow` writes, the batch message, the
  end-of-stream marker (`tests/test_onerow.py` compares them on random events).
- **decode** (`decode_one_fast`): a payload whose schema message is byte for byte the
  contract's (current version) is read by Arrow (`read_record_batch` and
  ``validate(full=True)``: Arrow stays the judge of the bytes), then its one row's values
  are taken from the batch message's buffers, checked by `row_ok` and made an event.

Anything unusual returns None and the caller takes the reference path, which gives the
exact verdict: a value that breaks a rule (the reference path raises its SchemaError),
a Python type other than the column's exact one (an int in a float column, a numpy
float), a multi-row or older-version payload, an Arrow layout not the one written here.
A rule this module does not know sends every event of its kind to the reference path.
So verdicts, reasons, fields and values are codec's by construction; only the speed
differs.
"""

from __future__ import annotations

import math
import struct
from dataclasses import fields
from operator import itemgetter, sub
from typing import Any, Sequence

import pyarrow as pa

from . import codec
from .codec import F64, I64, U16, U32, U64, STR, BOOL, BIN, COV, QUAT_TOL, SUPPORTED_VERSIONS
from .events import EVENT_TYPES, SCHEMA_VERSION, TWIN_STATUSES, Event, Pose
from .fastinit import twin
from .vocabulary import FAILURE_MODES

__all__ = ["encode_one", "decode_one_fast", "decode_trusted", "trusted_row", "trust", "row_ok", "supports", "digest",
           "digests_of_columns", "table_of_events", "table_of_rows"]

_CONT = b"\xff\xff\xff\xff"
_EOS = _CONT + b"\x00\x00\x00\x00"
_Z8 = bytes(8)
_Z16 = bytes(16)
_PAD = [bytes(i) for i in range(8)]
_ONE8 = b"\x01" + bytes(7)
_ZCOV = bytes(16 + 8 * 36)
_isfinite = math.isfinite
_pack = struct.pack
_unpack_from = struct.unpack_from

# column type codes and their (struct format, width) for the fixed-width ones
_FIXED = {F64: ("<d", 8), I64: ("<q", 8), U64: ("<Q", 8), U32: ("<I", 4), U16: ("<H", 2)}
_PYTYPE = {F64: float, I64: int, U64: int, U32: int, U16: int, STR: str, BIN: bytes, BOOL: bool}
# a column's layout: (kind, struct format, width); kinds: fixed-width, string, binary, bool, covariance
_FIX, _STR, _BIN, _BOOL, _COVK = range(5)


def _code(typ) -> tuple[int, str, int]:
    if typ in _FIXED:
        return (_FIX, *_FIXED[typ])
    return {STR: (_STR, "", 0), BIN: (_BIN, "", 0), BOOL: (_BOOL, "", 1)}.get(typ, (_COVK, "<36d", 8 * 36))


_KNOWN_CHECKS = (None, "id", "id_list", "sigma", "nonneg", "prob", "cov", "failure_mode", "twin_status")
_COV_N = 36
_FLOAT_ONLY = {float}
MAX_TYPE_ROWS = 256  # patterns of Python types per kind remembered as needing no conversion
#: The envelope: the first five columns of every kind this module covers, in this order.
ENVELOPE = ("source", "seq", "mission_id", "interaction_id", "t_ns")


class _Plan:
    """Everything about one kind's one-row batch that does not depend on the values."""

    __slots__ = ("kind", "cols", "types", "pytypes", "rules", "type_rows", "poses", "getters", "parts", "prefix", "meta",
                 "meta_len", "codes", "nodes_at", "bufs_at", "body_len_at", "n_nodes", "n_bufs", "nodes_fmt", "bufs_fmt",
                 "schema", "twin", "vary", "strs", "covs", "templates")


def _field_offsets(meta, table: int, size: int, least: int) -> tuple[int, ...] | None:
    """The field offsets of the flatbuffer table at ``table`` (from its vtable), or None
    if the vtable lies outside ``meta`` or has fewer than ``least`` fields."""
    vt = table - _unpack_from("<i", meta, table)[0]
    if vt < 0 or vt + 4 > size:
        return None
    vsize = _unpack_from("<H", meta, vt)[0]
    nf = (vsize - 4) // 2
    if vsize < 4 or vt + vsize > size or nf < least:
        return None
    return _unpack_from(f"<{nf}H", meta, vt + 4)


def _parse_meta(meta) -> tuple[int, int, int, int, int, int, int, int] | None:
    """A RecordBatch message's flatbuffer → (version, rows, nodes_at, n_nodes, bufs_at,
    n_bufs, body_len, body_len_at), or None if it is not a plain uncompressed one."""
    size = len(meta)
    if size < 16:
        return None
    root = _unpack_from("<I", meta, 0)[0]
    if root + 4 > size:
        return None
    fo = _field_offsets(meta, root, size, 4)
    if fo is None:
        return None
    if not (fo[0] and fo[1] and fo[2] and fo[3]) or any(fo[4:]):  # version, header type, header, body length; no custom metadata
        return None
    version = _unpack_from("<h", meta, root + fo[0])[0]
    if meta[root + fo[1]] != 3:  # MessageHeader.RecordBatch
        return None
    hp = root + fo[2]
    hdr = hp + _unpack_from("<I", meta, hp)[0]
    body_len_at = root + fo[3]
    body_len = _unpack_from("<q", meta, body_len_at)[0]
    if hdr + 4 > size:
        return None
    fo = _field_offsets(meta, hdr, size, 3)
    if fo is None:
        return None
    if not (fo[0] and fo[1] and fo[2]) or any(fo[3:]):  # length, nodes, buffers; no compression, no variadic counts
        return None
    rows = _unpack_from("<q", meta, hdr + fo[0])[0]
    out = [version, rows]
    for f in (fo[1], fo[2]):
        p = hdr + f
        v = p + _unpack_from("<I", meta, p)[0]
        if v + 4 > size:
            return None
        n = _unpack_from("<I", meta, v)[0]
        if v + 4 + 16 * n > size:
            return None
        out += [v + 4, n]
    return (*out, body_len, body_len_at)


def _zero(typ):
    return {F64: 0.0, I64: 0, U64: 0, U32: 0, U16: 0, STR: "", BIN: b"", BOOL: False}.get(typ, [0.0] * _COV_N)


def _build(kind: str) -> _Plan | None:
    parts = codec._PARTS[kind]
    cols = [c for p in parts for c in p.cols]
    if any(c.type not in _PYTYPE and c.type != COV for c in cols) or any(c.check not in _KNOWN_CHECKS for c in cols):
        return None  # nested lists, or a rule this module does not know: the reference path
    schema = codec.arrow_schema(kind)
    pl = _Plan()
    pl.schema = schema
    pl.kind, pl.cols, pl.parts = kind, tuple(c.name for c in cols), parts
    pl.types = tuple(c.type for c in cols)
    pl.codes = tuple(_code(c.type) for c in cols)
    pl.pytypes = tuple(_PYTYPE.get(c.type) for c in cols)
    idx = {c.name: i for i, c in enumerate(cols)}
    pl.rules = _rules(cols)
    pl.type_rows = set()
    pl.poses = tuple((p.attr, tuple(idx[c.name] for c in p.cols)) for p in parts if p.shape == "pose")
    pl.twin = (idx["n_sims"], idx["n_success"], idx["status"]) if kind == "twin" else None
    pl.getters = tuple((p.attr, p.shape) for p in parts)
    if pl.cols[:len(ENVELOPE)] != ENVELOPE:  # a row's envelope is read by position (`batch_intake`)
        return None
    sink = pa.BufferOutputStream()
    pa.ipc.new_stream(sink, schema).close()
    pl.prefix = sink.getvalue().to_pybytes()[:-8]
    # the metadata template: a one-row batch as pyarrow writes it
    arrays = [pa.array([_zero(c.type)], c.type) for c in cols]
    ser = pa.RecordBatch.from_arrays(arrays, schema=schema).serialize().to_pybytes()
    meta_len = _unpack_from("<i", ser, 4)[0]
    meta = ser[8:8 + meta_len]
    parsed = _parse_meta(meta)
    if parsed is None or parsed[1] != 1:
        return None
    _, _, pl.nodes_at, pl.n_nodes, pl.bufs_at, pl.n_bufs, _, pl.body_len_at = parsed
    pl.meta, pl.meta_len = meta, meta_len
    pl.nodes_fmt, pl.bufs_fmt = f"<{2 * pl.n_nodes}q", f"<{2 * pl.n_bufs}q"
    # the writer below must reproduce pyarrow's bytes exactly, or this kind keeps the reference path
    if _batch_message(pl, [_zero(t) for t in pl.types]) != ser:
        return None
    # what decides a message's layout: the nulls of nullable columns, the byte lengths of strings
    pl.strs = tuple(i for i, (code, _, _) in enumerate(pl.codes) if code in (_STR, _BIN))
    pl.covs = tuple(i for i, (code, _, _) in enumerate(pl.codes) if code == _COVK)
    pl.vary = tuple(i for i, c in enumerate(cols) if c.nullable and i not in pl.strs)
    pl.templates = {}
    return pl


_PLANS: dict[str, _Plan | None] = {}
_BY_PREFIX: dict[bytes, _Plan] = {}
_BY_PREFIX_LEN: dict[int, tuple[_Plan, ...]] = {}  # schema message length -> the plans of that length


def _plan(kind: str) -> _Plan | None:
    try:
        return _PLANS[kind]
    except KeyError:
        pass
    pl = _PLANS[kind] = _build(kind)  # a whole plan or None, assigned at once (threads may build it twice)
    return pl


def _init() -> None:
    for kind in codec._PARTS:
        pl = _plan(kind)
        if pl is not None:
            _BY_PREFIX[pl.prefix] = pl
    for prefix, pl in _BY_PREFIX.items():
        _BY_PREFIX_LEN[len(prefix)] = _BY_PREFIX_LEN.get(len(prefix), ()) + (pl,)


def supports(kind: str) -> bool:
    """Whether one-event payloads of `kind` take this module's path (else codec's reference path)."""
    return _plan(kind) is not None


# ----------------------------------------------------------------------------- rules

_DIAG = itemgetter(0, 7, 14, 21, 28, 35)
_UPPER = itemgetter(*(6 * i + j for i in range(6) for j in range(i + 1, 6)))
_LOWER = itemgetter(*(6 * j + i for i in range(6) for j in range(i + 1, 6)))


def _cov_ok(v) -> bool:
    """`codec.check_covariance`'s rules on 36 Python floats (finite, diagonal >= 0,
    symmetric: |c[i,j] - c[j,i]| <= 1e-9 * max(1, max |c|), the same float operations);
    False = let codec decide."""
    # a non-finite value makes the sum non-finite (a finite sum: all finite; an overflow asks each)
    if not (_isfinite(sum(v)) or all(map(_isfinite, v))) or min(_DIAG(v)) < 0:
        return False
    upper, lower = _UPPER(v), _LOWER(v)
    if upper == lower:  # exactly symmetric (as most are): every difference is 0 <= tol
        return True
    tol = 1e-9 * max(1.0, max(map(abs, v)))
    return max(map(abs, map(sub, upper, lower))) <= tol


def _picker(idx):
    """vals -> the tuple of vals at idx (always a tuple)."""
    if not idx:
        return lambda vals: ()
    if len(idx) == 1:
        i = idx[0]
        return lambda vals: (vals[i],)
    return itemgetter(*idx)


def _rules(cols) -> tuple:
    """The contract's value rules of one kind, grouped: (required, finite floats, floats
    >= 0, floats in [0, 1], ids, others) as pickers over a row's values."""
    def where(pred):
        return _picker([i for i, c in enumerate(cols) if pred(c)])
    floats = lambda chk: where(lambda c: c.type == F64 and c.check == chk)  # noqa: E731
    return (where(lambda c: not c.nullable),
            where(lambda c: c.type == F64), floats("sigma"), floats("nonneg"), floats("prob"),
            where(lambda c: c.check == "id"),
            tuple((i, c.check) for i, c in enumerate(cols) if c.check in ("cov", "failure_mode", "twin_status", "id_list")))


def row_ok(pl: _Plan, vals: list) -> bool:
    """True if one row (values in column order) passes every value rule of the contract
    (`codec.validate_rows`); False if any rule might refuse it (codec then says which).
    By the kind's checker written out once (`_checker`): the verdict of `_row_ok_by_rules`."""
    ok = _CHECKERS.get(pl.kind)
    if ok is None:
        ok = _CHECKERS[pl.kind] = _checker(pl)
    return ok(vals)


_CHECKERS: dict[str, Any] = {}


def _bad_id_list(v: str) -> bool:
    return v.count(",") >= 64 or not all(codec._ID.match(x) for x in v.split(","))


# per column rule: the condition under which a (non-null) value breaks it
_REFUSED = {"sigma": "{x} < 0", "nonneg": "{x} < 0", "prob": "({x} < 0.0 or {x} > 1.0)", "id": "not _match({x})",
            "cov": f"(len({{x}}) != {_COV_N} or not _cov_ok({{x}}))", "failure_mode": "{x} not in _FAILURE_MODES",
            "twin_status": "{x} not in _TWIN_STATUSES", "id_list": "_bad_id_list({x})"}


def _checker(pl: _Plan):
    """``vals -> bool`` for one kind: `_row_ok_by_rules` written out column by column (no
    pickers, no lists; every rule a conjunct, so the order does not change the verdict; the
    quaternion norm by codec's expression, for the same rounding; a float column's range rule and its
    finiteness as one chained comparison, which NaN and the infinities fail)."""
    cols = [c for part in pl.parts for c in part.cols]
    lines = []
    add = lines.append
    req = [i for i, c in enumerate(cols) if not c.nullable]
    if req:
        add(f"if {' or '.join(f'v[{i}] is None' for i in req)}: return False")
    for i, c in enumerate(cols):
        x = f"v[{i}]"
        guard = "" if not c.nullable else f"{x} is not None and "
        ranged = c.type == F64 and c.check in ("sigma", "nonneg", "prob")
        if ranged:  # finite and in range in one chained comparison (NaN fails every comparison)
            add(f"if {guard}not 0.0 <= {x} {'<= 1.0' if c.check == 'prob' else '< _INF'}: return False")
        elif c.type == F64:
            add(f"if {guard}not _isf({x}): return False")
        # the column's own rule, as a condition on x (the range rules are the float columns')
        refused = None if c.check in ("sigma", "nonneg", "prob") else _REFUSED.get(c.check)
        if refused is not None:
            add(f"if {x} and {refused.format(x=x)}: return False" if c.check == "id_list"
                else f"if {guard}{refused.format(x=x)}: return False")
    add("if v[5] not in _VERSIONS: return False")  # schema_version (the envelope's sixth column)
    for _, ix in pl.poses:
        ps = [f"v[{i}]" for i in ix]
        add(f"if not ({' is None and '.join(ps)} is None):")
        add(f"    if {' is None or '.join(ps)} is None: return False")
        q = ps[3:]
        add(f"    if abs(_sqrt({' + '.join(f'{a} * {a}' for a in q)}) - 1.0) > _QUAT_TOL: return False")
    if pl.twin is not None:
        n, k, status = (f"v[{i}]" for i in pl.twin)
        add(f"if {k} > {n} or ({status} == 'ok') != ({n} > 0): return False")
    add("return True")
    src = "def ok(v):\n" + "".join(f"    {ln}\n" for ln in lines)
    scope = {"_isf": _isfinite, "_match": codec._ID.match, "_cov_ok": _cov_ok, "_FAILURE_MODES": FAILURE_MODES,
             "_TWIN_STATUSES": TWIN_STATUSES, "_bad_id_list": _bad_id_list, "_VERSIONS": SUPPORTED_VERSIONS,
             "_sqrt": math.sqrt, "_QUAT_TOL": QUAT_TOL, "_INF": math.inf}
    exec(compile(src, f"<onerow checker {pl.kind}>", "exec"), scope)
    return scope["ok"]


def _row_ok_by_rules(pl: _Plan, vals: list) -> bool:
    """`row_ok` by the plan's rule pickers (the reference for `_checker`)."""
    required, floats, sigma, nonneg, prob, ids, others = pl.rules
    if None in required(vals):
        return False
    fs = [x for x in floats(vals) if x is not None]
    if not all(map(_isfinite, fs)):
        return False
    for group in (sigma, nonneg):
        g = [x for x in group(vals) if x is not None]
        if g and min(g) < 0:
            return False
    g = [x for x in prob(vals) if x is not None]
    if g and (min(g) < 0.0 or max(g) > 1.0):
        return False
    match = codec._ID.match
    for v in ids(vals):
        if v is not None and not match(v):
            return False
    for i, check in others:
        v = vals[i]
        if v is None:
            continue
        if check == "cov":
            if len(v) != _COV_N or not _cov_ok(v):
                return False
        elif check == "failure_mode":
            if v not in FAILURE_MODES:
                return False
        elif check == "twin_status":
            if v not in TWIN_STATUSES:
                return False
        elif v and (v.count(",") >= 64 or not all(match(x) for x in v.split(","))):  # id_list
            return False
    if vals[5] not in SUPPORTED_VERSIONS:  # schema_version (the envelope's sixth column)
        return False
    for _, ix in pl.poses:
        p = [vals[i] for i in ix]
        if p[0] is None and all(x is None for x in p):
            continue
        if None in p:
            return False
        q = p[3:]
        norm = math.sqrt(sum(x * x for x in q))  # codec's expression, for the same rounding
        if abs(norm - 1.0) > QUAT_TOL:
            return False
    if pl.twin is not None:
        n, k, status = (vals[i] for i in pl.twin)
        if k > n or (status == "ok") != (n > 0):
            return False
    return True


# ----------------------------------------------------------------------------- encode

def _values(pl: _Plan, ev: Event) -> list | None:
    """The event's values in column order, or None if one is not of its column's exact
    Python type (the reference path converts or refuses it): by the kind's reader written
    out once (`_valuer`), the same as `_values_by_loop`."""
    read = _VALUERS.get(pl.kind)
    if read is None:
        read = _VALUERS[pl.kind] = _valuer(pl)
    vals = read(ev)
    return None if vals is None else _typed(pl, vals)


_VALUERS: dict[str, Any] = {}


def _valuer(pl: _Plan):
    """``ev -> its values in column order, or None`` for one kind: the shape checks of
    `_values_by_loop` written out attribute by attribute (no loop, no per-value getattr)."""
    pre, parts = [], []
    for i, (attr, shape) in enumerate(pl.getters):
        if shape == "scalar":
            parts.append(f"ev.{attr}")
        elif shape == "pose":
            pre.append(f"    v{i} = ev.{attr}\n    if v{i} is None:\n        v{i} = _N7\n"
                       f"    elif type(v{i}) is _Pose:\n"
                       f"        v{i} = (v{i}.x_m, v{i}.y_m, v{i}.z_m, v{i}.qx, v{i}.qy, v{i}.qz, v{i}.qw)\n"
                       f"    else:\n        return None")
            parts.append(f"*v{i}")
        elif shape == "sigma":
            pre.append(f"    v{i} = ev.{attr}\n    if type(v{i}) is not tuple or len(v{i}) != 6:\n        return None")
            parts.append(f"*v{i}")
        else:  # the covariance
            pre.append(f"    v{i} = ev.{attr}\n    if v{i} is not None:\n"
                       f"        if type(v{i}) is not tuple or len(v{i}) != _COV_N:\n            return None\n"
                       f"        if {{*map(type, v{i})}} != _FLOAT_ONLY:\n"
                       f"            v{i} = tuple(_as_float(x) for x in v{i})\n"
                       f"            if None in v{i}:\n                return None")
            parts.append(f"v{i}")
    src = "def read(ev):\n" + "".join(p + "\n" for p in pre) + f"    return [{', '.join(parts)}]\n"
    scope = {"_N7": (None,) * 7, "_Pose": Pose, "_COV_N": _COV_N, "_FLOAT_ONLY": _FLOAT_ONLY, "_as_float": _as_float}
    exec(compile(src, f"<onerow values {pl.kind}>", "exec"), scope)
    return scope["read"]


def _values_by_loop(pl: _Plan, ev: Event) -> list | None:
    """The reference of `_values`: the getters walked one by one."""
    vals: list[Any] = []
    add, extend = vals.append, vals.extend
    for attr, shape in pl.getters:
        v = getattr(ev, attr)
        if shape == "scalar":
            add(v)
        elif shape == "pose":
            if v is None:
                extend((None,) * 7)
            elif type(v) is Pose:
                extend((v.x_m, v.y_m, v.z_m, v.qx, v.qy, v.qz, v.qw))
            else:
                return None
        elif shape == "sigma":
            if type(v) is not tuple or len(v) != 6:
                return None
            extend(v)
        else:  # the covariance
            if v is not None:
                if type(v) is not tuple or len(v) != _COV_N:
                    return None
                if {*map(type, v)} != _FLOAT_ONLY:
                    v = tuple(_as_float(x) for x in v)
                    if None in v:
                        return None
            add(v)
    return _typed(pl, vals)


def _typed(pl: _Plan, vals: list) -> list | None:
    """``vals`` with ints of float columns made floats, or None if a value is not of its
    column's exact Python type."""
    types = tuple(map(type, vals))
    if types in pl.type_rows:  # a pattern of exact types (and nulls) seen before
        return vals
    for k, (v, t) in enumerate(zip(vals, pl.pytypes)):
        if v is not None and t is not None and type(v) is not t:
            if t is not float:
                return None
            v = vals[k] = _as_float(v)
            if v is None:
                return None
    if types == tuple(map(type, vals)) and len(pl.type_rows) < MAX_TYPE_ROWS:
        pl.type_rows.add(types)  # nothing was converted: this pattern needs no look next time
    return vals


def _as_float(x) -> float | None:
    """An int Arrow converts to a double exactly (|x| <= 2**53) as that double, a float as
    itself; anything else None (the reference path converts or refuses it)."""
    if type(x) is float:
        return x
    if type(x) is int and -2**53 <= x <= 2**53:
        return float(x)
    return None


MAX_TEMPLATES = 256  # message layouts remembered per kind (null patterns x string lengths)


class _Template:
    """A one-row batch message of one layout: the bytes up to the body (whose metadata
    is fixed by the layout) and one `struct` that packs the body from the row's values
    (strings encoded, the covariance packed) and constants (the strings' offsets)."""

    __slots__ = ("head", "st", "get", "consts")


def _template(pl: _Plan, row: list, message: bytes) -> _Template | None:
    """The template of `row`'s layout (``row``: values with strings as bytes and the
    covariance packed), checked against ``message`` (what `_batch_message` wrote)."""
    fmt = ["<"]
    idx: list[int] = []
    consts: list[bytes] = []
    base = len(row)
    for i, (v, (code, cfmt, width)) in enumerate(zip(row, pl.codes)):
        if v is None:
            fmt.append(f"{16 + width if code == _COVK else 16}x")
        elif code == _FIX:
            fmt.append(cfmt[1] + (f"{-width % 8}x" if width % 8 else ""))
            idx.append(i)
        elif code == _STR or code == _BIN:
            n = len(v)
            fmt.append(f"8s{n}s{-n % 8}x")
            idx += (base + len(consts), i)
            consts.append(_pack("<ii", 0, n))
        elif code == _BOOL:
            fmt.append("?7x")
            idx.append(i)
        else:
            fmt.append(f"{width}s")
            idx.append(i)
    t = _Template()
    t.st = struct.Struct("".join(fmt))
    t.head = message[:len(message) - t.st.size]
    t.consts = consts
    t.get = _picker(idx)
    try:
        if t.head + t.st.pack(*t.get(row + consts)) != message:
            return None
    except struct.error:
        return None
    return t


def _message(pl: _Plan, vals: list) -> bytes:
    """`_batch_message`'s bytes, from the template of the row's layout once it is known."""
    row = list(vals)
    for i in pl.strs:
        v = row[i]
        if type(v) is str:
            row[i] = v.encode("utf-8")
    for i in pl.covs:
        v = row[i]
        if v is not None:
            row[i] = _pack("<36d", *v)
    key = (tuple(-1 if row[i] is None else len(row[i]) for i in pl.strs), tuple(row[i] is None for i in pl.vary))
    t = pl.templates.get(key)
    if t is None:
        message = _batch_message(pl, vals)
        if len(pl.templates) < MAX_TEMPLATES:
            t = _template(pl, row, message)
            if t is not None:
                pl.templates[key] = t
        return message
    return t.head + t.st.pack(*t.get(row + t.consts))


def _batch_message(pl: _Plan, vals: list) -> bytes:
    """The IPC message of a one-row record batch of `vals` (raises struct.error or
    UnicodeEncodeError where Arrow would refuse a value)."""
    body: list[bytes] = []
    add = body.append
    nodes: list[int] = []
    bufs: list[int] = []
    pos = 0
    for v, (code, fmt, width) in zip(vals, pl.codes):
        if code == _FIX:
            if v is None:
                nodes += (1, 1)
                bufs += (pos, 1, pos + 8, width)
                add(_Z16)
                pos += 16
            else:
                nodes += (1, 0)
                bufs += (pos, 0, pos, width)
                add(_pack(fmt, v) + _PAD[-width % 8])
                pos += 8
        elif code == _STR or code == _BIN:
            if v is None:
                nodes += (1, 1)
                bufs += (pos, 1, pos + 8, 8, pos + 16, 0)
                add(_Z16)
                pos += 16
            else:
                b = v.encode("utf-8") if code == _STR else v
                n = len(b)
                nodes += (1, 0)
                bufs += (pos, 0, pos, 8, pos + 8, n)
                pad = -n % 8
                add(_pack("<ii", 0, n) + b + _PAD[pad])
                pos += 8 + n + pad
        elif code == _BOOL:
            if v is None:
                nodes += (1, 1)
                bufs += (pos, 1, pos + 8, 1)
                add(_Z16)
                pos += 16
            else:
                nodes += (1, 0)
                bufs += (pos, 0, pos, 1)
                add(_ONE8 if v else _Z8)
                pos += 8
        else:  # the covariance: fixed_size_list<double, 36>
            if v is None:
                nodes += (1, 1, _COV_N, _COV_N)
                bufs += (pos, 1, pos + 8, 5, pos + 16, width)
                add(_ZCOV)
                pos += 16 + width
            else:
                nodes += (1, 0, _COV_N, 0)
                bufs += (pos, 0, pos, 0, pos, width)
                add(_pack(fmt, *v))
                pos += width
    meta = bytearray(pl.meta)
    struct.pack_into(pl.nodes_fmt, meta, pl.nodes_at, *nodes)
    struct.pack_into(pl.bufs_fmt, meta, pl.bufs_at, *bufs)
    struct.pack_into("<q", meta, pl.body_len_at, pos)
    return b"".join((_CONT, _pack("<i", pl.meta_len), meta, *body))


def encode_one(ev: Event) -> bytes | None:
    """One event → codec's payload bytes, or None (the reference path decides: a value
    that breaks a rule, a type it must convert, a kind this module does not write)."""
    pl = _PLANS.get(ev.KIND) or _plan(ev.KIND)
    if pl is None:
        return None
    vals = _values(pl, ev)
    if vals is None or not row_ok(pl, vals):
        return None
    try:
        return b"".join((pl.prefix, _message(pl, vals), _EOS))
    except (struct.error, UnicodeEncodeError, OverflowError):
        return None


# ----------------------------------------------------------------------------- decode

class _Layout:
    """Where one row's values lie in the body of a batch message with given metadata:
    one `struct` read of the whole body, then the columns that need more than a pick."""

    __slots__ = ("st", "pick", "get", "nulls", "strs", "bools", "covs", "zeros", "body_len", "trusted")


_LAYOUTS: dict[bytes, _Layout] = {}
MAX_LAYOUTS = 1024  # distinct batch metadata remembered (string lengths and null patterns); the oldest goes first


def _remember(cache: dict, key, value) -> None:
    """Into a bounded cache, forgetting the oldest entry when full (a bus whose string
    lengths drift keeps the metadata it sees now, not the first 1024 it saw)."""
    if len(cache) >= MAX_LAYOUTS:
        try:
            del cache[next(iter(cache))]
        except (StopIteration, KeyError, RuntimeError):  # another thread emptied it meanwhile
            pass
    cache[key] = value


def _layout(pl: _Plan, meta: bytes) -> _Layout | None:
    """The layout of a one-row batch message's body from its metadata (Arrow already
    validated the message), or None for anything but non-overlapping buffers in column
    order (what Arrow's writers write; another layout goes to the reference path)."""
    parsed = _parse_meta(meta)
    if parsed is None:
        return None
    _, rows, nodes_at, n_nodes, bufs_at, n_bufs, body_len, _ = parsed
    if rows != 1 or n_nodes != pl.n_nodes or n_bufs != pl.n_bufs:
        return None
    nodes = _unpack_from(pl.nodes_fmt, meta, nodes_at)
    bufs = _unpack_from(pl.bufs_fmt, meta, bufs_at)
    fmt = ["<"]
    at = 0  # the body offset the format has reached
    k = 0  # items the format yields so far

    def read(off: int, code: str, size: int) -> int:
        nonlocal at, k
        if off < at:
            raise ValueError("buffers out of order or overlapping")
        if off > at:
            fmt.append(f"{off - at}x")
        fmt.append(code)
        at = off + size
        k += 1
        return k - 1

    lay = _Layout()
    pick, nulls, strs, bools, covs, zeros = [], [], [], [], [], []
    trusted = True  # see `_TRUSTED`
    ni = bi = 0
    try:
        for col, (code, cfmt, width) in enumerate(pl.codes):
            length, null = nodes[ni], nodes[ni + 1]
            if length != 1 or null > 1 or (null and bufs[bi + 1] < 1):
                return None
            if not null and bufs[bi + 1]:
                trusted = False  # a validity bitmap beside a null count of 0: Arrow judges its bits
            if code == _COVK:
                clen, cnulls = nodes[ni + 2], nodes[ni + 3]
                off, n = bufs[bi + 4], bufs[bi + 5]
                if clen != _COV_N or (not null and (cnulls or n < width)):
                    return None
                if null:
                    j = read(bufs[bi], "B", 1)
                    nulls.append((col, j))
                    if cnulls != _COV_N or bufs[bi + 3] != 5:
                        trusted = False
                    else:  # the 36 child values are null too: their bitmap must say so
                        zeros.append(read(bufs[bi + 2], "5s", 5))
                else:
                    if bufs[bi + 3]:
                        trusted = False
                    j = read(off, f"{width}s", width)
                    covs.append((col, j))
                ni += 4
                bi += 6
            elif null:
                j = read(bufs[bi], "B", 1)  # the validity byte: its bit must say null
                nulls.append((col, j))
                if code in (_STR, _BIN):  # a null string's offsets are checked too: [0, 0] over no data
                    if bufs[bi + 3] < 8 or bufs[bi + 5]:
                        trusted = False
                    else:
                        zeros.append(read(bufs[bi + 2], "8s", 8))
                ni += 2
                bi += 6 if code in (_STR, _BIN) else 4
            elif code == _STR or code == _BIN:
                ooff, on, doff, dn = bufs[bi + 2:bi + 6]
                if on < 8:
                    return None
                jo = read(ooff, "i", 4)  # the two offsets as ints, in the body's one read
                read(ooff + 4, "i", 4)
                j = read(doff, f"{dn}s", dn)
                strs.append((col, jo, j, code == _STR, dn))
                ni += 2
                bi += 6
            else:
                off, n = bufs[bi + 2], bufs[bi + 3]
                if n < width:
                    return None
                j = read(off, "B" if code == _BOOL else cfmt[1], width if code != _BOOL else 1)
                if code == _BOOL:
                    bools.append((col, j))
                ni += 2
                bi += 4
            pick.append(j)
        if at > body_len:
            return None
        lay.st = struct.Struct("".join(fmt))
    except (ValueError, struct.error):
        return None
    lay.pick, lay.nulls, lay.strs, lay.bools, lay.covs = tuple(pick), tuple(nulls), tuple(strs), tuple(bools), tuple(covs)
    lay.get = itemgetter(*pick) if len(pick) > 1 else (lambda t, j=pick[0]: (t[j],))  # the picks in one C call
    lay.zeros, lay.body_len, lay.trusted = tuple(zeros), body_len, trusted
    return lay


def _read_values(pl: _Plan, meta: bytes, body: bytes) -> list | None:
    """The one row's values from a batch message that Arrow already validated, or None."""
    lay = _LAYOUTS.get(meta)
    if lay is None:
        lay = _layout(pl, meta)
        if lay is None:
            return None
        _remember(_LAYOUTS, meta, lay)
    return _values_of(pl, lay, body)


def _values_of(pl: _Plan, lay: _Layout, body: bytes, at: int = 0) -> list | None:
    """The row's values from the body that starts at ``at`` of ``body`` (read in place)."""
    if len(body) - at < lay.st.size:
        return None
    t = lay.st.unpack_from(body, at)
    for j in lay.zeros:
        if t[j].count(0) != len(t[j]):  # a null's inner bitmap or offsets not all zero
            return None
    vals = list(lay.get(t))
    for col, j in lay.nulls:
        if t[j] & 1:  # null count 1 but the validity bit says valid: let the reference path judge
            return None
        vals[col] = None
    for col, jo, j, is_str, dn in lay.strs:
        a, b = t[jo], t[jo + 1]
        raw = t[j]
        if a or b != dn:
            if not 0 <= a <= b <= dn:
                return None
            raw = raw[a:b]
        if is_str:
            try:
                vals[col] = raw.decode("utf-8")
            except UnicodeDecodeError:
                return None
        else:
            vals[col] = raw
    for col, j in lay.bools:
        vals[col] = bool(t[j] & 1)
    for col, j in lay.covs:
        vals[col] = _unpack_from("<36d", t[j])
    return vals


def _event(pl: _Plan, vals: list) -> Event:
    """Values in column order → the event (as `codec._event` builds it from a row): by a
    constructor written out once per kind (`_maker`), the same as `_event_by_loop`."""
    return _maker_of(pl)(vals)


_MAKERS: dict[str, Any] = {}


def _maker_of(pl: _Plan):
    """The kind's written-out constructor (`_maker`), made once."""
    make = _MAKERS.get(pl.kind)
    if make is None:
        make = _MAKERS[pl.kind] = _maker(pl)
    return make


def _tuple_covs(pl: _Plan, cols: list[list]) -> bool:
    """The covariance columns' lists made tuples, in place (as the events hold them);
    False if one holds a null inside (the reference path names it)."""
    for i in pl.covs:
        col = cols[i]
        for r, v in enumerate(col):
            if v is not None:
                if None in v:
                    return False
                col[r] = tuple(v)
    return True


def _maker(pl: _Plan):
    """``vals -> event`` for one kind, written out (no loop, no dict): the object its
    constructor makes from those keyword arguments. Where the kind and `Pose` have twins
    (`fastinit.twin`) and the columns are every field, built as the twins, one STORE_ATTR a
    slot, without the call of ``__init__`` (its 16-odd keywords matched by name)."""
    cls = EVENT_TYPES[pl.kind]
    tw, ptw = twin(cls), twin(Pose)
    direct = (tw is not None and ptw is not None and {f.name for f in fields(cls)} == {a for a, _ in pl.getters})
    args, lines, i = [], [], 0
    for attr, shape in pl.getters:
        if shape == "pose":
            vs = [f"v[{i + k}]" for k in range(7)]
            args.append(f"{attr}=None if v[{i}] is None else _Pose({', '.join(vs)})")
            lines += [f"    if v[{i}] is None:", f"        o.{attr} = None", "    else:", "        p = _new(_PT)",
                      *(f"        p.{n} = {x}" for n, x in zip(_POSE_FIELDS, vs)),
                      "        p.__class__ = _Pose", f"        o.{attr} = p"]
            i += 7
        elif shape == "sigma":
            args.append(f"{attr}=({', '.join(f'v[{i + k}]' for k in range(6))},)")
            lines.append(f"    o.{attr} = ({', '.join(f'v[{i + k}]' for k in range(6))},)")
            i += 6
        else:  # a scalar, or the covariance (a tuple of 36 floats, or None)
            args.append(f"{attr}=v[{i}]")
            lines.append(f"    o.{attr} = v[{i}]")
            i += 1
    if direct:
        src = "def make(v):\n    o = _new(_T)\n" + "\n".join(lines) + "\n    o.__class__ = _cls\n    return o\n"
    else:
        src = f"def make(v):\n    return _cls({', '.join(args)})\n"
    scope = {"_cls": cls, "_Pose": Pose, "_T": tw, "_PT": ptw, "_new": object.__new__}
    exec(compile(src, f"<onerow maker {pl.kind}>", "exec"), scope)
    return scope["make"]


_POSE_FIELDS = tuple(f.name for f in fields(Pose))  # in the order the pose columns hold them


def events_from_columns(kind: str, names: Sequence[str], cols: list[list]) -> list[Event] | None:
    """Columns of the current contract's `kind` (``names`` in its order, each a Python list,
    rows already validated) → the events `codec._event` makes of them; None if `names`
    is not exactly the contract's columns (an older version: the caller's way)."""
    cols = columns_of(kind, names, cols)
    return None if cols is None else events_of_columns(kind, cols)


def events_of_columns(kind: str, cols: list[list]) -> list[Event]:
    """`columns_of` columns (already made ready) → their events, row by row."""
    make = _maker_of(_plan(kind))
    return [make(vals) for vals in zip(*cols)]


# ----------------------------------------------------------------------------- digests

def _flattener(pl: _Plan):
    """``event -> its values in column order`` (a tuple) for one kind, written out: the
    inverse of `_maker`, the values a column-by-column read of its row gives."""
    parts, scope = [], {"_N7": (None,) * 7}
    for attr, shape in pl.getters:
        if shape == "pose":
            parts.append(f"*(_N7 if e.{attr} is None else (e.{attr}.x_m, e.{attr}.y_m, e.{attr}.z_m, e.{attr}.qx, "
                         f"e.{attr}.qy, e.{attr}.qz, e.{attr}.qw))")
        elif shape == "sigma":
            parts.append(f"*e.{attr}")
        else:
            parts.append(f"e.{attr}")
    src = f"def flat(e):\n    return ({', '.join(parts)},)\n"
    exec(compile(src, f"<onerow flattener {pl.kind}>", "exec"), scope)
    return scope["flat"]


_FLATTENERS: dict[str, Any] = {}


def digest(ev: Event) -> int:
    """What an intake remembers of an accepted event to tell a conflicting duplicate from a
    plain one: the hash of its values in column order, so a row never made an event
    (`digests_of_columns`) has the same digest as the event a one-by-one path made of it
    (``hash(ev)`` for a kind this module does not cover: its rows are always made events)."""
    flat = _flattener_of(ev.KIND)
    return hash(ev) if flat is None else hash(flat(ev))


def _flattener_of(kind: str):
    """The kind's `_flattener`, made once; None for a kind this module does not cover."""
    flat = _FLATTENERS.get(kind)
    if flat is None:
        pl = _plan(kind)
        if pl is None:
            return None
        flat = _FLATTENERS[kind] = _flattener(pl)
    return flat


def table_of_events(events: Sequence[Event]) -> pa.Table | None:
    """Decoded events of one kind (the exact types of their columns, as a decoder made
    them) → the table `codec.to_table` makes of them, column by column from their values
    (`_flattener`: 2-5x cheaper than its struct conversion); None for an empty list, mixed
    kinds, a kind this module does not cover, or values Arrow will not take as they are
    (the caller's `to_table` decides)."""
    if not events:
        return None
    kind = events[0].KIND
    flat = _flattener_of(kind)
    if flat is None:
        return None
    try:
        if any(e.KIND != kind for e in events):
            return None
        return table_of_rows(kind, list(map(flat, events)))
    except (AttributeError, TypeError, OverflowError, pa.ArrowInvalid, pa.ArrowTypeError):
        return None


def table_of_rows(kind: str, rows: Sequence[Sequence]) -> pa.Table:
    """Rows' values in column order (`trusted_row`, `_flattener`) of a kind this module
    covers → the table of the contract schema, column by column."""
    schema = _plan(kind).schema
    return pa.Table.from_arrays([pa.array(c, type=f.type) for c, f in zip(zip(*rows), schema)], schema=schema)


def digests_of_columns(kind: str, cols: list[list]) -> list[int] | None:
    """`digest` of every row of the columns of the current contract's `kind` (Python lists
    in contract order, covariances already tuples: `columns_of`), or None for a kind this
    module does not cover."""
    if _plan(kind) is None:
        return None
    return list(map(hash, zip(*cols)))


def columns_of(kind: str, names: Sequence[str], cols: list[list]) -> list[list] | None:
    """The columns (`to_pylist` of a table of the current contract's `kind`, ``names`` in
    its order) ready for `digests_of_columns` and `events_from_columns`: covariances made
    tuples in place; None if ``names`` are not the contract's or a covariance holds a
    null (the caller makes events its own way)."""
    pl = _plan(kind)
    if pl is None or tuple(names) != pl.cols or not _tuple_covs(pl, cols):
        return None
    return cols


def event_of_row(kind: str, cols: list[list], r: int) -> Event:
    """Row ``r`` of `columns_of` columns as its event (what `events_from_columns` makes of it)."""
    return _maker_of(_plan(kind))([c[r] for c in cols])


def event_of_values(kind: str, vals: Sequence) -> Event:
    """A row's values in column order (`trusted_row`) as its event."""
    return _maker_of(_plan(kind))(vals)



def _event_by_loop(pl: _Plan, vals: list) -> Event:
    """`_event` by a loop over the plan's getters (the reference for `_maker`)."""
    kw: dict[str, Any] = {}
    i = 0
    for attr, shape in pl.getters:
        if shape == "scalar":
            kw[attr] = vals[i]
            i += 1
        elif shape == "pose":
            kw[attr] = None if vals[i] is None else Pose(*vals[i:i + 7])
            i += 7
        elif shape == "sigma":
            kw[attr] = tuple(vals[i:i + 6])
            i += 6
        else:
            kw[attr] = vals[i]  # the covariance: a tuple of 36 floats, or None
            i += 1
    return EVENT_TYPES[pl.kind](**kw)


#: Batch metadata (per kind, byte for byte) that Arrow has read and fully validated at least
#: once, and whose every validity bitmap is either absent (null count 0) or checked here
#: (`_Layout.trusted`): for the same metadata, what ``validate(full=True)`` can still find in a
#: body is a null's bit, a null string's offsets or a null covariance's 36 child bits that
#: are not zero (checked: ``_Layout.zeros``, the null bits), string offsets outside
#: [0, data length] or not in order, and strings that are not UTF-8 (checked in
#: `_values_of`: the same ranges, Python's strict decoder; `tests/test_onerow.py`). Any of
#: those sends the payload to Arrow and the reference path, so verdicts do not change.
_TRUSTED: dict[tuple[str, bytes], _Layout] = {}
# per kind, the metadata last found in `_TRUSTED` (metadata, layout, the `_TRUSTED` it was found in)
_LAST_TRUSTED: dict[str, tuple[bytes, _Layout, dict]] = {}


def _plan_of(payload, expect_kind: str | None) -> tuple[_Plan, int] | None:
    """(plan, schema message length) of a payload that opens with the contract's exact
    schema message (of `expect_kind` if given), else None."""
    if len(payload) < 16 or payload[:4] != _CONT:
        return None
    n = 8 + int.from_bytes(payload[4:8], "little")
    # the plans whose schema message has this length, compared in place (no copy of the
    # kilobytes of schema, no hash of them: a payload carries its schema every time)
    for pl in _BY_PREFIX_LEN.get(n, ()):
        if payload.startswith(pl.prefix):
            return None if expect_kind is not None and pl.kind != expect_kind else (pl, n)
    return None


_UNTRUSTED = object()


def _decode_trusted(payload: bytes, pl: _Plan, n: int):
    """The trusted path (`_TRUSTED`): the event; None (the reference path judges it: a
    body check or a rule failed); or ``_UNTRUSTED`` (Arrow has not judged this metadata)."""
    vals = _trusted_values(payload, pl, n)
    return vals if vals is None or vals is _UNTRUSTED else _event(pl, vals)


def _trusted_values(payload: bytes, pl: _Plan, n: int):
    """`_decode_trusted`'s verdict as the row's values in column order (not an event)."""
    if payload[n:n + 4] != _CONT:
        return _UNTRUSTED
    b0 = n + 8 + int.from_bytes(payload[n + 4:n + 8], "little")
    meta = payload[n + 8:b0]
    last = _LAST_TRUSTED.get(pl.kind)  # a stream's metadata rarely changes: compared, not hashed
    if last is not None and last[2] is _TRUSTED and last[0] == meta:
        lay = last[1]
    else:
        lay = _TRUSTED.get((pl.kind, meta))
        if lay is None:
            return _UNTRUSTED
        _LAST_TRUSTED[pl.kind] = (meta, lay, _TRUSTED)
    end = b0 + lay.body_len
    size = len(payload)
    if not (end == size or (end == size - 8 and payload[end:] == _EOS)):
        return _UNTRUSTED
    vals = _values_of(pl, lay, payload, b0)  # the body read in place (its length is end - b0)
    if vals is None or not row_ok(pl, vals):
        return None
    return vals


def trust(kind: str, meta: bytes) -> None:
    """Arrow has read a one-row batch of `kind` with metadata `meta` and found it fully
    valid (a batch decoder's own read): payloads with that metadata may take the trusted
    path from now on (if its layout is one `_Layout.trusted` covers)."""
    if (kind, meta) in _TRUSTED:
        return
    pl = _plan(kind)
    if pl is None:
        return
    lay = _LAYOUTS.get(meta)
    if lay is None:
        lay = _layout(pl, meta)
        if lay is None:
            return
        _remember(_LAYOUTS, meta, lay)
    if lay.trusted:
        _remember(_TRUSTED, (kind, meta), lay)


def decode_trusted(payload, expect_kind: str | None = None) -> Event | None:
    """A one-event payload whose batch metadata Arrow has already judged (`_TRUSTED`) →
    its event, the verdict `decode_one_fast` gives; None for anything else, without
    asking Arrow (a batch decoder takes the rest its own way)."""
    found = _trusted_plan(payload, expect_kind)
    ev = None if found is None else _decode_trusted(payload, *found)
    return None if ev is _UNTRUSTED else ev


def trusted_row(payload, expect_kind: str) -> list | None:
    """`decode_trusted` of a payload of `expect_kind` as its row's values in column order
    (what a column-by-column read of it gives, covariance a tuple), for a consumer that books
    and stores rows without making events (the recorder); None where `decode_trusted` gives
    None."""
    found = _trusted_plan(payload, expect_kind)
    vals = None if found is None else _trusted_values(payload, *found)
    return None if vals is _UNTRUSTED else vals


def _trusted_plan(payload, expect_kind: str | None) -> tuple[_Plan, int] | None:
    """`_plan_of` for the trusted paths, which take `bytes` only."""
    return _plan_of(payload, expect_kind) if type(payload) is bytes else None


def _contract_payload(payload, expect_kind: str | None) -> tuple[bytes, _Plan, int] | None:
    """(the payload as bytes, its plan, its schema message length) if it is bytes-like and
    opens with the contract's exact schema message (of `expect_kind` if given), else None."""
    if type(payload) is not bytes:
        if not isinstance(payload, (bytearray, memoryview)):
            return None
        payload = bytes(payload)
    found = _plan_of(payload, expect_kind)
    return None if found is None else (payload, *found)


def decode_one_fast(payload, expect_kind: str | None = None) -> Event | None:
    """A one-event payload of the current version → its event, or None (the reference
    path decides: anything but a clean one-row batch after the contract's exact schema
    message, a value that breaks a rule, a kind other than `expect_kind`)."""
    found = _contract_payload(payload, expect_kind)
    if found is None:
        return None
    payload, pl, n = found
    ev = _decode_trusted(payload, pl, n)  # batch metadata Arrow has judged before: its verdict holds
    if ev is not _UNTRUSTED:
        return ev
    size = len(payload)
    try:  # Arrow judges the bytes: one record batch, fully valid, then the end (or the end-of-stream marker)
        reader = pa.BufferReader(payload)
        reader.seek(n)
        msg = pa.ipc.read_message(reader)
        if msg.type != "record batch":
            return None
        batch = pa.ipc.read_record_batch(msg, pl.schema)
        batch.validate(full=True)
        at = reader.tell()
    except Exception:
        return None
    if batch.num_rows != 1 or not (at == size or (at == size - 8 and payload[at:] == _EOS)):
        return None
    meta = msg.metadata.to_pybytes()
    vals = _read_values(pl, meta, msg.body.to_pybytes())
    if vals is None:
        return None
    lay = _LAYOUTS.get(meta)
    if (lay is not None and lay.trusted and payload[n:n + 4] == _CONT and payload[n + 8:n + 8 + len(meta)] == meta
            and (pl.kind, meta) not in _TRUSTED):
        _remember(_TRUSTED, (pl.kind, meta), lay)  # Arrow found this metadata and its body fully valid
    if not row_ok(pl, vals):
        return None
    return _event(pl, vals)


def decode_rows_fast(payload, expect_kind: str | None = None) -> list[Event] | None:
    """A payload of several events (the current version, the contract's exact schema
    message) → its events, or None (the reference path decides). Arrow reads and fully
    validates every record batch as the reference does; each row's values (column by
    column, as the reference reads them) then pass the one-row rules (`row_ok`) and become
    events as the one-row path makes them. A row any rule might refuse, a null inside a
    covariance or an empty payload sends the whole payload to the reference path, so the
    verdict and its error are the reference's (`tests/test_onerow.py`). Measured
    (`bench codec`, 20 rows): 1.4-1.9x the reference, which checks its rows dict by dict."""
    found = _contract_payload(payload, expect_kind)
    if found is None:
        return None
    payload, pl, _ = found
    try:
        batches = list(pa.ipc.open_stream(payload))
        for b in batches:
            b.validate(full=True)
    except Exception:
        return None
    out: list[Event] = []
    make = _maker_of(pl)
    for b in batches:
        cols = [c.to_pylist() for c in b.columns]
        if not _tuple_covs(pl, cols):
            return None
        for vals in zip(*cols):
            vals = list(vals)
            if not row_ok(pl, vals):
                return None
            out.append(make(vals))
    return out or None


_init()
