"""ROS 2 bags (MCAP, profile ``ros2``) → Detections and Outcomes of a mission.

`read_bag` reads one ``geometry_msgs/msg/PoseWithCovarianceStamped`` or
``nav_msgs/msg/Odometry`` topic (its header and pose; the twist is not used), in log-time
order, decoding each message with mcap-ros2-support (an implementation we did not
write). Every message either becomes one Detection or is rejected with a typed
`SchemaError` that is counted by reason and reported; the rest go through.

Guarantees and limits:

- Interaction ids are 1, 2, … over the *accepted* detections in bag order (gap-free,
  so the prequential predictor never waits for an interaction that has no detection).
- Two clocks: ``t_ns`` is the UTC wall time of the ingest (the contract's publication
  time); ``sensor_t_ns`` is the header stamp (sim time stays sim time), or the bag's log
  time for a zero stamp. Export and replay place the mission on the sensor's timeline.
- Outcomes come from a ``std_msgs/msg/Bool`` topic (``True`` = success), matched by
  order: the k-th Bool belongs to the k-th pose message (an outcome whose pose message
  was rejected is dropped and counted), or from a CSV ``interaction_id,success,failure_mode``
  keyed by the ids above (`read_outcomes_csv`). They are real-operation Outcomes (schema
  v2): no f_a distance, no poses, no physics steps (null), ``reported_by`` the ingest.
- `write_segments` writes straight into a store (one atomic Parquet segment per kind,
  temp name + fsync + ``os.replace``); an existing segment of the same name is never
  overwritten (StoreError).
"""

from __future__ import annotations

import collections
import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from imrisk.schemas.errors import SchemaError
from imrisk.schemas.events import Detection, Event, Outcome
from imrisk.schemas.keys import check_id
from imrisk.schemas.vocabulary import FAILURE_MODES

from imrisk.schemas import ros

__all__ = ["IngestReport", "BagDetections", "read_bag", "read_bag_outcomes", "read_outcomes_csv",
           "outcomes_from_results", "write_segments", "bag_topics"]



@dataclass
class IngestReport:
    """What happened to each message: counts by reason, and the first errors kept whole."""

    messages: int = 0
    accepted: int = 0
    rejected: collections.Counter = field(default_factory=collections.Counter)
    errors: list[tuple[int, SchemaError]] = field(default_factory=list)
    max_errors: int = 20

    def reject(self, index: int, err: SchemaError) -> None:
        self.rejected[err.reason] += 1
        if len(self.errors) < self.max_errors:
            self.errors.append((index, err))

    def summary(self) -> str:
        lines = [f"{self.messages} messages: {self.accepted} accepted, {sum(self.rejected.values())} rejected"]
        lines += [f"  rejected {reason}: {n}" for reason, n in sorted(self.rejected.items())]
        lines += [f"  message #{i}: {err}" for i, err in self.errors]
        return "\n".join(lines)


@dataclass
class BagDetections:
    detections: list[Detection]
    report: IngestReport
    index_to_interaction: dict[int, int]  # pose message index (0-based, bag order) → interaction id


def _open_reader(f):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    return make_reader(f, decoder_factories=[DecoderFactory()])


def bag_topics(path: str | Path) -> dict[str, str]:
    """topic → schema name of every channel in the bag."""
    with open(path, "rb") as f:
        summary = _open_reader(f).get_summary()
    if summary is None:
        return {}
    return {c.topic: summary.schemas[c.schema_id].name if c.schema_id in summary.schemas else ""
            for c in summary.channels.values()}


def _check_channel(path, topic: str, want_type: str | tuple[str, ...]) -> str:
    """The topic's type, if it is (one of) `want_type`; else SchemaError naming the flag."""
    topics = bag_topics(path)
    want = (want_type,) if isinstance(want_type, str) else want_type
    if topic not in topics:
        raise SchemaError(f"not in the bag (it has: {', '.join(sorted(topics)) or 'no topics'})",
                          reason="bad_key", field="--topic", value=topic)
    if topics[topic] not in want:
        raise SchemaError(f"carries {topics[topic]!r}, expected {' or '.join(want)}", reason="wrong_type",
                          field="--topic", value=topic)
    return topics[topic]


def _iter_raw(path, topic: str):
    """(index, schema, channel, message) in log-time order for one topic."""
    with open(path, "rb") as f:
        reader = _open_reader(f)
        header = reader.get_header()
        if header.profile != "ros2":
            raise SchemaError("an MCAP ROS 2 bag has profile 'ros2'", reason="wrong_type", field="profile",
                              value=header.profile)
        for i, (schema, channel, message) in enumerate(reader.iter_messages(topics=[topic], log_time_order=True)):
            yield i, schema, channel, message


def _decoder(schema, channel, cache: dict):
    from mcap_ros2.decoder import DecoderFactory

    if channel.message_encoding != "cdr" or schema is None or schema.encoding != "ros2msg":
        raise SchemaError("expected message encoding 'cdr' with schema encoding 'ros2msg'", reason="wrong_type",
                          field="message_encoding", value=(channel.message_encoding, getattr(schema, "encoding", None)))
    dec = cache.get(schema.id)
    if dec is None:
        dec = cache[schema.id] = DecoderFactory().decoder_for("cdr", schema)
    return dec


def _decode(dec, data: bytes, type_name: str):
    """mcap-ros2-support's decode; on its failure our strict decoder names the field."""
    try:
        return dec(data)
    except Exception as exc:
        ros.decode_cdr(type_name, data)  # raises the precise SchemaError if it can
        raise SchemaError(f"mcap-ros2-support cannot decode it ({type(exc).__name__}: {exc})", reason="bad_cdr",
                          field="payload", value=len(data)) from None


def read_bag(path: str | Path, topic: str, *, mission_id: str, object_key: str = ros.DEFAULT_OBJECT_KEY,
             task_key: str = ros.DEFAULT_TASK_KEY, config_key: str = ros.DEFAULT_CONFIG_KEY,
             first_interaction: int = 1) -> BagDetections:
    """Every PoseWithCovarianceStamped or Odometry on `topic` → a Detection (or a counted rejection)."""
    ros.check_topic(topic, "--topic")
    check_id("mission_id", mission_id)
    for name, v in (("--object", object_key), ("--task", task_key), ("--config", config_key)):
        check_id(name, v)
    type_name = _check_channel(path, topic, ros.POSE_TYPES)
    report = IngestReport()
    out: list[Detection] = []
    index_map: dict[int, int] = {}
    cache: dict = {}
    for i, schema, channel, message in _iter_raw(path, topic):
        report.messages += 1
        try:
            msg = ros.pose_cov_from_ros(_decode(_decoder(schema, channel, cache), message.data, type_name))
            iid = first_interaction + len(out)
            det = ros.detection_from_pose_cov(
                msg, mission_id=mission_id, interaction_id=iid, object_key=object_key, task_key=task_key,
                config_key=config_key, perception=f"ros2:{topic}", sensor_t_ns=msg.stamp_ns or message.log_time)
        except SchemaError as err:
            report.reject(i, err)
            continue
        out.append(det)
        index_map[i] = det.interaction_id
        report.accepted += 1
    return BagDetections(out, report, index_map)


def read_bag_outcomes(path: str | Path, topic: str) -> list[tuple[bool, int]]:
    """A ``std_msgs/msg/Bool`` topic → [(success, log_time_ns)] in log-time order."""
    ros.check_topic(topic, "--outcome-topic")
    _check_channel(path, topic, ros.BOOL)
    cache: dict = {}
    out = []
    for _, schema, channel, message in _iter_raw(path, topic):
        out.append((bool(_decode(_decoder(schema, channel, cache), message.data, ros.BOOL).data), message.log_time))
    return out


def read_outcomes_csv(path: str | Path) -> dict[int, tuple[bool, str]]:
    """An operator's CSV with header ``interaction_id,success,failure_mode`` → {id: (success, mode)}.

    ``success``: true/false/1/0/yes/no; ``failure_mode`` may be empty ("none" on success,
    "unknown" on failure) or one of :data:`FAILURE_MODES`. Raises SchemaError naming the
    line and column of the first bad cell.
    """
    out: dict[int, tuple[bool, str]] = {}
    with open(path, newline="") as f:
        rows = csv.DictReader(f)
        need = {"interaction_id", "success"}
        if rows.fieldnames is None or not need <= set(rows.fieldnames):
            raise SchemaError("header must be interaction_id,success,failure_mode", reason="missing_field",
                              field=f"{path}:1", value=rows.fieldnames)
        for line, row in enumerate(rows, start=2):
            try:
                iid = int(row["interaction_id"])
                if iid < 1:
                    raise ValueError
            except (TypeError, ValueError):
                raise SchemaError("an integer >= 1", reason="wrong_type", field=f"{path}:{line}:interaction_id",
                                  value=row["interaction_id"]) from None
            s = (row["success"] or "").strip().lower()
            if s not in ("true", "false", "1", "0", "yes", "no"):
                raise SchemaError("true/false/1/0/yes/no", reason="wrong_type", field=f"{path}:{line}:success",
                                  value=row["success"])
            ok = s in ("true", "1", "yes")
            mode = (row.get("failure_mode") or "").strip() or ("none" if ok else "unknown")
            if mode not in FAILURE_MODES or (ok and mode != "none"):
                raise SchemaError(f"one of {', '.join(FAILURE_MODES)} ('none' iff success)", reason="out_of_range",
                                  field=f"{path}:{line}:failure_mode", value=mode)
            if iid in out:
                raise SchemaError("listed twice", reason="out_of_range", field=f"{path}:{line}:interaction_id", value=iid)
            out[iid] = (ok, mode)
    return out


def outcomes_from_results(detections: Sequence[Detection], results: dict[int, tuple[bool, str, int | None]]) -> list[Outcome]:
    """Outcomes for the detections that have a result {interaction_id: (success, mode, bag time or None)}.

    A real outcome has no measured f_a distance, poses or physics steps: they are null.
    ``t_ns`` is the wall time of the ingest (the bag time of a Bool is not a publication time)."""
    by_id = {d.interaction_id: d for d in detections}
    out = []
    for iid in sorted(results):
        d = by_id.get(iid)
        if d is None:
            continue
        ok, mode, _bag_t = results[iid]
        out.append(Outcome(mission_id=d.mission_id, interaction_id=iid, success=ok, failure_mode=mode,
                           worker="", reported_by="ros-ingest"))
    return out


def write_segments(store: str | Path, source: str, events: Iterable[Event]) -> list[Path]:
    """Events (one mission, any kinds) → one Parquet segment per kind, seq 1..n per kind,
    through the store's own event log (atomic writes; a stream already stored is refused
    with StoreError(reason="duplicate"): use another --source)."""
    import dataclasses

    from imrisk.storage.eventlog import ParquetEventLog
    from imrisk.storage.layout import list_segments

    check_id("source", source)
    by_kind: dict[tuple[str, str], list[Event]] = {}
    for ev in events:
        by_kind.setdefault((ev.mission_id, ev.KIND), []).append(ev)
    renumbered = [dataclasses.replace(e, source=source, seq=i)
                  for evs in by_kind.values() for i, e in enumerate(evs, start=1)]
    before = {ref.path for ref in list_segments(store)}
    ParquetEventLog(store).append(renumbered)
    return sorted(ref.path for ref in list_segments(store) if ref.path not in before)
