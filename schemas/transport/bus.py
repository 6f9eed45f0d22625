"""The zenoh bus: sessions, typed publishers and subscribers.

Lives beside the wire contract because every layer (storage, producers, consumers, ops)
talks over it; domain modules never import it.

Guarantees and limits:

- **Sessions** default to an embedded *peer* on loopback with multicast scouting off;
  endpoints are explicit (`listen`, `connect`). `mode="router"` makes this Python
  process the router (there is no zenohd here). A zenoh json5 file can be loaded whole.
- **Publishing** is RELIABLE with congestion control BLOCK: a slow subscriber slows the
  publisher instead of losing events. Reliability is per hop, so every event also
  carries a gap-free ``seq`` per ``source``, assigned here.
- **Subscribing** decodes and validates every payload. A payload that fails is never
  delivered: it is counted by reason and kept as a `DeadLetter`. Events already seen
  (same ``(source, seq)``) are dropped and counted; a jump in ``seq`` is reported as a
  `Gap` (a late arrival that fills a gap is still delivered, once).
- **Repair.** Every publisher keeps its recent payloads (``cache_bytes``, default
  64 MiB per stream, 256 MiB per session: the largest cache gives way first) behind the queryable ``imrisk/@cache/<mission>/<kind>/<source>``; a
  subscriber with ``recover=True`` (see `recovery.Recovery`) asks those caches for the
  head of each stream and fetches whatever its seq bookkeeping says it has not seen.
  So an event published while a subscriber was down, or lost while a router
  restarted, still arrives exactly once, as long as its publisher is alive and has it.
- Handlers run on one receive thread per subscriber, fed by a bounded channel
  (`receive`): a slow handler makes zenoh wait instead of buffering samples without
  bound. `EventSubscriber` can also feed a `queue.Queue` so a consumer folds events on
  one thread. `close()` undeclares everything (no hang at exit).
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import zenoh

from imrisk.schemas.codec import MEDIA_TYPE
from imrisk.schemas.errors import BusError, ImriskError, SchemaError
from imrisk.schemas.events import Event
from imrisk.schemas.intake import Counters, Intake, SeqTracker
from imrisk.schemas.publishing import StreamPublisher
from imrisk.schemas.keys import cache_key, check_id, event_key

log = logging.getLogger("imrisk.bus")

__all__ = ["BusConfig", "Bus", "EventPublisher", "EventSubscriber", "SeqTracker", "Counters", "incarnation_id", "LOOPBACK",
           "ADMINSPACE_READ", "receive", "RECEIVE_QUEUE"]

LOOPBACK = "tcp/127.0.0.1:7447"
ADMINSPACE_READ = {"adminspace": {"enabled": True, "permissions": {"read": True, "write": False}}}
"""``BusConfig.extra`` that lets a session read its own admin space (its bound locators)."""
CACHE_BYTES = 64 * 1024 * 1024  # per stream
CACHE_BUDGET = 256 * 1024 * 1024  # per session, over all its streams (largest cache gives way first)


def incarnation_id(name: str) -> str:
    """A source id unique to this process run: `<name>-<6 hex>` (seq restarts at 1 safely)."""
    return check_id("source", f"{name[:57]}-{uuid.uuid4().hex[:6]}")


def _json(cfg: zenoh.Config, key: str):
    try:
        return json.loads(cfg.get_json(key))
    except Exception:
        return None


def _user_of(cfg: zenoh.Config) -> str | None:
    u = _json(cfg, "transport/auth/usrpwd/user")
    return u if isinstance(u, str) else None


def _dials(cfg: zenoh.Config) -> bool:
    """A peer or client that has endpoints to connect to (a router listens: never alone)."""
    return _json(cfg, "mode") in ("peer", "client") and bool(_json(cfg, "connect/endpoints"))


def _check_endpoint(ep: str) -> str:
    if not isinstance(ep, str) or "/" not in ep or not ep.split("/", 1)[1]:
        raise BusError("an endpoint looks like tcp/127.0.0.1:7447", reason="bad_endpoint", field="endpoint", value=ep)
    return ep


@dataclass(frozen=True)
class BusConfig:
    """How to open a zenoh session.

    mode: "peer" (default), "client" or "router". listen/connect: endpoints such as
    ``tcp/127.0.0.1:7447``. config_file: a zenoh json5 config; when given it is loaded
    first and the other fields override only what they set explicitly.
    """

    mode: str | None = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    gossip: bool = True
    extra: dict = field(default_factory=dict)

    def to_zenoh(self) -> zenoh.Config:
        if self.mode is not None and self.mode not in ("peer", "client", "router"):
            raise BusError("mode must be peer, client or router", reason="bad_mode", field="mode", value=self.mode)
        if self.config_file:
            path = Path(self.config_file)
            if not path.is_file():
                raise BusError("config file not found", reason="bad_config", field="config_file", value=str(path))
            try:
                cfg = zenoh.Config.from_file(str(path))
            except Exception as exc:  # zenoh raises its own ZError
                raise BusError(f"zenoh cannot load it: {exc}", reason="bad_config", field="config_file", value=str(path)) from None
        else:
            cfg = zenoh.Config()
            cfg.insert_json5("scouting/multicast/enabled", "false")
            cfg.insert_json5("scouting/gossip/enabled", json.dumps(self.gossip))
        try:
            if self.mode is not None or not self.config_file:
                cfg.insert_json5("mode", json.dumps(self.mode or "peer"))
            if self.listen or not self.config_file:
                cfg.insert_json5("listen/endpoints", json.dumps([_check_endpoint(e) for e in self.listen]))
            if self.connect:
                cfg.insert_json5("connect/endpoints", json.dumps([_check_endpoint(e) for e in self.connect]))
            for k, v in self.extra.items():
                cfg.insert_json5(k, json.dumps(v))
        except ImriskError:
            raise
        except Exception as exc:
            raise BusError(f"zenoh rejects the config: {exc}", reason="bad_config", field="config", value=str(self)) from None
        return cfg


class PayloadCache:
    """A publisher's most recent payloads by seq range, bounded in bytes (oldest dropped first)."""

    def __init__(self, max_bytes: int = CACHE_BYTES):
        self.max_bytes = max_bytes
        self._items: collections.deque[tuple[int, int, bytes]] = collections.deque()
        self._bytes = 0
        self._lock = threading.Lock()

    def add(self, first: int, last: int, payload: bytes) -> None:
        if self.max_bytes <= 0:
            return
        with self._lock:
            self._items.append((first, last, payload))
            self._bytes += len(payload)
            while self._bytes > self.max_bytes and len(self._items) > 1:
                self._bytes -= len(self._items.popleft()[2])

    @property
    def bytes(self) -> int:
        return self._bytes

    def drop_oldest(self) -> int:
        """Forget the oldest payload (keeps the newest); returns the bytes freed."""
        with self._lock:
            if len(self._items) <= 1:
                return 0
            n = len(self._items.popleft()[2])
            self._bytes -= n
            return n

    def head(self) -> dict | None:
        """``{"first", "last", "payloads", "bytes"}`` of what is held, or None if empty."""
        with self._lock:
            if not self._items:
                return None
            return {"first": self._items[0][0], "last": self._items[-1][1], "payloads": len(self._items),
                    "bytes": self._bytes}

    def range(self, lo: int, hi: int) -> list[bytes]:
        """The payloads holding any seq in ``[lo, hi]``, in seq order."""
        with self._lock:
            return [p for a, b, p in self._items if b >= lo and a <= hi]


def answer_query(query, respond: Callable[[object], None], what: str) -> None:
    """Run ``respond(query)`` on zenoh's thread: an `ImriskError` becomes an error reply
    naming its field, anything else an ``[internal]`` error reply (logged); the query is
    always dropped, so the querier never waits for its timeout."""
    try:
        respond(query)
    except ImriskError as err:
        query.reply_err(str(err))
    except Exception as exc:  # never kill zenoh's thread; tell the querier
        log.exception("%s query failed: %s", what, query.selector)
        query.reply_err(f"[internal] {type(exc).__name__}: {exc}")
    finally:
        query.drop()


def _seq_param(query, name: str, default: int) -> int:
    raw = query.parameters.get(name)
    if raw is None:
        return default
    try:
        v = int(raw)
        if v < 0:
            raise ValueError
        return v
    except ValueError:
        raise SchemaError("must be an integer >= 0", reason="out_of_range", field=name, value=raw) from None


class EventPublisher(StreamPublisher):
    """Publishes events of one kind for one mission as one source, assigning ``seq``.

    The payloads sent are also kept in a `PayloadCache` served at
    ``imrisk/@cache/<mission>/<kind>/<source>``: ``?head`` answers one JSON object
    (``first``, ``last`` seq held), ``?from=A;to=B`` the payloads holding seqs A..B.
    """

    def __init__(self, bus: "Bus", mission_id: str, kind: str, source: str, first_seq: int = 1,
                 cache_bytes: int = CACHE_BYTES):
        super().__init__(bus, mission_id, kind, source, first_seq)
        self.cache_key = cache_key(self.key)
        self.cache = PayloadCache(cache_bytes)
        self._pub = bus.session.declare_publisher(
            self.key, encoding=zenoh.Encoding(MEDIA_TYPE),
            congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
        self._cache_q = bus.session.declare_queryable(self.cache_key, self._on_cache_query) if cache_bytes > 0 else None
        self.on_sent: Callable[[int, int], None] | None = None  # (first, last seq) after each put (`acks.AckWatch`)

    def _send(self, first_seq: int, n: int, payload: bytes) -> None:
        self.cache.add(first_seq, first_seq + n - 1, payload)
        self.bus._trim_caches()
        self._pub.put(payload)
        if self.on_sent is not None:
            self.on_sent(first_seq, first_seq + n - 1)

    def _on_cache_query(self, query) -> None:
        answer_query(query, self._answer_cache, "cache")

    def _answer_cache(self, query) -> None:
        if query.parameters.get("head") is not None or (query.parameters.get("from") is None
                                                         and query.parameters.get("to") is None):
            head = self.cache.head()
            if head is not None:
                query.reply(self.cache_key, json.dumps(head).encode(), encoding="application/json")
            return
        lo, hi = _seq_param(query, "from", 1), _seq_param(query, "to", 2**63)
        for payload in self.cache.range(lo, hi):
            query.reply(self.cache_key, payload, encoding=MEDIA_TYPE)
        self.bus.counters.add("cache.served")

    def close(self) -> None:
        for thing in (self._cache_q, self._pub):
            try:
                if thing is not None:
                    thing.undeclare()
            except Exception:
                pass


class EventSubscriber(Intake):
    """Decoded, validated, deduplicated events from a key expression (see `Intake`).

    ``handler(event, key_expr)`` is called once per accepted event on a zenoh thread;
    with ``handler=None`` events go to ``self.queue`` (``(event, key_expr)`` tuples) so a
    consumer can fold them on one thread. ``recover=True`` also runs a `Recovery`
    (every ``recover_interval_s``) that fetches missed events from the publishers' caches.
    ``inbox(subscriber, payload, key_expr)``: received payloads are admitted (`Intake.admit`)
    and handed to it instead of being ingested here, for a consumer that feeds them in
    batches (`batch_intake.feed_many(subscriber, ..., admitted=True)`); recovered ones are
    still ingested (through ``handler``). ``backlog()``: true while that consumer holds
    payloads not yet fed (its Recovery then leaves the streams' tails for later).
    """

    def __init__(self, bus: "Bus", key_expr: str, handler: Callable[[Event, str], None] | None = None, *,
                 recover: bool = False, recover_interval_s: float = 1.0,
                 inbox: Callable[[Intake, bytes, str], None] | None = None,
                 backlog: Callable[[], bool] | None = None, **kw):
        super().__init__(handler, component=bus.component, **kw)
        self.bus, self.key_expr, self.inbox = bus, key_expr, inbox
        self._sub, self._drain = receive(bus.session, key_expr, self._on_sample, name=f"sub {key_expr}")
        self.recovery = None
        if recover:
            from imrisk.schemas.transport.recovery import Recovery
            self.recovery = Recovery(bus.session, self, key_expr, interval_s=recover_interval_s,
                                     backlog=backlog).start()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            if self.admit(key, len(sample.payload)) == "over_rate":  # dropped before any copy
                return
            if self.inbox is not None:
                self.inbox(self, sample.payload.to_bytes(), key)
            else:
                self.ingest(sample.payload.to_bytes(), key, admitted=True)
        except Exception:  # a handler bug must not kill zenoh's thread silently
            log.exception("handler failed for %s", key)
            self.counters.add("handler_errors")

    def close(self) -> None:
        if self.recovery is not None:
            self.recovery.close()
        try:
            self._sub.undeclare()
        except Exception:
            pass
        self._drain.join(timeout=10)


#: Samples a subscriber's channel holds before zenoh's receive path waits for it.
RECEIVE_QUEUE = 32


def receive(session: zenoh.Session, key_expr: str, on_sample: Callable[[zenoh.Sample], None], *,
            capacity: int = RECEIVE_QUEUE, name: str = "receive"):
    """Declare a subscriber whose samples go through a bounded FIFO channel to one thread
    of ours calling ``on_sample`` → (subscriber, thread). The thread ends once the
    subscriber is undeclared and its channel drained.

    Why not a Python callback on zenoh's thread: measured (1.10, a router session, two
    subscribers, three busy Python threads, 800 × 1 MiB puts) a callback waiting for the
    GIL let zenoh buffer about 280 MiB of samples; this channel holds at most
    ``capacity`` samples (+30 MiB) and, when full, makes zenoh wait, so a BLOCK publisher
    slows down (nothing is lost) and a DROP publisher's excess is dropped at its end.
    """
    sub = session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(capacity))

    def drain() -> None:
        try:
            for sample in sub:
                try:
                    on_sample(sample)
                except Exception:  # one bad sample must not end the subscription
                    log.exception("%s: handling a sample failed", name)
        except Exception:  # the session closed under us
            log.debug("%s: channel closed", name, exc_info=True)
    t = threading.Thread(target=drain, name=name[:15], daemon=True)
    t.start()
    return sub, t


class Bus:
    """One zenoh session plus the publishers/subscribers declared on it."""

    def __init__(self, session: zenoh.Session, component: str = "imrisk", cache_budget: int = CACHE_BUDGET):
        self.session = session
        self.cache_budget = cache_budget
        self.component = check_id("component", component)
        self.counters = Counters()
        self._closeables: list = []
        self._publishers: dict[str, EventPublisher] = {}
        self._closed = False
        self.identity: str | None = None  # the usrpwd user this session logged in as, if any
        self.link_error: str | None = None  # why it had no link right after opening (`open`)

    @classmethod
    def open(cls, config: BusConfig | None = None, component: str = "imrisk", *,
             link_wait_s: float = 1.0, require_link: bool = False) -> "Bus":
        """Open a session. A peer or client with ``connect`` endpoints that has no link
        to any router or peer after `link_wait_s` (a peer "opens" even when the router
        refuses its credentials; zenoh reports neither) is logged as a warning naming its
        user and endpoints, and stays in `link_error` (health shows it as ``no_link``);
        with `require_link` it raises BusError(reason="no_link") instead."""
        config = config or BusConfig()
        cfg = config.to_zenoh()
        try:
            session = zenoh.open(cfg)
        except Exception as exc:
            raise BusError(f"zenoh.open failed: {exc}", reason="open_failed", field="config", value=str(config)) from None
        bus = cls(session, component)
        bus.identity = _user_of(cfg)
        if _dials(cfg):
            bus.link_error = bus._wait_link(link_wait_s, _json(cfg, "connect/endpoints") or [])
            if bus.link_error and require_link:
                bus.close()
                raise BusError(bus.link_error, reason="no_link", field="connect", value=_json(cfg, "connect/endpoints"))
        return bus

    def links(self) -> tuple[int, int]:
        """(routers, peers) this session is connected to right now."""
        info = self.session.info
        return len(list(info.routers_zid())), len(list(info.peers_zid()))

    def _wait_link(self, wait_s: float, endpoints) -> str | None:
        import time
        end = time.monotonic() + wait_s
        while True:
            if any(self.links()):
                return None
            if time.monotonic() >= end:
                break
            time.sleep(0.02)
        why = (f"session {self.session.zid()} ({self.component}, user {self.identity or '-'}) reaches no router or "
               f"peer of {list(endpoints)}: refused credentials, a refused certificate or a router that is down "
               "(zenoh reports none of these to a peer)")
        log.warning("%s", why)
        self.counters.add("no_link")
        return why

    def locators(self, timeout_s: float = 2.0) -> list[str]:
        """The endpoints this session listens on, as bound (``tcp/127.0.0.1:0`` → the port
        the OS chose). Needs the session's admin space readable (`ADMINSPACE_READ` in
        ``BusConfig.extra``); [] otherwise."""
        zid = str(self.session.zid())
        for r in self.session.get(f"@/{zid}/**", timeout=timeout_s):
            if r.ok is not None and str(r.ok.key_expr).rsplit("/", 1)[-1] in ("router", "peer", "client"):
                try:
                    return list(json.loads(r.ok.payload.to_bytes()).get("locators", []))
                except ValueError:
                    return []
        return []

    def publisher(self, mission_id: str, kind: str, source: str, first_seq: int = 1) -> EventPublisher:
        """The one publisher of this session for ``imrisk/<mission>/<kind>/<source>``.

        Asking again for the same key returns the same publisher, so its seq keeps
        counting: two publishers of one stream would both start at ``first_seq`` and
        the second one's events would be dropped as duplicates. ``first_seq`` applies
        when the stream's publisher is first declared.
        """
        key = event_key(mission_id, kind, source)
        p = self._publishers.get(key)
        if p is None:
            p = self._publishers[key] = EventPublisher(self, mission_id, kind, source, first_seq)
            self._closeables.append(p)
        return p

    def cache_bytes(self) -> int:
        """The bytes its publishers' caches hold now (at most ``cache_budget``)."""
        return sum(p.cache.bytes for p in list(self._publishers.values()))

    def _trim_caches(self) -> None:
        """Keep all publishers' caches within ``cache_budget``: the largest gives way first."""
        caches = [p.cache for p in list(self._publishers.values())]
        total = sum(c.bytes for c in caches)
        while total > self.cache_budget:
            freed = max(caches, key=lambda c: c.bytes).drop_oldest()
            if not freed:
                break
            total -= freed

    def subscribe(self, key_expr: str, handler: Callable[[Event, str], None] | None = None, **kw) -> EventSubscriber:
        s = EventSubscriber(self, key_expr, handler, **kw)
        self._closeables.append(s)
        return s

    def declare(self, thing):
        """Track any zenoh entity (queryable, token, ...) so close() undeclares it."""
        self._closeables.append(thing)
        return thing

    def answer(self, key_expr: str, respond: Callable[[bytes], bytes], what: str) -> None:
        """Serve queries on ``key_expr``: the reply is ``respond(the query's payload)`` on the
        query's key; an `ImriskError` is an error reply naming its field (`answer_query`)."""
        def on_query(query) -> None:
            def reply(q) -> None:
                q.reply(str(q.key_expr), respond(q.payload.to_bytes() if q.payload is not None else b""))
            answer_query(query, reply, what)
        self.declare(self.session.declare_queryable(key_expr, on_query))

    def ask(self, key: str, payload: bytes = b"", timeout_s: float = 5.0) -> list[bytes]:
        """The reply payloads of every queryable matching ``key`` (within ``timeout_s``).
        An error reply is a BusError(reason="error_reply") carrying the responder's message."""
        out = []
        for reply in self.session.get(key, payload=payload or None, consolidation=zenoh.ConsolidationMode.NONE,
                                      timeout=timeout_s):
            if reply.ok is None:
                raise BusError(reply.err.payload.to_string(), reason="error_reply", field=key)
            out.append(reply.ok.payload.to_bytes())
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for c in reversed(self._closeables):
            try:
                (c.close if hasattr(c, "close") else c.undeclare)()
            except Exception:
                pass
        try:
            self.session.close()
        except Exception:
            pass

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
