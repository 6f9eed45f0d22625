"""imrisk.storage — the mission store: Parquet segments, MCAP recordings, DuckDB views,
history reads (served on the bus by consumers.services.history_server). See storage/README.md for layout, guarantees and example queries."""

from .catalog import INTERACTIONS_SQL, VIEW_OF_KIND, connect, query
from .compaction import CompactionPolicy, CompactionReport, compact, compact_store
from .history import stored_events_tables, stored_missions
from .layout import SegmentRef, list_segments, recording_path, recording_paths, segment_glob, segment_name
from .mcap_log import McapLog, RecordedMessage, read_mission, read_recording, salvage_recording
from .segments import (SegmentWriter, maintenance_lock, read_segment, recover, remove_covered, seed_tracker,
                       stored_streams, seq_coverage, write_segment)

__all__ = [
    "connect", "query", "INTERACTIONS_SQL", "VIEW_OF_KIND", "CompactionPolicy", "CompactionReport", "compact",
    "compact_store", "stored_events_tables", "stored_missions", "SegmentRef", "list_segments", "recording_path",
    "recording_paths", "segment_glob", "segment_name", "McapLog", "RecordedMessage", "read_mission", "read_recording",
    "salvage_recording", "SegmentWriter", "maintenance_lock", "read_segment", "recover", "remove_covered",
    "seed_tracker", "stored_streams", "seq_coverage", "write_segment",
]
