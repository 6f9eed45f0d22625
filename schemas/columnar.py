"""Columnar decode: many payloads read one by one, validated once as a table, only the rejects split out.

`decode_many(payloads, expect_kinds)` gives every payload exactly the verdict
`codec.decode` gives it alone — the same rows accepted; for a reject the same
`SchemaError` (reason, field, value, message) — for a fraction of the cost:

1. **Read** each payload on its own (an Arrow IPC stream is a sequence of messages).
   A payload whose schema message is byte-identical to the contract's (what `encode`
   writes) skips the schema parse and comparison; any other is read by `codec`. Every
   record batch passes ``validate(full=True)`` before any value is looked at.
2. **Check** the batches of one kind together: they are concatenated (``chunk_rows`` rows
   at most: Arrow's concatenation grows faster than linearly in the number of pieces)
   and each value rule of the contract runs once per column (numpy / `pyarrow.compute`):
   nulls in required columns, finite floats, σ ≥ 0, probabilities in [0, 1], ids that
   are key chunks, unit quaternions, covariances (finite, diagonal ≥ 0, symmetric),
   supported ``schema_version``, trajectory lists (no nulls, finite, equal lengths).
3. **Split** out only the payloads with a flagged row: each is decoded again by
   `codec.decode`, which raises the error the one-at-a-time path raises. The columnar
   rules are at least as strict as the row rules; where they are stricter, `codec.decode` has
   the last word and the payload is accepted. Ids are checked with codec's own regex,
   once per distinct value. So strength and reasons are `codec`'s by construction;
   `tests/test_columnar.py` checks the verdicts equal on the fuzz corpus.

No zenoh, no files: pure, like the rest of the contract.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from . import codec, onerow
from .codec import QUAT_TOL, SUPPORTED_VERSIONS, arrow_schema, decode
from .errors import SchemaError
from .events import SCHEMA_VERSION, Event
from .vocabulary import FAILURE_MODES

__all__ = ["Verdict", "Decoded", "decode_many", "events_of", "flag_rows", "encode", "CHUNK_ROWS"]

CHUNK_ROWS = 256


@dataclass(frozen=True, slots=True)
class Verdict:
    """One payload's fate: accepted as ``rows`` rows of ``kind`` starting at ``offset`` in
    ``Decoded.tables[kind]``, or rejected with ``error`` (rows 0)."""

    kind: str | None
    offset: int
    rows: int
    error: SchemaError | None = None


@dataclass
class Decoded:
    """What `decode_many` made of a list of payloads (in their order)."""

    tables: dict[str, pa.Table] = field(default_factory=dict)
    verdicts: list[Verdict] = field(default_factory=list)
    fallbacks: int = 0  # payloads `codec.decode` looked at again (flagged or not in the contract's bytes)

    def events(self, i: int) -> list[Event]:
        """Payload i's accepted rows as events (what `codec.decode` would have returned)."""
        v = self.verdicts[i]
        if v.error is not None or not v.rows:
            return []
        return codec.from_table(self.tables[v.kind].slice(v.offset, v.rows), v.kind)


# ----------------------------------------------------------------------------- read

_PREFIX: dict[bytes, tuple[str, int, pa.Schema]] = {}
_EOS = b"\xff\xff\xff\xff\x00\x00\x00\x00"  # an IPC stream's end-of-stream marker
_PREFIX_LENS: set[int] = set()


_PREFIX_LOCK = threading.Lock()


def _prefixes() -> dict[bytes, tuple[str, int, pa.Schema]]:
    """The schema message `encode` writes for each (kind, supported version), as bytes.

    Built once, whole, under a lock: a thread must never see it half filled (a decoding
    thread and a publishing thread start together; a partial table made `encode` fail)."""
    if not _PREFIX:
        with _PREFIX_LOCK:
            if not _PREFIX:
                built = {}
                for kind, v in codec._PARTS_V:  # every (kind, version) the contract has
                    if v in SUPPORTED_VERSIONS:
                        schema = arrow_schema(kind, v)
                        sink = pa.BufferOutputStream()
                        pa.ipc.new_stream(sink, schema).close()
                        raw = sink.getvalue().to_pybytes()[:-8]  # minus the end-of-stream marker
                        built[raw] = (kind, v, schema)
                _PREFIX_LENS.update(len(p) for p in built)  # lengths first: readers check them first
                _PREFIX.update(built)
    return _PREFIX


def _read_fast(payload) -> tuple[str, int, list[pa.RecordBatch]] | None:
    """(kind, version, validated batches) if the payload starts with a contract schema
    message and reads cleanly; None to let `codec` decide (anything unusual)."""
    prefixes = _prefixes()
    buf = payload if isinstance(payload, (bytes, bytearray)) else bytes(payload)
    # an IPC stream opens with 0xFFFFFFFF and the schema message's length
    if len(buf) < 8 or buf[:4] != b"\xff\xff\xff\xff":
        return None
    n = 8 + int.from_bytes(buf[4:8], "little")
    hit = prefixes.get(bytes(buf[:n])) if n in _PREFIX_LENS else None
    if hit is None:
        return None
    kind, version, schema = hit
    size = len(buf)
    try:
        reader = pa.BufferReader(pa.py_buffer(buf))
        reader.seek(n)
        batches = []
        while True:
            msg = pa.ipc.read_message(reader)
            if msg.type != "record batch":
                return None
            b = pa.ipc.read_record_batch(msg, schema)
            b.validate(full=True)
            batches.append(b)
            at = reader.tell()
            if at == size or (at == size - 8 and buf[at:] == _EOS):
                break  # the common end, found without raising
    except EOFError:  # read_message at the end-of-stream marker or the end of the buffer
        if reader.tell() != size:
            return None  # trailing bytes: codec says what they are
    except Exception:
        return None
    if not batches or sum(b.num_rows for b in batches) == 0:
        return None  # an empty stream: codec says what it is
    if len(batches) == 1 and batches[0].num_rows == 1 and version == SCHEMA_VERSION:
        onerow.trust(kind, msg.metadata.to_pybytes())  # Arrow judged it: the next such payload needs no Arrow read
    return kind, version, batches


# ----------------------------------------------------------------------------- check

def _np(col: pa.Array) -> np.ndarray:
    return col.to_numpy(zero_copy_only=False)


def _valid(col: pa.Array) -> np.ndarray:
    if col.null_count == 0:
        return np.ones(len(col), dtype=bool)
    return _np(col.is_valid())


def _leaf_rows(col: pa.Array) -> tuple[np.ndarray, np.ndarray]:
    """For a (nested) list column: (row index, bad) per leaf value, where bad = null at
    any level below the row, or not finite."""
    n = len(col)
    rows = np.arange(n)
    bad_nested: list[np.ndarray] = []
    arr = col
    while pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
        if pa.types.is_fixed_size_list(arr.type):
            size = arr.type.list_size
            child = arr.values.slice(arr.offset * size, len(arr) * size)
            rows = np.repeat(rows, size)
        else:
            parents = _np(pc.list_parent_indices(arr))
            child = arr.flatten()
            rows = rows[parents] if len(parents) else np.zeros(0, dtype=np.int64)
        if len(child) and child.null_count:
            bad_nested.append(rows[~_valid(child)])
        arr = child
    vals = _np(arr).astype(np.float64, copy=False) if len(arr) else np.zeros(0)
    bad = ~np.isfinite(vals)
    out = np.zeros(n, dtype=bool)
    if bad.any():
        out[rows[bad]] = True
    for r in bad_nested:
        out[r] = True
    return out, rows


_CHECKS: dict[str, dict] = {}
_KNOWN_CHECKS = (None, "id", "sigma", "nonneg", "prob", "cov", "failure_mode")


def _checks(kind: str) -> dict:
    """Per kind, the columns each rule looks at (computed once)."""
    c = _CHECKS.get(kind)
    if c is None:
        plan = codec._plan(kind)
        c = _CHECKS[kind] = {
            "required": [name for name, nullable, *_ in plan if not nullable],
            "floats": {chk: [name for name, _, ch, is_float, _ in plan if is_float and ch == chk]
                       for chk in (None, "sigma", "nonneg", "prob")},
            "ids": [name for name, _, ch, *_ in plan if ch == "id"],
            "cov": [name for name, _, ch, *_ in plan if ch == "cov"],
            "lists": [name for name, _, ch, is_float, is_list in plan if is_list],
            "poses": [[col.name for col in p.cols] for p in codec._PARTS[kind] if p.shape == "pose"],
            "failure_modes": [name for name, _, ch, *_ in plan if ch == "failure_mode"],
            # a rule this module does not know (added to codec later): every row it could
            # apply to goes to codec, so nothing is accepted that codec would refuse
            "unknown": [name for name, _, ch, *_ in plan if ch not in _KNOWN_CHECKS],
        }
    return c


def flag_rows(batch: pa.RecordBatch, kind: str) -> np.ndarray:
    """Rows of `batch` (contract schema of `kind`) that any value rule of the contract
    could reject (bool per row). Never misses a row `codec` rejects; may flag more."""
    n = batch.num_rows
    bad = np.zeros(n, dtype=bool)
    ch = _checks(kind)
    col = batch.column
    with np.errstate(invalid="ignore"):
        for name in ch["required"]:
            c = col(name)
            if c.null_count:
                bad |= ~_valid(c)
        for chk, names in ch["floats"].items():
            for name in names:
                c = col(name)
                x = _np(c)  # NaN where null
                b = ~np.isfinite(x)
                if chk in ("sigma", "nonneg"):
                    b |= x < 0
                elif chk == "prob":
                    b |= (x < 0) | (x > 1)
                if c.null_count:
                    b &= _valid(c)
                bad |= b
        for name in ch["ids"]:
            c = col(name)
            b = _flag_ids(c)
            bad |= (b & _valid(c)) if c.null_count else b
        for name in ch["cov"]:
            c = col(name)
            b = _flag_cov(c)
            bad |= (b & _valid(c)) if c.null_count else b
        for name in ch["lists"]:
            bad |= _leaf_rows(col(name))[0]
        sv = _np(col("schema_version"))  # float with NaN where null (then flagged)
        ok = np.zeros(n, dtype=bool)
        for v in SUPPORTED_VERSIONS:
            ok |= sv == v
        bad |= ~ok
        for names in ch["poses"]:
            cs = [col(name) for name in names]
            present = np.ones(n, dtype=bool)
            if any(c.null_count for c in cs):  # a pose is all null (absent) or all set
                valid = np.stack([_valid(c) for c in cs])
                present = valid.all(axis=0)
                bad |= valid.any(axis=0) & ~present
            qx, qy, qz, qw = (_np(c).astype(np.float64, copy=False) for c in cs[3:])
            norm = np.sqrt(((qx * qx + qy * qy) + qz * qz) + qw * qw)  # the order of codec's sum()
            bad |= present & ~(np.abs(norm - 1.0) <= QUAT_TOL)
        for name in ch["failure_modes"]:
            c = col(name)
            ok = pc.is_in(c, value_set=pa.array(list(FAILURE_MODES), pa.string())).fill_null(True)
            bad |= ~_np(ok)
        for name in ch["unknown"]:
            bad |= _valid(col(name))
        if kind == "trajectory":
            lens = [_np(pc.list_value_length(col(c)).fill_null(-1)) for c in ("t_s", "q_rad", "object_pose")]
            bad |= (lens[0] != lens[1]) | (lens[1] != lens[2])
    return bad


_GOOD_IDS: set[str] = set()  # ids already checked by codec's rule (bounded)


def _flag_ids(col: pa.Array) -> np.ndarray:
    """Rows whose id fails codec's own rule (`codec._ID`), checked once per distinct value."""
    uniq = pc.unique(col).to_pylist()
    bad = [v for v in uniq if v is not None and v not in _GOOD_IDS and not codec._ID.match(v)]
    for v in uniq:
        if v is not None and v not in bad and len(_GOOD_IDS) < 100_000:
            _GOOD_IDS.add(v)
    if not bad:
        return np.zeros(len(col), dtype=bool)
    return _np(pc.is_in(col, value_set=pa.array(bad, col.type)).fill_null(False))


def _flag_cov(col: pa.Array) -> np.ndarray:
    n = len(col)
    size = col.type.list_size
    vals = col.values.slice(col.offset * size, n * size)
    c = _np(vals).astype(np.float64, copy=False).reshape(n, 6, 6) if size == 36 else None
    if c is None:
        return np.ones(n, dtype=bool)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(c).all(axis=(1, 2))
        if vals.null_count:
            bad |= ~_valid(vals).reshape(n, 36).all(axis=1)
        bad |= (np.diagonal(c, axis1=1, axis2=2) < 0).any(axis=1)
        asym = np.abs(c - c.transpose(0, 2, 1))
        tol = 1e-9 * np.maximum(1.0, np.abs(c).max(axis=(1, 2)))
        bad |= ~(asym <= tol[:, None, None]).all(axis=(1, 2))
    return bad


# ----------------------------------------------------------------------------- decode_many

def _exact(payload, expect_kind: str | None) -> tuple[str | None, list[pa.RecordBatch], SchemaError | None]:
    """The one-at-a-time verdict, as (kind, contract batches, error)."""
    try:
        events = decode(payload, expect_kind)
    except SchemaError as err:
        return None, [], err
    kind = events[0].KIND
    return kind, codec.to_table(events).to_batches(), None


def decode_many(payloads: Sequence, expect_kinds: Sequence[str | None] | None = None, *,
                chunk_rows: int = CHUNK_ROWS) -> Decoded:
    """Decode and validate many payloads; see the module docstring for the guarantee.

    ``expect_kinds[i]`` is the kind payload i must hold (its key's), or None for any.
    Accepted rows come out per kind in ``tables`` (the contract schema of the current
    version, payload order); ``verdicts[i]`` says where payload i's rows are, or why it
    was rejected."""
    out = Decoded()
    expect = list(expect_kinds) if expect_kinds is not None else [None] * len(payloads)
    if len(expect) != len(payloads):
        raise ValueError("one expected kind per payload")
    # per payload: (kind, batches) read; rejects and oddities decided by codec at once
    pending: dict[str, list[tuple[int, list[pa.RecordBatch], int]]] = {}
    final: dict[int, Verdict] = {}
    exact_batches: dict[int, list[pa.RecordBatch]] = {}
    for i, (p, ek) in enumerate(zip(payloads, expect)):
        fast = _read_fast(p)
        if fast is not None and (ek is None or fast[0] == ek) and fast[1] == codec.SCHEMA_VERSION:
            bs = fast[2]
            pending.setdefault(fast[0], []).append((i, bs, bs[0].num_rows if len(bs) == 1 else sum(b.num_rows for b in bs)))
            continue
        out.fallbacks += 1
        kind, batches, err = _exact(p, ek)
        if err is not None:
            final[i] = Verdict(None, 0, 0, err)
        else:
            pending.setdefault(kind, []).append((i, batches, sum(b.num_rows for b in batches)))
            exact_batches[i] = batches
    # check each kind's rows together, in chunks; payloads with a flagged row go to codec
    accepted_chunks: dict[str, list[pa.RecordBatch]] = {}
    offsets: dict[str, int] = {}
    for kind, items in pending.items():
        chunk: list[tuple[int, list[pa.RecordBatch], int]] = []
        rows = 0

        def flush_chunk():
            nonlocal chunk, rows
            if not chunk:
                return
            flat = [b for _, bs, _ in chunk for b in bs]  # all read with (or built to) the contract schema
            big = pa.concat_batches(flat) if len(flat) > 1 else flat[0]
            flags = flag_rows(big, kind)
            keep = np.ones(big.num_rows, dtype=bool)
            r = 0
            any_flag = bool(flags.any())
            for i, _, k in chunk:
                if any_flag and flags[r:r + k].any() and i not in exact_batches:
                    out.fallbacks += 1
                    _, _, err = _exact(payloads[i], expect[i])
                    if err is not None:
                        final[i] = Verdict(None, 0, 0, err)
                        keep[r:r + k] = False
                        r += k
                        continue
                off = offsets.get(kind, 0)
                final[i] = Verdict(kind, off, k)
                offsets[kind] = off + k
                r += k
            accepted_chunks.setdefault(kind, []).append(big if keep.all() else big.filter(pa.array(keep)))
            chunk, rows = [], 0

        for item in items:
            chunk.append(item)
            rows += item[2]
            if rows >= chunk_rows:
                flush_chunk()
        flush_chunk()
    # verdict order = payload order; tables hold accepted rows in that order per kind
    for kind, chunks in accepted_chunks.items():
        out.tables[kind] = pa.Table.from_batches([c for c in chunks if c.num_rows], schema=arrow_schema(kind))
    out.verdicts = [final[i] for i in range(len(payloads))]
    return out


# ----------------------------------------------------------------------------- encode

_ENCODED_PREFIX: dict[str, bytes] = {}
ROW_CHECK_BELOW = 32  # rows: below this codec's row checks are cheaper than a columnar pass


def encode(events) -> bytes:
    """Events (one kind) → the same bytes `codec.encode` writes, or the same SchemaError.

    The schema message is written once per kind (cached bytes) and each payload is that
    plus ``RecordBatch.serialize()`` plus the end-of-stream marker (one event: `onerow`'s
    writer, the same bytes). Values are checked by
    codec's row rules below `ROW_CHECK_BELOW` rows, by `flag_rows` above (a flagged
    payload goes to `codec.encode`, which raises the exact error)."""
    evs = [events] if isinstance(events, Event) else list(events)
    if len(evs) == 1:  # one event: `onerow` writes the same bytes without Arrow's per-value calls
        fast = onerow.encode_one(evs[0])
        if fast is not None:
            return fast
    else:
        fast = _encode_rows(evs)
        if fast is not None:
            return fast
    kind, rows = codec._rows(evs)
    table = codec._table(kind, rows)
    batches = table.to_batches()
    if len(batches) != 1:
        return codec.encode(evs)
    b = batches[0]
    if len(rows) < ROW_CHECK_BELOW:
        codec.validate_rows(rows, kind, table)
    elif flag_rows(b, kind).any():
        return codec.encode(evs)
    return _prefix(kind) + b.serialize().to_pybytes() + _EOS


def _encode_rows(evs: list[Event]) -> bytes | None:
    """Several events of a kind `onerow` covers, each of its columns' exact Python types and
    passing the one-row rules (`onerow.row_ok`, the contract has no rule across rows) →
    codec's bytes, the batch built column by column from their values; None for anything
    else (the caller's path gives the bytes or the error)."""
    kind = evs[0].KIND
    pl = onerow._plan(kind)
    if pl is None:
        return None
    rows = []
    for e in evs:
        if e.KIND != kind:
            return None
        vals = onerow._values(pl, e)
        if vals is None or not onerow.row_ok(pl, vals):
            return None
        rows.append(vals)
    try:
        b = pa.RecordBatch.from_arrays([pa.array(c, type=f.type) for c, f in zip(zip(*rows), pl.schema)],
                                       schema=pl.schema)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, OverflowError):
        return None
    return _prefix(kind) + b.serialize().to_pybytes() + _EOS


def _prefix(kind: str) -> bytes:
    """The schema message of the current version of `kind` (cached bytes)."""
    prefix = _ENCODED_PREFIX.get(kind)
    if prefix is None:
        prefix = _ENCODED_PREFIX[kind] = next(p for p, (k, v, _) in _prefixes().items()
                                              if k == kind and v == SCHEMA_VERSION)
    return prefix


def events_of(table: pa.Table, kind: str) -> list[Event]:
    """Rows of the contract schema of `kind` → events, converting column by column."""
    if table.num_rows == 0:
        return []
    names = table.schema.names
    cols = [c.to_pylist() for c in table.columns]
    made = onerow.events_from_columns(kind, names, cols)  # the current contract: constructors written out
    if made is not None:
        return made
    parts = codec._PARTS[kind]
    return [codec._event(kind, parts, dict(zip(names, vals))) for vals in zip(*cols)]
