"""`imrisk sql --store DIR ["SELECT ..."] [--format table|csv|json|parquet] [--out FILE]`.

With a query: run it, print (or write to --out) the result. Without: an interactive
prompt reading statements up to ``;`` (``.quit`` or end of input exits; works with piped
stdin). Bad SQL or an unreadable segment: a one-line error on stderr, exit 2 (the prompt
reports it and goes on; it exits 2 at the end if any statement failed on piped input).
Views: see storage/README.md.

Read-only by construction (storage/catalog.py): only SELECT / WITH … SELECT / EXPLAIN /
DESCRIBE / SHOW / SUMMARIZE and read-only PRAGMAs pass DuckDB's own statement parser;
the connection reads files inside the store only and its configuration is locked; a
refused statement is ``StoreError(reason="read_only"|"outside_store")``, one line, exit
2, and nothing of the text has run. ``--out`` may not point into the store.
"""

from __future__ import annotations

import argparse
import sys
from typing import TextIO

FORMATS = ("table", "csv", "json", "parquet")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", required=True, metavar="DIR", help="store directory")
    parser.add_argument("query", nargs="?", default=None, help="read-only SQL: SELECT, WITH ... SELECT, EXPLAIN, DESCRIBE, SHOW, read-only PRAGMA (omit for a prompt)")
    parser.add_argument("--format", choices=FORMATS, default="table", help="output format (parquet needs --out)")
    parser.add_argument("--out", default=None, metavar="FILE", help="write the result here instead of stdout")
    parser.add_argument("--max-rows", type=int, default=200, metavar="N", help="table format: rows shown (default 200)")


def _cell(v) -> str:
    if v is None:
        return "NULL"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (bytes, bytearray)):
        return f"<{len(v)} bytes>"
    s = str(v)
    return s if len(s) <= 40 else s[:37] + "..."


def format_table(table, max_rows: int = 200) -> str:
    """A plain fixed-width table for a terminal (numbers right-aligned)."""
    import pyarrow as pa

    names = table.column_names
    rows = table.slice(0, max_rows).to_pylist()
    cells = [[_cell(r[n]) for n in names] for r in rows]
    widths = [max([len(n)] + [len(c[i]) for c in cells]) for i, n in enumerate(names)]
    numeric = [pa.types.is_integer(f.type) or pa.types.is_floating(f.type) or pa.types.is_decimal(f.type) for f in table.schema]
    def line(vals):
        return "  ".join(v.rjust(w) if num else v.ljust(w) for v, w, num in zip(vals, widths, numeric)).rstrip()
    out = [line(names), "  ".join("-" * w for w in widths)]
    out += [line(c) for c in cells]
    more = table.num_rows - len(rows)
    out.append(f"({table.num_rows} row{'s' if table.num_rows != 1 else ''}" + (f", {more} not shown)" if more > 0 else ")"))
    return "\n".join(out) + "\n"


def _emit(table, fmt: str, out: str | None, max_rows: int, stdout: TextIO) -> None:
    import csv
    import io
    import json

    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    from imrisk.schemas.errors import ConfigError

    if fmt == "parquet":
        if not out:
            raise ConfigError("--format parquet needs --out FILE", reason="bad_option", field="--out", value=None)
        pq.write_table(table, out)
        return
    if fmt == "table":
        text = format_table(table, max_rows)
    elif fmt == "csv":

        import pyarrow as pa
        buf = pa.BufferOutputStream()
        pcsv.write_csv(_csv_safe(table), buf, pcsv.WriteOptions(include_header=False, quoting_style="needed"))
        hdr = io.StringIO()
        csv.writer(hdr, lineterminator="\n").writerow(table.column_names)  # pyarrow always quotes names
        text = hdr.getvalue() + buf.getvalue().to_pybytes().decode()
    else:
        text = json.dumps(table.to_pylist(), default=_json_default) + "\n"
    if out:
        with open(out, "w") as f:
            f.write(text)
    else:
        stdout.write(text)


def _csv_safe(table):
    """CSV has no lists or binaries: write those as JSON / hex text."""
    import json

    import pyarrow as pa
    cols = []
    for f, col in zip(table.schema, table.columns):
        if pa.types.is_list(f.type) or pa.types.is_fixed_size_list(f.type) or pa.types.is_struct(f.type):
            col = pa.array([None if v is None else json.dumps(v) for v in col.to_pylist()], pa.string())
        elif pa.types.is_binary(f.type):
            col = pa.array([None if v is None else v.hex() for v in col.to_pylist()], pa.string())
        cols.append(col)
    return pa.Table.from_arrays(cols, names=table.column_names)


def _json_default(v):
    if isinstance(v, (bytes, bytearray)):
        return v.hex()
    return str(v)


def run_statement(con, sql: str, args: argparse.Namespace, stdout: TextIO | None = None) -> None:
    from imrisk.storage.catalog import query

    # resolve the streams at call time: a default bound at import would pin whatever
    # sys.stdout was then (a test's capture, an embedding program's redirect)
    _emit(query(con, sql), args.format, args.out, args.max_rows, stdout or sys.stdout)


def prompt(con, args: argparse.Namespace, stdin: TextIO | None = None, stdout: TextIO | None = None,
           stderr: TextIO | None = None) -> int:
    """Read statements ending in ';' until .quit / EOF. Returns 2 if any failed (piped), else 0."""
    from imrisk.schemas.errors import ImriskError

    stdin, stdout, stderr = stdin or sys.stdin, stdout or sys.stdout, stderr or sys.stderr

    tty = stdin.isatty()
    failed = False
    buf: list[str] = []
    while True:
        if tty:
            stderr.write("imrisk> " if not buf else "   ...> ")
            stderr.flush()
        line = stdin.readline()
        if not line:
            break
        if not buf and line.strip() in (".quit", ".exit", "\\q"):
            break
        if not buf and not line.strip():
            continue
        buf.append(line)
        text = "".join(buf).strip()
        if text.endswith(";"):
            buf.clear()
            try:
                run_statement(con, text, args, stdout)
            except ImriskError as err:
                failed = True
                stderr.write(f"error: {err}\n")
    return 2 if failed and not tty else 0


def _inside(path: str, store: str) -> bool:
    from pathlib import Path

    p, s = Path(path).resolve(), Path(store).resolve()
    return p == s or s in p.parents


def run(args: argparse.Namespace) -> int:
    from imrisk.schemas.errors import ConfigError
    from imrisk.storage.catalog import connect

    if args.format == "parquet" and not args.out:
        raise ConfigError("--format parquet needs --out FILE", reason="bad_option", field="--out", value=None)
    if args.out and _inside(args.out, args.store):
        raise ConfigError("must be outside the store (a file there could be read as a segment)", reason="bad_option",
                          field="--out", value=args.out)
    con = connect(args.store)
    if args.query is None:
        return prompt(con, args)
    run_statement(con, args.query, args)
    return 0
