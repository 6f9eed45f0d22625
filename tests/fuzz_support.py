"""The fuzz corpus's mutations of a valid payload, shared by the fuzz and the columnar tests
(a helper module, not a test file)."""

from __future__ import annotations

import random

import pyarrow as pa

from imrisk.schemas import arrow_schema
from imrisk.schemas.codec import to_table
from imrisk.schemas.testing import example_events

FAMILIES = ("random", "truncate", "schema", "value", "flip")
"""Every family but ``flip`` must be rejected; a flip may land in a value and stay valid."""


def ipc(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as w:
        w.write_table(table)
    return sink.getvalue().to_pybytes()


def bad_value_payload(rng: random.Random, kind: str) -> bytes:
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
    return ipc(table.set_column(i, table.schema.field(i), col))


def wrong_schema_payload(rng: random.Random, kind: str) -> bytes:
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
    return ipc(table)


def truncated(rng: random.Random, good: bytes) -> bytes:
    # the last 8 bytes are the end-of-stream marker: a cut there leaves a complete stream
    return good[: rng.randrange(0, len(good) - 8)]


def flipped(rng: random.Random, good: bytes) -> bytes:
    b = bytearray(good)
    for _ in range(rng.randint(1, 8)):
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


def mutate(rng: random.Random, family: str, kind: str, good: bytes) -> bytes:
    """One payload of ``family`` made from ``good`` (a valid payload of ``kind``)."""
    if family == "random":
        return rng.randbytes(rng.randrange(0, 2000))
    if family == "truncate":
        return truncated(rng, good)
    if family == "schema":
        return wrong_schema_payload(rng, kind)
    if family == "value":
        return bad_value_payload(rng, kind)
    if family == "flip":
        return flipped(rng, good)
    raise ValueError(f"unknown fuzz family {family!r}")
