"""A live bridge between a ROS 2 graph on rmw_zenoh and the imrisk bus — no ROS install.

It speaks rmw_zenoh's wire conventions directly on a zenoh session (see docs/ros2.md):

- **Topic key**: ``<domain>/<topic without leading/trailing />/<pkg>::msg::dds_::<Name>_/RIHS01_<hash>``.
- **Graph**: liveliness tokens
  ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS>/<enclave>/<namespace>/<node>[/<topic>/<type>/<hash>/<qos>]``
  with every ``/`` inside a name mangled to ``%`` (an empty namespace is ``%``), so the
  bridge's node, its subscription and its publisher show in ``ros2 node list`` /
  ``ros2 topic list``.
- **Samples**: payload = CDR with the 4-byte encapsulation header; attachment = 33 bytes
  (int64 LE sequence number, int64 LE source timestamp ns, LEB128 length 16, 16-byte
  publisher GID) — zenoh-ext's serialisation of ``(i64, i64, [u8])``.

Direction ROS → imrisk: each ``geometry_msgs/msg/PoseWithCovarianceStamped`` (or, with
``pose_type=nav_msgs/msg/Odometry``, each Odometry: header and pose, the twist unused) on
the pose topic becomes one Detection (``t_ns`` = wall time of publication,
``sensor_t_ns`` = header.stamp) on ``imrisk/<mission>/detection/<source>``; interaction ids
are 1, 2, … over accepted messages in arrival order. A sample without a valid
attachment is rejected as rmw_zenoh rejects it; a malformed payload raises the mapping's
typed error; both are counted by reason (`counters`), never published.
Direction imrisk → ROS: each Prediction of the mission *for a detection this bridge
published* becomes a ``diagnostic_msgs/msg/DiagnosticArray`` on the diagnostics topic
whose header carries the stamp and frame of the pose message it answers
(`imrisk.schemas.ros.prediction_to_diagnostics`), and a ``std_msgs/msg/Float64MultiArray``
(layout `imrisk.schemas.ros.PREDICTION_LAYOUT`, no header) on the prediction topic, each
with attachment.

Limits: QoS is reliable/volatile/keep-last 10 both ways (no transient-local cache, no
liveliness/deadline QoS); the GID is sha256(token)[:16] (rmw_zenoh uses XXH3-128 of the
token: GIDs are opaque ids, only uniqueness matters); services and actions are not
bridged; one pose topic per bridge.
"""

from __future__ import annotations

import hashlib
import logging
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable

import zenoh

from imrisk.schemas import ros
from imrisk.schemas import Prediction, SchemaError, mission_events
from imrisk.schemas.transport.bus import Bus, incarnation_id
from imrisk.schemas.intake import Counters
from imrisk.schemas.keys import check_id

log = logging.getLogger("imrisk.ros_bridge")

__all__ = ["ADMIN_SPACE", "topic_key", "mangle", "liveliness_key", "QOS_DEFAULT_KEY", "encode_attachment",
           "decode_attachment", "Attachment", "RosEntity", "RosBridge", "gid_of"]

ADMIN_SPACE = "@ros2_lv"
QOS_DEFAULT_KEY = ":2:,10:,:,:,,"
"""Reliable (rmw_zenoh's default: empty), volatile (2), keep-last (default) depth 10,
infinite deadline/lifespan, automatic liveliness — rmw_zenoh's encoding of rclcpp's
default QoS (fields equal to rmw_zenoh's own defaults are left empty)."""
_ATTACHMENT = struct.Struct("<qqB16s")
MAX_PENDING_STAMPS = 100_000  # header stamps kept for detections not yet predicted


def mangle(name: str) -> str:
    """rmw_zenoh's name mangling inside a liveliness key: every ``/`` becomes ``%``."""
    return name.replace("/", "%")


def _domain(domain: int) -> int:
    if not isinstance(domain, int) or isinstance(domain, bool) or not 0 <= domain <= 232:
        raise SchemaError("a ROS domain id is 0..232", reason="out_of_range", field="domain", value=domain)
    return domain


def topic_key(domain: int, topic: str, type_name: str) -> str:
    """The zenoh key expression rmw_zenoh publishes a topic's samples on."""
    ros.check_topic(topic)
    return f"{_domain(domain)}/{topic.strip('/')}/{ros.dds_type_name(type_name)}/{ros.type_hash(type_name)}"


def liveliness_key(domain: int, zid: str, nid: int, eid: int, kind: str, node: str, namespace: str = "/",
                   enclave: str = "/", topic: str | None = None, type_name: str | None = None,
                   qos: str = QOS_DEFAULT_KEY) -> str:
    """A graph token: ``NN`` (node, no topic), ``MP`` (publisher) or ``MS`` (subscription)."""
    if kind not in ("NN", "MP", "MS"):
        raise SchemaError("NN, MP or MS", reason="out_of_range", field="kind", value=kind)
    parts = [ADMIN_SPACE, str(_domain(domain)), zid, str(nid), str(eid), kind, mangle(enclave), mangle(namespace),
             mangle(node)]
    if kind != "NN":
        if topic is None or type_name is None:
            raise SchemaError("a publisher/subscription token names its topic and type", reason="missing_field",
                              field="topic", value=topic)
        ros.check_topic(topic)
        parts += [mangle(topic), ros.dds_type_name(type_name), ros.type_hash(type_name), qos]
    return "/".join(parts)


def gid_of(token_key: str) -> bytes:
    return hashlib.sha256(token_key.encode()).digest()[:16]


@dataclass(frozen=True, slots=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int
    source_gid: bytes


def encode_attachment(seq: int, t_ns: int, gid: bytes) -> bytes:
    """The 33-byte rmw_zenoh sample attachment."""
    if len(gid) != 16:
        raise SchemaError("a GID has 16 bytes", reason="out_of_range", field="source_gid", value=len(gid))
    return _ATTACHMENT.pack(seq, t_ns, 16, bytes(gid))


def decode_attachment(raw: bytes | None) -> Attachment:
    """33 bytes → `Attachment`, or SchemaError (``missing_attachment``, ``bad_attachment``)."""
    if raw is None:
        raise SchemaError("rmw_zenoh samples carry an attachment (seq, timestamp, gid)",
                          reason="missing_attachment", field="attachment", value=None)
    if len(raw) != _ATTACHMENT.size or raw[16] != 16:
        raise SchemaError("expected 33 bytes: int64 seq, int64 timestamp, length 16, 16-byte gid",
                          reason="bad_attachment", field="attachment", value=bytes(raw[:40]))
    seq, t_ns, _, gid = _ATTACHMENT.unpack(raw)
    return Attachment(seq, t_ns, gid)


@dataclass(frozen=True, slots=True)
class RosEntity:
    """One declared graph entity: its token key and GID."""

    kind: str
    key: str
    gid: bytes


class RosBridge:
    """See the module docstring. ``start()`` declares everything; ``close()`` undeclares it.

    ``clock``: UTC ns for attachments (injectable for tests).
    """

    def __init__(self, bus: Bus, *, mission_id: str, pose_topic: str, prediction_topic: str = "/imrisk/prediction",
                 diagnostics_topic: str = "/imrisk/prediction_diagnostics", pose_type: str = ros.POSE_COV_STAMPED,
                 domain: int = 0, node: str = "imrisk_bridge", namespace: str = "/",
                 object_key: str = ros.DEFAULT_OBJECT_KEY, task_key: str = ros.DEFAULT_TASK_KEY,
                 config_key: str = ros.DEFAULT_CONFIG_KEY, source: str | None = None, first_interaction: int = 1,
                 clock: Callable[[], int] = time.time_ns):
        self.bus = bus
        self.mission_id = check_id("mission_id", mission_id)
        self.pose_topic = ros.check_topic(pose_topic, "pose_topic")
        self.diagnostics_topic = ros.check_topic(diagnostics_topic, "diagnostics_topic")
        if pose_type not in ros.POSE_TYPES:
            raise SchemaError(f"one of {', '.join(ros.POSE_TYPES)}", reason="wrong_type", field="pose_type",
                              value=pose_type)
        self.pose_type = pose_type
        self.prediction_topic = ros.check_topic(prediction_topic, "prediction_topic")
        if namespace != "/":
            ros.check_topic(namespace, "namespace")
        if not node or not all(c.isalnum() and c.isascii() or c == "_" for c in node) or node[0].isdigit():
            raise SchemaError("a ROS node name is [A-Za-z0-9_], not starting with a digit", reason="bad_key",
                              field="node", value=node)
        self.domain, self.node, self.namespace = _domain(domain), node, namespace
        self.keys = dict(object_key=check_id("object_key", object_key), task_key=check_id("task_key", task_key),
                         config_key=check_id("config_key", config_key))
        self.source = check_id("source", source or incarnation_id("ros-bridge"))
        self.clock = clock
        self.counters = Counters()
        self.next_interaction = first_interaction
        self.pose_key = topic_key(domain, pose_topic, pose_type)
        self.diagnostics_key = topic_key(domain, diagnostics_topic, ros.DIAGNOSTIC_ARRAY)
        self._stamps: dict[int, tuple[int, str]] = {}  # detection seq → (header stamp, frame) of its pose
        self._diag_pub = None
        self._diag_seq = 0
        self._diag_gid = b"\0" * 16
        self.prediction_key = topic_key(domain, prediction_topic, ros.FLOAT64_MULTI_ARRAY)
        self.entities: list[RosEntity] = []
        self._lock = threading.Lock()
        self._ros_seq = 0
        self._ours: set[int] = set()  # seqs of the detections this bridge published
        self._det_pub = None
        self._ros_pub = None
        self._pub_gid = b"\0" * 16
        self._declared: list = []

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "RosBridge":
        s = self.bus.session
        zid = str(s.zid())
        common = dict(domain=self.domain, zid=zid, nid=0, node=self.node, namespace=self.namespace)
        specs = [("NN", 0, None, None), ("MS", 1, self.pose_topic, self.pose_type),
                 ("MP", 2, self.prediction_topic, ros.FLOAT64_MULTI_ARRAY),
                 ("MP", 3, self.diagnostics_topic, ros.DIAGNOSTIC_ARRAY)]
        for kind, eid, topic, typ in specs:
            key = liveliness_key(eid=eid, kind=kind, topic=topic, type_name=typ, **common)
            self._declare(s.liveliness().declare_token(key))
            self.entities.append(RosEntity(kind, key, gid_of(key)))
        self._pub_gid = self.entities[2].gid
        self._diag_gid = self.entities[3].gid
        self._diag_pub = self._declare(s.declare_publisher(
            self.diagnostics_key, congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE))
        self._det_pub = self.bus.publisher(self.mission_id, "detection", self.source)
        self._ros_pub = self._declare(s.declare_publisher(
            self.prediction_key, congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE))
        self._declare(s.declare_subscriber(self.pose_key, self._on_ros_sample))
        self._declared.append(self.bus.subscribe(mission_events(self.mission_id, "prediction"), self._on_prediction))
        return self

    def _declare(self, thing):
        self._declared.append(self.bus.declare(thing))
        return thing

    def close(self) -> None:
        """Undeclare the bridge's tokens, subscribers and publishers (the bus stays open)."""
        while self._declared:
            thing = self._declared.pop()
            try:
                (thing.close if hasattr(thing, "close") else thing.undeclare)()
            except Exception:
                pass

    # ------------------------------------------------------------------ ROS → imrisk
    def _on_ros_sample(self, sample: zenoh.Sample) -> None:
        try:
            att = sample.attachment
            decode_attachment(None if att is None else att.to_bytes())
            msg = ros.decode_pose_cov(sample.payload.to_bytes(), self.pose_type)
            with self._lock:
                det = ros.detection_from_pose_cov(msg, mission_id=self.mission_id, interaction_id=self.next_interaction,
                                                  perception=f"ros2:{self.pose_topic}", **self.keys)
                stamped = self._det_pub.put(det)[0]
                self._ours.add(stamped.seq)
                self._stamps[stamped.seq] = (msg.stamp_ns, msg.frame_id)
                while len(self._stamps) > MAX_PENDING_STAMPS:  # never answered: forget the oldest
                    self._stamps.pop(next(iter(self._stamps)))
                self.next_interaction += 1
            self.counters.add("ros.accepted")
        except SchemaError as err:
            self.counters.add(f"ros.rejected.{err.reason}")
            log.warning("rejected a sample on %s: %s", sample.key_expr, err)
        except Exception:
            self.counters.add("handler_errors")
            log.exception("failed on a sample of %s", sample.key_expr)

    # ------------------------------------------------------------------ imrisk → ROS
    def _on_prediction(self, ev, key: str) -> None:
        if not isinstance(ev, Prediction) or ev.detection_source != self.source or ev.detection_seq not in self._ours:
            self.counters.add("predictions.not_ours")
            return
        payload = ros.encode_prediction(ev)
        with self._lock:
            stamp, frame = self._stamps.pop(ev.detection_seq, (ev.t_ns, "world"))
            now = self.clock()
            self._ros_seq += 1
            self._ros_pub.put(payload, attachment=encode_attachment(self._ros_seq, now, self._pub_gid))
            self._diag_seq += 1
            self._diag_pub.put(ros.encode_prediction_diagnostics(ev, stamp_ns=stamp, frame_id=frame),
                               attachment=encode_attachment(self._diag_seq, now, self._diag_gid))
        self.counters.add("ros.published")

    def snapshot(self) -> dict[str, int]:
        return self.counters.snapshot()
