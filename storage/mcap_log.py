"""MCAP recordings: the raw bus payloads of a mission, bytes exactly as received.

File: ``recordings/<mission>.mcap`` (later recorder incarnations of the same mission
write ``<mission>+1.mcap``, ``<mission>+2.mcap``, ...; see `layout`). Profile ``imrisk``.

**A long recording is cut into parts.** The mcap writer keeps one chunk index a chunk in
memory until the file's summary is written, so one file per mission would grow the
recorder's memory with the mission (about 0.65 KB a chunk, measured with tracemalloc:
9 MiB for the 14 281 chunks of 300 000 interactions, 150 s at 2 000 interactions/s). The recorder ends a part once it holds ``part_bytes`` of payloads
(`Recorder`'s ``mcap_part_bytes``, default 1 GiB: at most 4 096 chunks of 256 KiB) and
goes on in the next, as a restart does: the same naming, one timeline.

**A restart continues the recording in a new part; no part is empty.** An MCAP file cut
by a crash has no footer and cannot be appended to, so each recorder incarnation that
records something writes the next part, and `read_mission` reads the parts in the order
written: one timeline (log times never go back from one part to the next). No empty
part is left: a part is created at the first message (`open_next_recording`), a part
closed without a message is deleted by `close`, and a part a killed writer left without
one complete message is deleted by the next `open_next_recording` of that mission. A
part being written holds an flock, so that tidy never touches another live writer's
part (nor does `imrisk check` report one as empty).

- **Channels**: one per key expression (topic = the key, e.g.
  ``imrisk/m-1/detection/perception-1``), metadata ``{"kind": <kind>}``.
- **Schemas**: one per kind, name ``imrisk.<kind>.v<version>``, encoding ``arrow``, data =
  the Arrow schema serialised as an IPC schema message (`pyarrow.Schema.serialize`;
  read back with ``pa.ipc.read_schema``). A key that names no kind (a payload that was
  dead-lettered for its key) gets schema id 0 and message encoding
  ``application/octet-stream``.
- **Messages**: message encoding ``arrow.ipc.stream`` — each message is one wire payload
  (an Arrow IPC stream, schema included, so a message decodes alone); ``log_time`` =
  receive time, ``publish_time`` = the first event's ``t_ns`` (= log time if the payload
  cannot be decoded); ``sequence`` = a per-file message counter.
- **Chunks**: zstd, ``chunk_size`` bytes (default 256 KiB). `McapLog.flush` closes the
  chunk in progress; a writer killed before `close` loses only what is in the open
  chunk — at most ``chunk_size`` bytes or what arrived since the last `flush`.
- **Duplicates**: every payload is recorded as received, re-deliveries included (it is a
  log of the bus, not of accepted events; replays are deduplicated by each consumer's
  Intake, and the Parquet store holds each event once).

Reading: `read_recording` (the seeking reader; any damage → `StoreError`) and
`salvage_recording` for a file cut by a crash: every message of every complete chunk,
then `StoreError(reason="truncated")` at the cut — never an mcap/struct exception.
"""

from __future__ import annotations

import fcntl
import os
import struct
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Iterator

import pyarrow as pa
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from imrisk.schemas.codec import arrow_schema
from imrisk.schemas.errors import StoreError
from imrisk.schemas.events import SCHEMA_VERSION
from imrisk.schemas.keys import kind_of_key

__all__ = ["PROFILE", "MCAP_PART_BYTES", "MESSAGE_ENCODING", "SCHEMA_ENCODING", "McapLog", "RecordedMessage",
           "read_recording", "salvage_recording", "read_mission", "open_next_recording", "in_use", "has_messages"]

PROFILE = "imrisk"
MESSAGE_ENCODING = "arrow.ipc.stream"
SCHEMA_ENCODING = "arrow"
RAW_ENCODING = "application/octet-stream"
MCAP_PART_BYTES = 1 << 30  # the recorder goes on in a new part after this many payload bytes


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    key_expr: str
    payload: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    message_encoding: str
    kind: str | None
    schema: pa.Schema | None = None


class McapLog:
    """Appends raw payloads to one MCAP file (created fresh; refuses to overwrite).

    Thread-safe. `flush` ends the open chunk and flushes the OS buffer (``fsync=True``
    also fsyncs); `close` writes the summary and footer, or deletes the file if no
    message was written. The file is flock'ed while open (`in_use`).
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 256 * 1024, mission_id: str = ""):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._f = open(self.path, "xb")
        except FileExistsError:
            raise StoreError("recording exists already", reason="exists", field="recording", value=str(self.path)) from None
        fcntl.flock(self._f.fileno(), fcntl.LOCK_EX)  # "being written" (see in_use); the kernel drops it at death
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library="imrisk")
        if mission_id:
            self._w.add_metadata("imrisk", {"mission_id": mission_id})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq = 0
        self._lock = threading.Lock()
        self._closed = False
        self.messages = 0
        self.bytes = 0  # payload bytes written (what the chunks hold, before compression)

    def _channel(self, key_expr: str) -> int:
        cid = self._channels.get(key_expr)
        if cid is not None:
            return cid
        kind = kind_of_key(key_expr)
        sid = 0
        if kind is not None:
            sid = self._schemas.get(kind, 0)
            if not sid:
                schema = arrow_schema(kind)
                sid = self._w.register_schema(f"imrisk.{kind}.v{SCHEMA_VERSION}", SCHEMA_ENCODING,
                                              schema.serialize().to_pybytes())
                self._schemas[kind] = sid
        cid = self._w.register_channel(key_expr, MESSAGE_ENCODING if kind else RAW_ENCODING, sid,
                                       {"kind": kind or ""})
        self._channels[key_expr] = cid
        return cid

    def write(self, key_expr: str, payload: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        with self._lock:
            if self._closed:
                raise StoreError("recording is closed", reason="closed", field="recording", value=str(self.path))
            cid = self._channel(key_expr)
            self._seq += 1
            self._w.add_message(cid, log_time=log_time_ns, data=bytes(payload),
                                publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
                                sequence=self._seq & 0xFFFFFFFF)
            self.messages += 1
            self.bytes += len(payload)

    def flush(self, fsync: bool = False) -> None:
        with self._lock:
            if self._closed:
                return
            self._w.flush()
            if fsync:
                os.fsync(self._f.fileno())

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._w.finish()
            self._f.flush()
            os.fsync(self._f.fileno())
            if self.messages == 0:  # nothing was recorded: leave no empty part behind
                self.path.unlink(missing_ok=True)
            self._f.close()


def _to_message(schema_rec, channel, message, schemas: dict) -> RecordedMessage:
    schema = None
    if schema_rec is not None:
        schema = schemas.get(schema_rec.id)
        if schema is None and schema_rec.encoding == SCHEMA_ENCODING:
            try:
                schema = schemas[schema_rec.id] = pa.ipc.read_schema(pa.py_buffer(schema_rec.data))
            except pa.ArrowException:
                schema = None
    kind = (channel.metadata or {}).get("kind") or None
    return RecordedMessage(channel.topic, bytes(message.data), message.log_time, message.publish_time,
                           message.sequence, channel.message_encoding, kind, schema)


def _open(source: str | Path | IO[bytes]):
    if isinstance(source, (str, Path)):
        try:
            return open(source, "rb"), str(source)
        except OSError as exc:
            raise StoreError(f"cannot open recording: {exc}", reason="no_recording", field="recording", value=str(source)) from None
    return source, getattr(source, "name", "<stream>")


def read_recording(source: str | Path | IO[bytes]) -> Iterator[RecordedMessage]:
    """Every message of an intact recording, in log-time order (the seeking reader).
    A damaged or truncated file raises StoreError (use `salvage_recording` for those)."""
    f, name = _open(source)
    try:
        reader = make_reader(f)
        schemas: dict = {}
        for s, c, m in reader.iter_messages(log_time_order=True):
            yield _to_message(s, c, m, schemas)
    except StoreError:
        raise
    except (McapError, struct.error, EOFError, ValueError, KeyError, IndexError, OSError) as exc:
        raise StoreError(f"recording cannot be read ({type(exc).__name__}: {exc}); try salvage",
                         reason="corrupt_recording", field="recording", value=name) from None
    finally:
        if isinstance(source, (str, Path)):
            f.close()


def salvage_recording(source: str | Path | IO[bytes]) -> Iterator[RecordedMessage]:
    """Every message of every complete chunk, in file order (= receive order), reading
    forward only. A file cut short (a killed writer) raises ``StoreError(reason=
    "truncated")`` after the last complete chunk's messages; damaged bytes raise
    ``StoreError(reason="corrupt_recording")``. An intact file reads to the end."""
    f, name = _open(source)
    try:
        reader = NonSeekingReader(f, validate_crcs=True)
        schemas: dict = {}
        for s, c, m in reader.iter_messages(log_time_order=False):
            yield _to_message(s, c, m, schemas)
    except StoreError:
        raise
    except (EndOfFile, struct.error, EOFError) as exc:
        raise StoreError(f"recording ends early ({type(exc).__name__})", reason="truncated",
                         field="recording", value=name) from None
    except Exception as exc:  # mcap raises assorted errors on garbage (McapError, zstd, ValueError...)
        raise StoreError(f"recording is damaged ({type(exc).__name__}: {exc})", reason="corrupt_recording",
                         field="recording", value=name) from None
    finally:
        if isinstance(source, (str, Path)):
            f.close()


def read_mission(store: str | Path, mission_id: str, *, on_damage=None) -> Iterator[RecordedMessage]:
    """Every recorded message of a mission: all recording parts in the order written,
    each salvaged (a part cut by a crash yields its complete chunks; `on_damage(err)` is
    called with the StoreError, default: ignored). StoreError if there is no recording."""
    from .layout import recording_paths

    paths = recording_paths(store, mission_id)
    if not paths:
        raise StoreError("no recording for this mission", reason="no_recording", field="mission_id", value=mission_id)
    for p in paths:
        try:
            yield from salvage_recording(p)
        except StoreError as err:
            if on_damage:
                on_damage(err)


def in_use(path: str | Path) -> bool:
    """True while an `McapLog` (of any process) has `path` open for writing."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # closing drops the probe's lock
    return False


def has_messages(path: str | Path) -> bool:
    """True if the recording holds at least one complete message (reads up to the first)."""
    try:
        for _ in salvage_recording(path):
            return True
    except StoreError:
        pass
    return False


def open_next_recording(store: str | Path, mission_id: str, **kw) -> McapLog:
    """The mission's next recording part (`layout.next_recording_path`), after deleting
    the parts a killed writer left without one complete message (newest first, stopping
    at the first part that has one; a part being written by a live `McapLog` is left)."""
    from .layout import next_recording_path, recording_paths

    for part in reversed(recording_paths(store, mission_id)):
        if in_use(part) or has_messages(part):
            break
        part.unlink(missing_ok=True)
    return McapLog(next_recording_path(store, mission_id), mission_id=mission_id, **kw)
