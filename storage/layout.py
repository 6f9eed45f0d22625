"""Where things live in a store directory (one place for every path).

    <store>/events/<kind>/mission=<id>/part-<source>-<first_seq>-<last_seq>.parquet
    <store>/recordings/<mission>.mcap
    <store>/snapshots/<model-key with / as __>/<version>.json

Parquet rows are exactly the wire schema of their kind (`imrisk.schemas.arrow_schema`);
the hive partition column `mission` repeats `mission_id` (always a string).
Temporary files end in `.tmp` and start with `.`, so no glob below matches them.
"""

from __future__ import annotations

from pathlib import Path

from imrisk.schemas.keys import check_id

__all__ = ["events_dir", "mission_dir", "segment_glob", "segment_name", "recording_path", "snapshot_dir"]


def events_dir(store: str | Path, kind: str) -> Path:
    return Path(store) / "events" / kind


def mission_dir(store: str | Path, kind: str, mission_id: str) -> Path:
    return events_dir(store, kind) / f"mission={check_id('mission_id', mission_id)}"


def segment_glob(store: str | Path, kind: str, mission_id: str | None = None) -> str:
    m = "*" if mission_id is None else check_id("mission_id", mission_id)
    return str(events_dir(store, kind) / f"mission={m}" / "part-*.parquet")


def segment_name(source: str, first_seq: int, last_seq: int) -> str:
    return f"part-{check_id('source', source)}-{first_seq:012d}-{last_seq:012d}.parquet"


def recording_path(store: str | Path, mission_id: str) -> Path:
    return Path(store) / "recordings" / f"{check_id('mission_id', mission_id)}.mcap"


def snapshot_dir(store: str | Path, model_key: str) -> Path:
    return Path(store) / "snapshots" / model_key.replace("/", "__")
