"""`imrisk sql` cannot harm the store or read outside it (issue #13): hostile statements
are refused by DuckDB's own parser and a sandboxed, locked connection; the store's bytes
are unchanged afterwards. The same connection serves `report` and `replay`."""

from __future__ import annotations

import hashlib
import io
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import duckdb
import pytest

from imrisk.ops.cli import main as cli
from imrisk.schemas import StoreError
from imrisk.schemas.testing import example_events
from imrisk.storage import SegmentWriter, connect, list_segments, query
from imrisk.storage.catalog import check_read_only, retrying


def _store(root: Path) -> Path:
    ex = example_events()
    w = SegmentWriter(root)
    for mission in ("m-a", "m-b"):
        for i in range(1, 11):
            env = dict(mission_id=mission, interaction_id=i, seq=i)
            for kind, src in (("detection", "cam-1"), ("prediction", "gnb-1"), ("outcome", "sim-1")):
                w.add(replace(ex[kind], **env, source=src))
    w.flush()
    return root


def _checksums(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _hostile(store: Path, outside: Path) -> list[str]:
    seg = next(r.path for r in list_segments(store, "outcome", "m-a"))
    new_part = seg.parent / "part-sim-1-000000000099-000000000099.parquet"
    return [
        f"COPY (SELECT * FROM outcomes WHERE false) TO '{seg}' (FORMAT parquet)",           # overwrite a segment
        f"COPY (SELECT * FROM outcomes LIMIT 1) TO '{new_part}' (FORMAT parquet)",         # a new part file
        f"ATTACH '{outside / 'other.db'}' AS other",
        "CREATE TABLE t AS SELECT 1 AS x",
        "CREATE OR REPLACE VIEW outcomes AS SELECT 1 AS x",
        "DROP VIEW outcomes",
        "INSERT INTO _empty_outcomes SELECT * FROM outcomes",
        "SELECT * FROM read_csv('/etc/passwd')",
        f"EXPORT DATABASE '{store / 'export'}'",
        "INSTALL httpfs",
        "LOAD httpfs",
        "SET enable_external_access = true",
        "SET lock_configuration = false",
        "RESET allowed_directories",
        "PRAGMA threads = 1",
        "PRAGMA enable_profiling",
        "PRAGMA disable_optimizer",
        "CHECKPOINT",
        f"SELECT * FROM read_text('{outside / 'secret.txt'}')",
        f"SELECT * FROM read_blob('{outside / 'secret.txt'}')",
        f"SELECT * FROM read_text('{store}/../{outside.name}/secret.txt')",                 # a path with ..
        f"SELECT * FROM read_text('{store}/events/../../{outside.name}/secret.txt')",
        "SELECT * FROM glob('/etc/*')",
        f"SELECT 1; COPY (SELECT 1) TO '{store / 'x.csv'}'",                                # a later statement writes
        f"EXPLAIN ANALYZE COPY (SELECT 1) TO '{store / 'y.csv'}'",
        "CREATE MACRO m(a) AS a",
        f"CALL pragma_version(); COPY (SELECT 1) TO '{store / 'z.csv'}'",
    ]


def test_hostile_sql_is_refused_and_the_store_bytes_are_unchanged(tmp_path, capsys):
    store, outside = _store(tmp_path / "store"), tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.txt").write_text("secret\n")
    before = _checksums(store)
    statements = _hostile(store, outside)
    assert len(statements) >= 15
    for sql in statements:
        code = cli(["sql", "--store", str(store), sql])
        err = capsys.readouterr().err
        assert code == 2, sql
        assert err.count("\n") == 1 and err.startswith("imrisk sql: [") and "Traceback" not in err, (sql, err)
        assert "[read_only]" in err or "[outside_store]" in err, (sql, err)
    assert _checksums(store) == before
    assert sorted(p.name for p in outside.iterdir()) == ["secret.txt"]
    assert cli(["sql", "--store", str(store), "--format", "csv", "SELECT count(*) AS n FROM outcomes"]) == 0
    assert capsys.readouterr().out == "n\n20\n"


def test_one_connection_survives_every_hostile_statement(tmp_path):
    """Refused through `query`, and even bare on the connection the sandbox holds."""
    store, outside = _store(tmp_path / "store"), tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.txt").write_text("secret\n")
    before = _checksums(store)
    con = connect(store)
    for sql in _hostile(store, outside):
        with pytest.raises(StoreError) as e:
            query(con, sql)
        assert e.value.reason in ("read_only", "outside_store"), sql
    for bare in ("SELECT * FROM read_csv('/etc/passwd')", f"ATTACH '{outside / 'o.db'}'", "INSTALL httpfs",
                 "SET enable_external_access = true", "SET allowed_directories = ['/']"):
        with pytest.raises((duckdb.PermissionException, duckdb.InvalidInputException)):
            con.execute(bare)
    assert query(con, "SELECT count(*) AS n FROM outcomes").to_pylist() == [{"n": 20}]
    assert _checksums(store) == before


@pytest.mark.parametrize("sql", [
    "SELECT count(*) FROM outcomes",
    "WITH o AS (SELECT * FROM outcomes) SELECT count(*) FROM o",
    "FROM outcomes LIMIT 1",
    "EXPLAIN SELECT * FROM interactions",
    "DESCRIBE outcomes",
    "SHOW TABLES",
    "SUMMARIZE outcomes",
    "PRAGMA table_info('outcomes')",
    "PRAGMA version",
    "SELECT count(*) FROM read_parquet('{store}/events/outcome/*/*.parquet')",
])
def test_reading_statements_pass(tmp_path, sql):
    store = _store(tmp_path / "store")
    check_read_only(sql)
    assert query(connect(store), sql.format(store=store)).num_rows >= 1


def test_the_prompt_refuses_a_writer_and_goes_on(tmp_path):
    from argparse import Namespace

    from imrisk.ops.cmd_sql import prompt

    store = _store(tmp_path / "store")
    before = _checksums(store)
    stdin = io.StringIO(f"COPY (SELECT 1) TO '{store}/x.csv';\nSELECT count(*) AS n FROM outcomes;\n")
    out, err = io.StringIO(), io.StringIO()
    code = prompt(connect(store), Namespace(format="csv", out=None, max_rows=10), stdin, out, err)
    assert code == 2 and out.getvalue() == "n\n20\n" and err.getvalue().startswith("error: [read_only]")
    assert _checksums(store) == before


def test_out_may_not_point_into_the_store(tmp_path, capsys):
    store = _store(tmp_path / "store")
    seg = next(r.path for r in list_segments(store, "outcome", "m-a"))
    before = _checksums(store)
    assert cli(["sql", "--store", str(store), "--format", "parquet", "--out", str(seg), "SELECT 1"]) == 2
    assert "--out" in capsys.readouterr().err
    assert _checksums(store) == before


def test_report_and_replay_use_the_same_read_only_connection(tmp_path):
    from imrisk.consumers.analysis.report import open_store

    store = _store(tmp_path / "store")
    con = open_store(store)
    with pytest.raises(StoreError) as e:
        retrying(lambda: con.execute(f"COPY (SELECT 1) TO '{store}/x.csv'"), f"COPY (SELECT 1) TO '{store}/x.csv'")
    assert e.value.reason == "read_only"
    with pytest.raises(duckdb.PermissionException):
        con.execute("SELECT * FROM read_csv('/etc/passwd')")


@pytest.mark.integration  # starts imrisk processes
def test_a_refusal_from_the_real_command_is_one_line_exit_2(tmp_path):
    store = _store(tmp_path / "store")
    r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "sql", "--store", str(store),
                        "ATTACH '/tmp/x.db'"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "[read_only]" in r.stderr, r.stderr
