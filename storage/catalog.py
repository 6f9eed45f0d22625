"""DuckDB over the Parquet store: the views analysts query.

Views (one per kind, plus the join):

- ``detections``, ``predictions``, ``outcomes``, ``trajectories``, ``metrics``,
  ``alerts``, ``deadletters``, ``gaps``, ``twins``: every stored event of that kind, columns as in
  schemas/README.md (the hive column ``mission`` is dropped; use ``mission_id``).
- ``interactions``: one row per (mission_id, interaction_id) that has a detection: σ,
  estimated pose, the first prediction published for it, and its outcome (if any).
- **Re-run tasks** (re-sent after a partition, a worker's death, ``mission run
  --resume``): with ``dedupe=True`` ``outcomes`` and ``trajectories`` keep one row per
  (mission_id, interaction_id), the first (by ``t_ns``, then source and seq: the one the
  predictor learned when they arrived in that order); ``outcome_reruns`` and
  ``trajectory_reruns`` hold the others with ``rerun`` = 1, 2, …

A kind with no segment yet gives an empty view with the right columns. The connection
is in-process; the views read the files at query time (new segments show up without
reopening).

Robustness:

- **Schema evolution.** Segments are read with ``union_by_name`` and unioned by name with
  an empty table of the current schema, so every current column exists even when only
  older segments (lacking a newer nullable column) are stored; old rows read it as NULL.
- **No double counting.** With ``dedupe=True`` (default) each kind view keeps one row per
  event identity ``(mission_id, source, seq)``: a reader racing with `compact` (which
  writes the merged segment before removing the small ones) sees each event once.
  ``interactions`` takes the first detection/prediction/outcome per (mission_id,
  interaction_id) itself, so it reads the un-deduplicated ``_raw_<view>`` views (the
  per-kind dedupe would double its cost over 1M rows for nothing).
- **Compaction never leaves a reader without data.** A compaction removes the segments
  it merged (a grace period after writing the merged one); a query that listed one of
  them and opens it after its removal fails with ENOENT. `query` and `connect` then run
  the statement again (the glob is expanded afresh and finds the merged segment), up to
  ``retries`` times; only if the store keeps changing under it is that a
  ``StoreError(reason="segment_removed")``. Other SQL gets the same by running through
  `retrying` (the report and the rerun logger do); SQL on the connection bare gets none.
- **Errors.** `query` turns DuckDB errors into `StoreError`: ``corrupt_segment`` naming the
  file when a segment cannot be read, ``segment_removed`` (see above), ``bad_sql``
  otherwise.

Read-only by construction (what `imrisk sql`, `imrisk report` and `imrisk replay` share):

- **The connection is sandboxed.** Once the views exist, `connect` sets DuckDB's
  ``allowed_directories`` to the store (resolved, with a trailing ``/``), turns
  ``enable_external_access`` off, sets no spill directory, and locks the configuration:
  no file outside the store can be read (``/etc/passwd``, a path with ``..``), no
  ATTACH/INSTALL/LOAD, and no SET can undo it (measured in shared/FACTS.md). Settings
  alone still let ``COPY … TO`` write *into* the store and ``CREATE TABLE`` run, so:
- **Statements are allow-listed.** `query` and `retrying` parse the SQL with DuckDB's own
  parser (`duckdb.extract_statements`) before running any of it and refuse the whole text
  unless every statement is a SELECT (which includes ``WITH … SELECT``, ``FROM …``,
  DESCRIBE, SHOW, SUMMARIZE), an EXPLAIN of one (re-checked, so ``EXPLAIN ANALYZE COPY`` is
  refused), or a PRAGMA from `READ_ONLY_PRAGMAS`: ``StoreError(reason="read_only",
  field="sql", value=<the statement>)``. SQL run on the connection bare (not through
  `query`/`retrying`) is still sandboxed but not allow-listed.
"""

from __future__ import annotations

import logging
import re
import time
from pathlib import Path
from typing import Callable, TypeVar

import duckdb
import pyarrow as pa

from imrisk.schemas import EVENT_KINDS, SIGMA_NAMES, arrow_schema
from imrisk.schemas.errors import StoreError

from .check import quick_check
from .layout import events_dir, parse_segment_name, segment_glob, store_dir

log = logging.getLogger("imrisk.storage.catalog")

__all__ = ["VIEW_OF_KIND", "connect", "query", "retrying", "check_read_only", "READ_ONLY_PRAGMAS", "INTERACTIONS_SQL"]

RETRIES = 5  # re-runs of a statement that opened a segment a compaction had just removed
T = TypeVar("T")

VIEW_OF_KIND = {"detection": "detections", "prediction": "predictions", "outcome": "outcomes",
                "trajectory": "trajectories", "metrics": "metrics", "alert": "alerts",
                "deadletter": "deadletters", "gap": "gaps", "plan": "plans", "twin": "twins"}

_SIGMA = ", ".join(f"d.{n}" for n in SIGMA_NAMES)
INTERACTIONS_SQL = f"""
CREATE OR REPLACE VIEW interactions AS
WITH d AS (
  SELECT * FROM detections QUALIFY row_number() OVER (PARTITION BY mission_id, interaction_id ORDER BY t_ns, source, seq) = 1
), p AS (
  SELECT * FROM predictions QUALIFY row_number() OVER (PARTITION BY mission_id, interaction_id ORDER BY t_ns, source, seq) = 1
), o AS (
  SELECT * FROM outcomes QUALIFY row_number() OVER (PARTITION BY mission_id, interaction_id ORDER BY t_ns, source, seq) = 1
)
SELECT d.mission_id, d.interaction_id, d.object_key, d.task_key, d.config_key, d.perception, d.n_candidates,
       {_SIGMA},
       d.sigma_x_m + d.sigma_y_m + d.sigma_z_m AS sigma_xyz_sum_m,
       d.sigma_roll_rad + d.sigma_pitch_rad + d.sigma_yaw_rad AS sigma_rpy_sum_rad,
       d.est_x_m, d.est_y_m, d.est_z_m, d.est_qx, d.est_qy, d.est_qz, d.est_qw,
       d.t_ns AS detection_t_ns,
       p.model_key, p.model_version, p.status AS prediction_status, p.p_success, p.p_failure,
       p.p_success_calibrated, p.ood_score, p.ood_flag, p.expected_cost, p.recommendation, p.protocol,
       coalesce(p.p_success_gnb, CASE WHEN p.schema_version = 1 THEN p.p_success END) AS p_success_gnb,
       p.p_success_gnb_log, p.p_success_lr, p.p_success_lr_log, p.p_success_base,
       p.weight_gnb, p.weight_gnb_log, p.weight_lr, p.weight_lr_log, p.weight_base, p.aggregation,
       p.ood_conformal_p, p.p_success_twin, p.weight_twin, p.p_success_tol, p.weight_tol,
       p.t_ns AS prediction_t_ns,
       o.success, o.failure_mode, o.fa_distance_m,
       o.true_x_m, o.true_y_m, o.true_z_m, o.true_qx, o.true_qy, o.true_qz, o.true_qw,
       o.end_x_m, o.end_y_m, o.end_z_m, o.end_qx, o.end_qy, o.end_qz, o.end_qw,
       o.desired_x_m, o.desired_y_m, o.desired_z_m,
       o.worker, o.sim_steps, o.reported_by, o.note, o.t_ns AS outcome_t_ns,
       d.sensor_t_ns AS detection_sensor_t_ns
FROM d
LEFT JOIN p USING (mission_id, interaction_id)
LEFT JOIN o USING (mission_id, interaction_id)
"""


def _stream_glob(mission_dir: Path, source: str) -> str:
    """Every segment of one stream of a partition (12 digits after the source, so source
    ``cam-1`` does not match ``cam-1-2``'s segments)."""
    return str(mission_dir / f"part-{source}-{'[0-9]' * 12}*.parquet")


def _sources(store: Path, kind: str, bad: set[Path]) -> list[str]:
    """What the view of `kind` reads: the kind's glob while no segment of it is bad; else
    a glob per healthy partition, a glob per healthy stream of a damaged partition, and
    the good files of a damaged stream (pinned: compaction leaves a damaged stream alone)."""
    d = events_dir(store, kind)
    files = sorted(d.glob("mission=*/part-*.parquet")) if d.is_dir() else []
    if not files:
        return []
    if not bad.intersection(files):
        return [segment_glob(store, kind)]
    out: list[str] = []
    for md in sorted({f.parent for f in files}):
        here = [f for f in files if f.parent == md]
        if not bad.intersection(here):
            out.append(str(md / "part-*.parquet"))
            continue
        streams: dict[str, list[Path]] = {}
        for f in here:
            parsed = parse_segment_name(f.name)
            streams.setdefault(parsed[0] if parsed else "", []).append(f)
        for source, fs in sorted(streams.items()):
            if source and not bad.intersection(fs):
                out.append(_stream_glob(md, source))
            else:
                out += [str(f) for f in fs if f not in bad]
    return out


def connect(store: str | Path, con: duckdb.DuckDBPyConnection | None = None, *,
            dedupe: bool = True) -> duckdb.DuckDBPyConnection:
    """An in-process DuckDB connection with the store's views created, sandboxed to the
    store (read-only, see the module docstring).

    A segment that cannot be read (no Parquet magic at both ends, an impossible footer:
    `check.quick_check` on every segment, or a footer DuckDB refuses while the views are
    made) is left out of the views and named in one warning pointing to ``imrisk check``;
    every other segment, of every mission, stays readable."""
    store = Path(store)
    store = store_dir(store, field="store").resolve()
    con = con or duckdb.connect()
    skipped: list[Path] = []
    for kind in EVENT_KINDS:
        view = VIEW_OF_KIND[kind]
        name = f"_all_{view}" if dedupe and kind in RERUN_VIEWS else view  # every event once
        empty = pa.Table.from_batches([], schema=arrow_schema(kind))
        con.register(f"_empty_{view}", empty)
        d = events_dir(store, kind)
        bad = {f for f in (d.glob("mission=*/part-*.parquet") if d.is_dir() else []) if quick_check(f)}
        while True:
            sources = _sources(store, kind, bad)
            try:
                _create_views(con, view, sources, dedupe, name)
                break
            except StoreError as err:  # a footer DuckDB refuses: leave that file out too
                if err.reason != "corrupt_segment":
                    raise
                found = {Path(err.value)} if err.value else _unreadable_footers(d)
                if not found - bad or not all(f.exists() for f in found):
                    raise
                bad |= found
        if dedupe and kind in RERUN_VIEWS:  # one row per (mission, interaction); re-runs kept apart
            # binding these views reads the footers too: re-run them if a compaction removed a segment
            _retry(lambda: _split_reruns(con, view, RERUN_VIEWS[kind]), view)
        skipped += sorted(bad)
    if skipped:
        log.warning("%d unreadable segment(s) left out of the views: %s; run `imrisk check --store %s` "
                    "(--quarantine moves them aside)", len(skipped), ", ".join(map(str, skipped)), store)
    # interactions picks one row per (mission, interaction) per kind itself, so it reads the
    # raw views: a duplicate (compaction race) can never be counted twice there, at no cost.
    interactions = (INTERACTIONS_SQL.replace("FROM detections", "FROM _raw_detections")
                    .replace("FROM predictions", "FROM _raw_predictions").replace("FROM outcomes", "FROM _raw_outcomes"))
    _retry(lambda: con.execute(interactions), "interactions")
    _sandbox(con, store)
    return con


def _unreadable_footers(d: Path) -> set[Path]:
    """The segments under `d` whose footer pyarrow cannot read (DuckDB named none)."""
    import pyarrow.parquet as pq

    out = set()
    for f in d.glob("mission=*/part-*.parquet"):
        try:
            pq.read_metadata(f)
        except (OSError, pa.ArrowException):
            out.add(f)
    return out


def _create_views(con: duckdb.DuckDBPyConnection, view: str, sources: list[str], dedupe: bool, name: str) -> None:
    """``_raw_<view>`` over the segment files, and `name` (the view, or ``_all_<view>``
    that `_split_reruns` builds on) with every event once when `dedupe`."""
    if not sources:
        con.execute(f"CREATE OR REPLACE VIEW _raw_{view} AS SELECT * FROM _empty_{view}")
        con.execute(f"CREATE OR REPLACE VIEW {name} AS SELECT * FROM _empty_{view}")
        return
    files = ", ".join("'" + src.replace("'", "''") + "'" for src in sources)
    raw = (f"SELECT * EXCLUDE (mission) FROM read_parquet([{files}], hive_partitioning = true, "
           f"hive_types = {{'mission': VARCHAR}}, union_by_name = true) "
           f"UNION ALL BY NAME SELECT * FROM _empty_{view}")
    body = (f"SELECT * FROM _raw_{view} QUALIFY row_number() OVER "
            f"(PARTITION BY mission_id, source, seq) = 1") if dedupe else f"SELECT * FROM _raw_{view}"

    def create():  # union_by_name reads every footer here
        con.execute(f"CREATE OR REPLACE VIEW _raw_{view} AS {raw}")
        con.execute(f"CREATE OR REPLACE VIEW {name} AS {body}")
    _retry(create, view)


def _sandbox(con: duckdb.DuckDBPyConnection, store: Path) -> None:
    """Files only under the store, nothing external, configuration locked (in this order:
    after the lock no SET, PRAGMA or RESET can change any of it)."""
    allowed = (str(store) + "/").replace("'", "''")
    con.execute(f"SET allowed_directories = ['{allowed}']")
    con.execute("SET temp_directory = ''")  # no spill directory: it would be another allowed directory
    con.execute("SET enable_external_access = false")
    con.execute("SET lock_configuration = true")


# PRAGMAs that only read (the ones that set something are parsed as SET and refused anyway)
READ_ONLY_PRAGMAS = frozenset({"table_info", "show", "show_tables", "show_tables_expanded", "show_databases",
                               "database_list", "database_size", "version", "platform", "functions", "collations",
                               "storage_info", "metadata_info", "user_agent"})
_EXPLAIN = re.compile(r"^\s*EXPLAIN\s+(?:ANALYZE\s+)?(?P<inner>.*)$", re.IGNORECASE | re.DOTALL)
_PRAGMA = re.compile(r"^\s*PRAGMA\s+(?P<name>[A-Za-z_][A-Za-z0-9_]*)\s*(?:\(.*\))?\s*;?\s*$", re.IGNORECASE | re.DOTALL)


def check_read_only(sql: str) -> None:
    """Refuse `sql` unless every statement in it only reads (see the module docstring).
    Raises ``StoreError(reason="read_only")`` naming the first statement refused, or
    ``reason="bad_sql"`` if DuckDB cannot parse it. Nothing is run."""
    try:
        statements = duckdb.extract_statements(sql)
    except duckdb.Error as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise StoreError(first, reason="bad_sql", field="sql", value=sql) from None
    if not statements:
        raise StoreError("no statement", reason="bad_sql", field="sql", value=sql)
    for st in statements:
        _check_statement(st)


def _check_statement(st) -> None:
    text = st.query.strip()
    kind = str(st.type).rsplit(".", 1)[-1]
    if kind == "SELECT":
        return
    if kind == "EXPLAIN":
        m = _EXPLAIN.match(text)
        if m and m["inner"].strip():
            try:
                inner = duckdb.extract_statements(m["inner"])
            except duckdb.Error:
                inner = []
            if len(inner) == 1:
                return _check_statement(inner[0])
    if kind == "PRAGMA":
        m = _PRAGMA.match(text)
        if m and m["name"].lower() in READ_ONLY_PRAGMAS:
            return
    raise StoreError(f"only reading statements are allowed (SELECT, WITH ... SELECT, EXPLAIN, DESCRIBE, SHOW, "
                     f"read-only PRAGMA); this is {kind}", reason="read_only", field="sql", value=text)


#: Kinds a re-run task adds rows to (a task re-sent after a partition or a worker's death
#: is simulated again): the view keeps the first row per (mission, interaction) and the
#: view named here keeps the others.
RERUN_VIEWS = {"outcome": "outcome_reruns", "trajectory": "trajectory_reruns"}
_FIRST = "PARTITION BY mission_id, interaction_id ORDER BY t_ns, source, seq"


def _split_reruns(con, view: str, reruns: str) -> None:
    """`view` over ``_all_<view>`` (every event once): the first row per interaction."""
    con.execute(f"CREATE OR REPLACE VIEW {view} AS SELECT * FROM _all_{view} "
                f"QUALIFY row_number() OVER ({_FIRST}) = 1")
    con.execute(f"CREATE OR REPLACE VIEW {reruns} AS SELECT *, row_number() OVER ({_FIRST}) - 1 AS rerun "
                f"FROM _all_{view} QUALIFY rerun >= 1")


_FILE = re.compile(r"""['"]([^'"]+\.parquet)['"]""")


def query(con: duckdb.DuckDBPyConnection, sql: str) -> pa.Table:
    """Run read-only SQL → Arrow table (of its last statement); DuckDB errors become StoreError.

    A statement that could write is refused before anything runs (``reason="read_only"``,
    `check_read_only`); a file outside the store ``reason="outside_store"``. A segment
    DuckDB cannot read gives ``StoreError(reason="corrupt_segment", field="segment",
    value=<path>)``; any other failure ``reason="bad_sql"``."""
    def run() -> pa.Table:
        rel = con.sql(sql)
        if rel is None:  # a statement without a result (SET, CREATE ...)
            return pa.table({})
        return rel.to_arrow_table()
    return retrying(run, sql)


def retrying(fn: Callable[[], T], sql: str, retries: int = RETRIES) -> T:
    """`fn()` (DuckDB work over the store's views, running `sql`), run again while it
    fails only because a segment it listed is gone (a compaction removed it meanwhile);
    other DuckDB errors become StoreError. `sql` is checked by `check_read_only` first.
    Use it for any SQL of your own on a `connect()` connection."""
    check_read_only(sql)
    return _retry(fn, sql, retries)


def _retry(fn: Callable[[], T], sql: str, retries: int = RETRIES) -> T:
    for attempt in range(retries + 1):
        try:
            return fn()
        except duckdb.Error as exc:
            if attempt < retries and _removed_segment(exc) is not None:
                time.sleep(0.005 * (attempt + 1))
                continue
            raise _store_error(exc, sql) from None
    raise AssertionError("unreachable")


def _removed_segment(exc: Exception) -> str | None:
    """The segment a DuckDB IO error names, if that file no longer exists."""
    if not isinstance(exc, duckdb.IOException):
        return None
    m = _FILE.search(str(exc))
    return m.group(1) if m and not Path(m.group(1)).exists() else None


def _store_error(exc: Exception, sql: str) -> StoreError:
    msg = str(exc).strip()
    first = msg.splitlines()[0] if msg else type(exc).__name__
    gone = _removed_segment(exc)
    if gone is not None:
        return StoreError(f"segments kept being removed while read (a compaction?); run it again: {first}",
                          reason="segment_removed", field="segment", value=gone)
    if isinstance(exc, duckdb.PermissionException):
        return StoreError(f"only files inside the store can be read: {first}", reason="outside_store",
                          field="sql", value=sql)
    if "configuration has been locked" in msg:
        return StoreError(f"the configuration of a store connection is locked: {first}", reason="read_only",
                          field="sql", value=sql)
    m = _FILE.search(msg)
    io_like = isinstance(exc, (duckdb.IOException, duckdb.InvalidInputException)) or "magic bytes" in msg.lower()
    if m and io_like:
        return StoreError(f"segment cannot be read: {first}; run `imrisk check --store` (--quarantine moves it aside)",
                          reason="corrupt_segment", field="segment", value=m.group(1))
    if _data_error(exc, msg):  # DuckDB names no file for damaged pages or footers
        return StoreError(f"a segment cannot be decoded ({first}); `imrisk check --store` names it "
                          f"(--quarantine moves it aside)", reason="corrupt_segment", field="segment", value=None)
    return StoreError(first, reason="bad_sql", field="sql", value=sql)


_SQL_ERRORS = (duckdb.ParserException, duckdb.BinderException, duckdb.CatalogException, duckdb.ConversionException,
               duckdb.OutOfRangeException, duckdb.NotImplementedException, duckdb.ConstraintException,
               duckdb.TypeMismatchException, duckdb.InvalidTypeException)


def _data_error(exc: Exception, msg: str) -> bool:
    """A DuckDB failure that comes from file bytes, not from the SQL (thrift, page decoding)."""
    if isinstance(exc, _SQL_ERRORS):
        return False
    low = msg.lower()
    return (type(exc) is duckdb.Error or isinstance(exc, (duckdb.IOException, duckdb.InternalException))
            or any(w in low for w in ("tprotocol", "thrift", "parquet", "don't know what type", "invalid data")))
