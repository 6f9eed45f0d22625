"""DuckDB over the Parquet store: the views analysts query.

Views (one per kind, plus the join):

- ``detections``, ``predictions``, ``outcomes``, ``trajectories``, ``metrics``,
  ``alerts``, ``deadletters``, ``gaps``: every stored event of that kind, columns as in
  schemas/README.md (the hive column ``mission`` is dropped; use ``mission_id``).
- ``interactions``: one row per (mission_id, interaction_id) that has a detection: σ,
  estimated pose, the first prediction published for it, and its outcome (if any).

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
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Callable, TypeVar

import duckdb
import pyarrow as pa

from imrisk.schemas import EVENT_KINDS, SIGMA_NAMES, arrow_schema
from imrisk.schemas.errors import StoreError

from .layout import events_dir, segment_glob

__all__ = ["VIEW_OF_KIND", "connect", "query", "retrying", "INTERACTIONS_SQL"]

RETRIES = 5  # re-runs of a statement that opened a segment a compaction had just removed
T = TypeVar("T")

VIEW_OF_KIND = {"detection": "detections", "prediction": "predictions", "outcome": "outcomes",
                "trajectory": "trajectories", "metrics": "metrics", "alert": "alerts",
                "deadletter": "deadletters", "gap": "gaps"}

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


def _has_segments(store: Path, kind: str) -> bool:
    d = events_dir(store, kind)
    return d.is_dir() and any(d.glob("mission=*/part-*.parquet"))


def connect(store: str | Path, con: duckdb.DuckDBPyConnection | None = None, *,
            dedupe: bool = True) -> duckdb.DuckDBPyConnection:
    """An in-process DuckDB connection with the store's views created."""
    store = Path(store)
    if not store.is_dir():
        raise StoreError("no such store directory", reason="no_store", field="store", value=str(store))
    con = con or duckdb.connect()
    for kind in EVENT_KINDS:
        view = VIEW_OF_KIND[kind]
        empty = pa.Table.from_batches([], schema=arrow_schema(kind))
        con.register(f"_empty_{view}", empty)
        if _has_segments(store, kind):
            glob = segment_glob(store, kind).replace("'", "''")
            raw = (f"SELECT * EXCLUDE (mission) FROM read_parquet('{glob}', hive_partitioning = true, "
                   f"hive_types = {{'mission': VARCHAR}}, union_by_name = true) "
                   f"UNION ALL BY NAME SELECT * FROM _empty_{view}")
            body = (f"SELECT * FROM _raw_{view} QUALIFY row_number() OVER "
                    f"(PARTITION BY mission_id, source, seq) = 1") if dedupe else f"SELECT * FROM _raw_{view}"

            def create(raw=raw, body=body, view=view):  # union_by_name reads every footer here
                con.execute(f"CREATE OR REPLACE VIEW _raw_{view} AS {raw}")
                con.execute(f"CREATE OR REPLACE VIEW {view} AS {body}")
            retrying(create, view)
        else:
            con.execute(f"CREATE OR REPLACE VIEW _raw_{view} AS SELECT * FROM _empty_{view}")
            con.execute(f"CREATE OR REPLACE VIEW {view} AS SELECT * FROM _empty_{view}")
    # interactions picks one row per (mission, interaction) per kind itself, so it reads the
    # raw views: a duplicate (compaction race) can never be counted twice there, at no cost.
    interactions = (INTERACTIONS_SQL.replace("FROM detections", "FROM _raw_detections")
                    .replace("FROM predictions", "FROM _raw_predictions").replace("FROM outcomes", "FROM _raw_outcomes"))
    retrying(lambda: con.execute(interactions), "interactions")
    return con


_FILE = re.compile(r"""['"]([^'"]+\.parquet)['"]""")


def query(con: duckdb.DuckDBPyConnection, sql: str) -> pa.Table:
    """Run one SQL statement → Arrow table; DuckDB errors become StoreError.

    A segment DuckDB cannot read gives ``StoreError(reason="corrupt_segment",
    field="segment", value=<path>)``; any other failure ``reason="bad_sql"``."""
    def run() -> pa.Table:
        rel = con.sql(sql)
        if rel is None:  # a statement without a result (SET, CREATE ...)
            return pa.table({})
        return rel.to_arrow_table()
    return retrying(run, sql)


def retrying(fn: Callable[[], T], sql: str, retries: int = RETRIES) -> T:
    """`fn()` (DuckDB work over the store's views), run again while it fails only because
    a segment it listed is gone (a compaction removed it meanwhile); other DuckDB errors
    become StoreError. Use it for any SQL of your own on a `connect()` connection."""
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
    m = _FILE.search(msg)
    io_like = isinstance(exc, (duckdb.IOException, duckdb.InvalidInputException)) or "magic bytes" in msg.lower()
    if m and io_like:
        return StoreError(f"segment cannot be read: {first}", reason="corrupt_segment", field="segment", value=m.group(1))
    return StoreError(first, reason="bad_sql", field="sql", value=sql)
