"""Codec: µs per one-row encode and decode (reference vs fast path), and per payload in micro-batches, beside bare pyarrow.

**One row** (what a bus mostly carries, and what Detection → Prediction latency pays four
times): for a Detection (40 columns, with its covariance), an Outcome and a Prediction,
µs per call of

- ``encode_reference`` / ``decode_reference``: codec's reference path (rows → struct
  array → table; columns → rows; every check by `validate_rows`) — main's path;
- ``encode`` / ``decode``: the fast path (`onerow`: the same bytes, the same verdicts);
- ``bare_write``: `RecordBatch.from_pylist` of the row + ``serialize()`` (Arrow alone, no
  checks, no stream framing) and ``bare_serialize`` (a batch already built);
  ``bare_read``: `pa.ipc.open_stream(...).read_all()` (no checks, no Python values) and
  ``bare_read_pylist`` (+ ``to_pylist()``, what any Python reader pays for the values).

Ratios are the reference's time over the fast path's in the same round (best of
``--repeats`` interleaved rounds).

**Several rows** (``--rows``, default 20: a batching producer's payload, the predictor's
multi-row Predictions): µs per *row* of ``decode_reference``, ``decode`` (`onerow.decode_rows_fast`:
columns read by Arrow, each row by the one-row rules; the same verdicts) and ``bare_read_pylist``.

**Micro-batches**, for the same kinds (one event per payload):

- ``bare_read``: `pa.ipc.open_stream(...).read_all()` — Arrow reading the bytes, no checks;
- ``codec``: `codec.decode` per payload (events out, every check);
- ``columnar``: `columnar.decode_many` over the same payloads (every check, same verdicts;
  Arrow rows out), micro-batches of ``--batch`` payloads;
- ``columnar_events``: the same, plus the events built from each batch's rows column by
  column (`columnar.events_of`).

Best of ``--repeats`` interleaved rounds; ratios are to ``codec`` of the same round.

    python -m imrisk.ops.bench.bench_codec [--n 2000] [--batch 128] [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_codec", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="payloads per kind (default 2000)")
    ap.add_argument("--batch", type=int, default=128, help="payloads per decode_many call (default 128)")
    ap.add_argument("--rows", type=int, default=20, help="rows per payload for the several-rows decode (default 20)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="--n 600 --repeats 3")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.rows < 2:
        ap.error(f"--rows={args.rows}: must be >= 2 (one row is measured on its own)")
    if args.quick:
        args.n, args.repeats = 600, 3

    import pyarrow as pa

    from imrisk.schemas import decode, encode
    from imrisk.schemas.columnar import decode_many, events_of
    from imrisk.schemas.testing import example_events
    from imrisk.schemas.vocabulary import S_EQ8

    ex = example_events("m-codec")
    rng = np.random.default_rng(0)
    res: dict = {"n": args.n, "batch": args.batch, "repeats": args.repeats}
    res["one_row"] = one_row(ex, args.n, args.repeats, args.json)
    res["several_rows"] = several_rows(ex, max(1, args.n // args.rows), args.rows, args.repeats, args.json)
    for kind in ("detection", "outcome", "prediction"):
        if kind == "detection":
            sig = np.abs(rng.normal(0, 1, (args.n, 6))) * np.array(S_EQ8)
            evs = [replace(ex[kind], seq=i + 1, sigma=tuple(float(x) for x in sig[i])) for i in range(args.n)]
        else:
            evs = [replace(ex[kind], seq=i + 1) for i in range(args.n)]
        ps = [encode(e) for e in evs]
        kinds = [kind] * len(ps)
        chunks = [(ps[i:i + args.batch], kinds[i:i + args.batch]) for i in range(0, len(ps), args.batch)]
        # same answers first
        got = []
        for c, k in chunks:
            d = decode_many(c, k)
            got += [e for i in range(len(c)) for e in d.events(i)]
        assert got == [e for p in ps for e in decode(p)], "columnar and codec disagree"

        def bare():
            for p in ps:
                pa.ipc.open_stream(p).read_all()

        def one():
            for p in ps:
                decode(p, kind)

        def many():
            for c, k in chunks:
                decode_many(c, k)

        def many_events():
            for c, k in chunks:
                d = decode_many(c, k)
                events_of(d.tables[kind], kind)
        best = {name: float("inf") for name in ("bare_read", "codec", "columnar", "columnar_events")}
        for _ in range(args.repeats):
            for name, fn in (("bare_read", bare), ("codec", one), ("columnar", many), ("columnar_events", many_events)):
                t0 = time.perf_counter()
                fn()
                best[name] = min(best[name], time.perf_counter() - t0)
        us = {k: round(1e6 * v / args.n, 2) for k, v in best.items()}
        res[kind] = {"payload_bytes": len(ps[0]), "us_per_payload": us,
                     "speedup_vs_codec": {k: round(best["codec"] / v, 2) for k, v in best.items()}}
        if not args.json:
            print(f"{kind:10s} {len(ps[0])} B  µs/payload {us}  speed-up vs codec {res[kind]['speedup_vs_codec']}")
    if args.json:
        print(json.dumps(res))
    return 0


def _best(fns: dict, repeats: int) -> dict[str, float]:
    """Seconds per call of each function: the best of `repeats` interleaved rounds."""
    best = {k: float("inf") for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def several_rows(ex: dict, n: int, rows: int, repeats: int, quiet: bool) -> dict:
    """µs per row decoding payloads of `rows` events: reference, fast, bare pyarrow."""
    import pyarrow as pa

    from imrisk.schemas.codec import decode, decode_reference, encode

    out: dict = {}
    for kind in ("detection", "outcome", "prediction"):
        ps = [encode([replace(ex[kind], seq=j * rows + i + 1) for i in range(rows)]) for j in range(n)]
        assert [decode(p, kind) for p in ps] == [decode_reference(p, kind) for p in ps]
        fns = {"decode_reference": lambda: [decode_reference(p, kind) for p in ps],
               "decode": lambda: [decode(p, kind) for p in ps],
               "bare_read_pylist": lambda: [pa.ipc.open_stream(p).read_all().to_pylist() for p in ps]}
        best = _best(fns, repeats)
        us = {k: round(1e6 * v / (n * rows), 1) for k, v in best.items()}
        out[kind] = {"rows": rows, "payload_bytes": len(ps[0]), "us_per_row": us,
                     "decode_speedup": round(best["decode_reference"] / best["decode"], 2)}
        if not quiet:
            print(f"{rows} rows  {kind:10s} {len(ps[0])} B  decode µs/row: reference {us['decode_reference']}, "
                  f"fast {us['decode']} ({out[kind]['decode_speedup']}x), bare read + to_pylist {us['bare_read_pylist']}")
    return out


def one_row(ex: dict, n: int, repeats: int, quiet: bool) -> dict:
    """µs per one-row encode and decode: reference, fast, bare pyarrow (see the module docstring)."""
    import pyarrow as pa

    from imrisk.schemas import codec
    from imrisk.schemas.codec import decode, decode_reference, encode, encode_reference

    out: dict = {}
    for kind in ("detection", "outcome", "prediction"):
        evs = [replace(ex[kind], seq=i + 1) for i in range(n)]
        ps = [encode_reference(e) for e in evs]
        assert [encode(e) for e in evs] == ps, "fast encode writes other bytes"
        assert [decode(p, kind) for p in ps] == [decode_reference(p, kind) for p in ps] == [[e] for e in evs]
        schema = codec.arrow_schema(kind)
        rows = [codec._rows([e])[1][0] for e in evs]
        built = [pa.RecordBatch.from_pylist([r], schema=schema) for r in rows[:1]] * n
        fns = {
            "encode_reference": lambda: [encode_reference(e) for e in evs],
            "encode": lambda: [encode(e) for e in evs],
            "bare_write": lambda: [pa.RecordBatch.from_pylist([r], schema=schema).serialize() for r in rows],
            "bare_serialize": lambda: [b.serialize() for b in built],
            "decode_reference": lambda: [decode_reference(p, kind) for p in ps],
            "decode": lambda: [decode(p, kind) for p in ps],
            "bare_read": lambda: [pa.ipc.open_stream(p).read_all() for p in ps],
            "bare_read_pylist": lambda: [pa.ipc.open_stream(p).read_all().to_pylist() for p in ps],
        }
        best = _best(fns, repeats)
        us = {k: round(1e6 * v / n, 1) for k, v in best.items()}
        out[kind] = {"payload_bytes": len(ps[0]), "us": us,
                     "encode_speedup": round(best["encode_reference"] / best["encode"], 2),
                     "decode_speedup": round(best["decode_reference"] / best["decode"], 2)}
        if not quiet:
            print(f"one row  {kind:10s} {len(ps[0])} B  encode: reference {us['encode_reference']} µs, fast {us['encode']} µs "
                  f"({out[kind]['encode_speedup']}x), bare write {us['bare_write']} (serialize alone {us['bare_serialize']})")
            print(f"         {'':10s} {'':{len(str(len(ps[0])))}s}    decode: reference {us['decode_reference']} µs, "
                  f"fast {us['decode']} µs ({out[kind]['decode_speedup']}x), bare read {us['bare_read']} "
                  f"(+ to_pylist {us['bare_read_pylist']})")
    return out


if __name__ == "__main__":
    raise SystemExit(main())
