"""Key expressions, built and parsed in exactly one place.

Layout (see schemas/README.md):

    imrisk/<mission>/<kind>/<source>         events (kind: detection, prediction, outcome, ...)
    imrisk/<mission>/history/<kind>          recorder's history queryable (?since=<seq>;format=json|arrow)
    imrisk/<mission>/history/<kind>/<source>/<first_seq>   its replies to a ``/**`` query
    imrisk/<mission>/history/<kind>[/<source>]/~end/<server>   the last reply: end of history
    imrisk/<mission>/rank                    predictor queryable: rank alternatives
    imrisk/@health/<component>               component health and counters
    imrisk/@cache/<mission>/<kind>/<source>  a publisher's recent payloads (?head, ?from=&to=)
    imrisk/@ack/<mission>/<kind>/<source>    a recorder's acknowledgement of a stream (what it stored)
    imrisk/@history/<mission|all>/<server>   liveliness: a history queryable serves that mission
    imrisk/@sim/<worker>                     liveliness: a simulation worker
    imrisk/@sim/<worker>/mission/<mission>   liveliness: it serves only that mission (none: any)
    imrisk/@sim/<worker>/run                 its task queryable
    imrisk/@sim/<worker>/twin                its physics-twin queryable (?k=<K>)

A mission or source id is one key chunk: 1-64 chars of ``[A-Za-z0-9._-]`` (no ``/``,
no wildcards ``*``/``$``, no ``#``/``?``, not starting with ``@``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .errors import SchemaError

ROOT = "imrisk"
EVENT_KINDS = ("detection", "prediction", "outcome", "trajectory", "metrics", "alert", "deadletter", "gap", "plan", "twin")
_CHUNK = re.compile(r"^[A-Za-z0-9._-]{1,64}$")

__all__ = [
    "parse_history_query", "HistoryQuery", "history_pattern", "history_reply_key", "deadletter_key",
    "sim_scope_token", "parse_sim_token", "SIM_TOKENS", "SIM_SCOPES", "key_matches", "kind_of_key", "mission_of_key",
    "ROOT", "EVENT_KINDS", "EventKey", "check_id", "event_key", "parse_event_key",
    "mission_events", "history_key", "rank_key", "source_pattern", "sim_token", "sim_run_key", "health_key", "CACHE_ROOT", "cache_key",
    "event_key_of_cache", "ACK_ROOT", "ack_key", "event_key_of_ack", "history_end_key", "is_history_end_key",
    "HISTORY_END", "history_token", "history_tokens", "sim_twin_key", "parse_twin_parameters", "TWIN_MAX_SIMS",
]

CACHE_ROOT = f"{ROOT}/@cache"
ACK_ROOT = f"{ROOT}/@ack"
HISTORY_END = "~end"  # never an id chunk (`~` is not in [A-Za-z0-9._-]) nor a seq


def check_id(field: str, value: object) -> str:
    """Return `value` if it is a valid id chunk, else raise SchemaError(reason="bad_key")."""
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise SchemaError("must be 1-64 chars of [A-Za-z0-9._-]", reason="bad_key", field=field, value=value)
    return value


def _check_kind(kind: str) -> str:
    if kind not in EVENT_KINDS:
        raise SchemaError(f"must be one of {', '.join(EVENT_KINDS)}", reason="bad_key", field="kind", value=kind)
    return kind


@dataclass(frozen=True, slots=True)
class EventKey:
    mission_id: str
    kind: str
    source: str

    def __str__(self) -> str:
        return f"{ROOT}/{self.mission_id}/{self.kind}/{self.source}"


def event_key(mission_id: str, kind: str, source: str) -> str:
    """`imrisk/<mission>/<kind>/<source>` after validating each chunk."""
    return str(EventKey(check_id("mission_id", mission_id), _check_kind(kind), check_id("source", source)))


def kind_of_key(key_expr: str) -> str | None:
    """The event kind of ``imrisk/<mission>/<kind>/<source>``, None for any other key."""
    parts = str(key_expr).split("/")
    return parts[2] if len(parts) == 4 and parts[0] == ROOT and parts[2] in EVENT_KINDS else None


def mission_of_key(key_expr: str) -> str:
    """The mission chunk of ``imrisk/<mission>/...`` if it is a valid id, else ``"unknown"``
    (to file a rejected payload under a mission without trusting its key)."""
    parts = str(key_expr).split("/")
    try:
        return check_id("mission_id", parts[1]) if len(parts) > 1 and parts[0] == ROOT else "unknown"
    except SchemaError:
        return "unknown"


def parse_event_key(key: str) -> EventKey:
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != ROOT:
        raise SchemaError("expected imrisk/<mission>/<kind>/<source>", reason="bad_key", field="key_expr", value=key)
    return EventKey(check_id("mission_id", parts[1]), _check_kind(parts[2]), check_id("source", parts[3]))


def mission_events(mission_id: str | None = None, kind: str | None = None) -> str:
    """Subscription key for the events of one mission (or all missions with None) and kind."""
    m = "*" if mission_id is None else check_id("mission_id", mission_id)
    k = "*" if kind is None else _check_kind(kind)
    return f"{ROOT}/{m}/{k}/*"


def history_key(mission_id: str | None, kind: str | None = None) -> str:
    m = "*" if mission_id is None else check_id("mission_id", mission_id)
    return f"{ROOT}/{m}/history/" + ("*" if kind is None else _check_kind(kind))


def history_pattern(mission_id: str | None) -> str:
    """What a history server declares: ``imrisk/<m>/history/**`` (every kind, every reply key)."""
    m = "*" if mission_id is None else check_id("mission_id", mission_id)
    return f"{ROOT}/{m}/history/**"


def history_reply_key(mission_id: str, kind: str, source: str, first_seq: int) -> str:
    """The key of one history reply: the events of one source from `first_seq` on."""
    return (f"{ROOT}/{check_id('mission_id', mission_id)}/history/{_check_kind(kind)}/"
            f"{check_id('source', source)}/{int(first_seq)}")


def history_end_key(query_key: str, server: str) -> str | None:
    """Where a history server sends its last reply (the end of history) to a query on
    `query_key`: the key up to its trailing ``/**``, then ``/~end/<server>`` (a ``*``
    mission chunk becomes ``~all``), e.g. ``imrisk/m-1/history/outcome/~end/recorder-ab12cd``.
    None for a query without a trailing ``/**``: its one reply, on the query's own key, is
    the end."""
    parts = str(query_key).split("/")
    if len(parts) < 5 or parts[-1] != "**":
        return None
    if parts[1] == "*":
        parts[1] = "~all"
    return "/".join(parts[:-1] + [HISTORY_END, check_id("server", server)])


def is_history_end_key(key: str) -> bool:
    """True for a key built by `history_end_key`."""
    parts = str(key).split("/")
    return len(parts) >= 6 and parts[-2] == HISTORY_END and parts[2] == "history"


def deadletter_key(mission_id: str, source: str) -> str:
    """Where the component `source` publishes what it rejected for `mission_id`:
    ``imrisk/<mission>/deadletter/<source>`` (mission ``unknown`` when the key had none)."""
    return event_key(mission_id, "deadletter", source)


def rank_key(mission_id: str | None) -> str:
    """The predictor's rank queryable of one mission (None: ``imrisk/*/rank``, every mission)."""
    return f"{ROOT}/{'*' if mission_id is None else check_id('mission_id', mission_id)}/rank"


def source_pattern(kind: str | None, source: str = "*", mission_id: str | None = None) -> str:
    """``imrisk/<mission|*>/<kind|*>/<source>`` where `source` may be a zenoh pattern
    chunk (``*``, ``perception-$*``): the key space of one identity's streams (ACL)."""
    if "/" in source or "**" in source or not source:
        raise SchemaError("one key chunk (may hold * or $*)", reason="bad_key", field="source", value=source)
    return mission_events(mission_id, kind)[:-1] + source


def sim_token(worker_id: str | None = None) -> str:
    """A sim worker's liveliness token ``imrisk/@sim/<worker>`` (None: the pattern for every worker)."""
    return f"{ROOT}/@sim/" + ("*" if worker_id is None else check_id("worker", worker_id))


def sim_run_key(worker_id: str | None = None) -> str:
    """Where a sim worker takes tasks: ``imrisk/@sim/<worker>/run`` (a query whose payload
    is one Detection; the reply is the Outcome and Trajectory). None: every worker."""
    return sim_token(worker_id) + "/run"


TWIN_MAX_SIMS = 1024  # a twin query asks for at most this many simulations


def sim_twin_key(worker_id: str | None = None) -> str:
    """Where a sim worker runs a Detection's physics twin: ``imrisk/@sim/<worker>/twin``
    (a query ``?k=<K>`` whose payload is one Detection; the reply is the Twin event,
    which the worker also publishes on ``imrisk/<mission>/twin/<worker>``)."""
    return sim_token(worker_id) + "/twin"


def parse_twin_parameters(parameters: str) -> int:
    """``k=<K>`` of a twin query → K, a whole number in 1 … TWIN_MAX_SIMS, else SchemaError."""
    params = dict(p.partition("=")[::2] for p in str(parameters).split(";") if p)
    raw = params.get("k")
    try:
        k = int(raw) if raw is not None and raw.isdigit() else None
    except ValueError:  # pragma: no cover - isdigit() admits only what int() reads
        k = None
    if k is None or not 1 <= k <= TWIN_MAX_SIMS:
        raise SchemaError(f"a twin query needs k=<1..{TWIN_MAX_SIMS}>", reason="out_of_range", field="k", value=raw)
    return k


def health_key(component: str | None = None) -> str:
    return f"{ROOT}/@health/" + ("*" if component is None else check_id("component", component))


def _beside(root: str, event_key_expr: str) -> str:
    """`imrisk/<m>/<k>/<s>` (or a pattern of it) → ``<root>/<m>/<k>/<s>``, a verbatim space
    beside the events (``@cache``, ``@ack``): no wildcard of the event space
    (``imrisk/*/...``) ever matches it, so the two never mix."""
    parts = str(event_key_expr).split("/")
    if len(parts) != 4 or parts[0] != ROOT:
        raise SchemaError("expected imrisk/<mission>/<kind>/<source>", reason="bad_key", field="key_expr", value=event_key_expr)
    return f"{root}/{'/'.join(parts[1:])}"


def _event_key_beside(root: str, key: str) -> str:
    """The event key that ``<root>/<m>/<k>/<s>`` stands for (validated), or SchemaError naming it."""
    parts = str(key).split("/")
    if len(parts) != 5 or f"{parts[0]}/{parts[1]}" != root:
        raise SchemaError(f"expected {root}/<mission>/<kind>/<source>", reason="bad_key", field="key_expr", value=key)
    return str(parse_event_key(f"{ROOT}/{'/'.join(parts[2:])}"))


def cache_key(event_key_expr: str) -> str:
    """`imrisk/<m>/<k>/<s>` (or a pattern of it) → the publishers' cache `imrisk/@cache/<m>/<k>/<s>`."""
    return _beside(CACHE_ROOT, event_key_expr)


def event_key_of_cache(key: str) -> str:
    """The event key a cache key stands for (validated)."""
    return _event_key_beside(CACHE_ROOT, key)


def ack_key(event_key_expr: str) -> str:
    """`imrisk/<m>/<k>/<s>` (or a pattern of it, as for `cache_key`) → where recorders
    acknowledge that stream: ``imrisk/@ack/<m>/<k>/<s>``."""
    return _beside(ACK_ROOT, event_key_expr)


def event_key_of_ack(key: str) -> str:
    """The event key an ack key stands for (validated), or SchemaError naming it."""
    return _event_key_beside(ACK_ROOT, key)


def history_token(mission_id: str | None, server: str) -> str:
    """Liveliness token a history server holds: it serves `mission_id` (None: all missions)."""
    m = "all" if mission_id is None else check_id("mission_id", mission_id)
    return f"{ROOT}/@history/{m}/{check_id('server', server)}"


def history_tokens(mission_id: str | None) -> tuple[str, ...]:
    """The token patterns of servers that can answer for `mission_id` (its own, or all);
    for None (every mission) only servers of all missions."""
    if mission_id is None:
        return (f"{ROOT}/@history/all/*",)
    return (f"{ROOT}/@history/{check_id('mission_id', mission_id)}/*", f"{ROOT}/@history/all/*")


@dataclass(frozen=True, slots=True)
class HistoryQuery:
    """A parsed history selector. ``mission_id`` None: every mission (``*``)."""

    mission_id: str | None
    kind: str
    since: int
    source: str | None
    fmt: str  # "json" | "arrow"
    end: bool = False  # ``end=1``: a ``…/**`` answer ends with a reply on `history_end_key`


HISTORY_FORMATS = ("json", "arrow")


def parse_history_query(key_expr: str, params: dict[str, str]) -> HistoryQuery:
    """A history selector → `HistoryQuery`, or SchemaError naming the part at fault.

    Keys: ``imrisk/<mission>/history/<kind>`` (one reply), ``…/<kind>/**`` (one reply per
    batch on `history_reply_key`), ``…/<kind>/<source>`` and ``…/<kind>/<source>/**`` (one
    source). Parameters: ``since`` (seq, default 0), ``source`` (the same as the key's),
    ``format`` (``json``, the default, or ``arrow``), ``end`` (``1``: end a ``…/**`` answer
    with a reply on `history_end_key`; ``0``, the default, for older clients). ``<mission>``
    may be ``*``: every mission the server holds; then ``since`` must be 0 (seqs count per
    mission)."""
    parts = str(key_expr).split("/")
    if not 4 <= len(parts) <= 6 or parts[0] != ROOT or parts[2] != "history":
        raise SchemaError("expected imrisk/<mission>/history/<kind>[/<source>][/**]", reason="bad_key",
                          field="key_expr", value=key_expr)
    mission = None if parts[1] == "*" else check_id("mission_id", parts[1])
    kind = parts[3]
    if kind not in EVENT_KINDS:
        raise SchemaError(f"must be one of {', '.join(EVENT_KINDS)} (no wildcards)", reason="bad_key", field="kind", value=kind)
    tail = parts[4:]
    if tail and tail[-1] in ("**", "*"):
        tail = tail[:-1]
    if len(tail) > 1 or (tail and tail[0] in ("*", "**")):
        raise SchemaError("after the kind: a source, then optionally /**", reason="bad_key", field="key_expr",
                          value=key_expr)
    source = check_id("source", tail[0]) if tail else None
    raw = params.get("since", "0") or "0"
    try:
        since = int(raw)
        if since < 0:
            raise ValueError
    except ValueError:
        raise SchemaError("must be an integer >= 0", reason="out_of_range", field="since", value=raw) from None
    p_source = params.get("source") or None
    if p_source is not None:
        check_id("source", p_source)
        if source is not None and p_source != source:
            raise SchemaError(f"the key names source {source}", reason="out_of_range", field="source", value=p_source)
        source = p_source
    fmt = params.get("format") or "json"
    if fmt not in HISTORY_FORMATS:
        raise SchemaError(f"must be one of {', '.join(HISTORY_FORMATS)}", reason="out_of_range", field="format",
                          value=fmt)
    if mission is None and since:
        raise SchemaError("since needs one mission (seqs count per mission)", reason="out_of_range", field="since",
                          value=raw)
    end = params.get("end") or "0"
    if end not in ("0", "1"):
        raise SchemaError("must be 0 or 1", reason="out_of_range", field="end", value=end)
    return HistoryQuery(mission, kind, since, source, fmt, end == "1")


# ----------------------------------------------------------------------------- simulation workers

SIM_TOKENS = f"{ROOT}/@sim/*"  # = sim_token()
SIM_SCOPES = f"{ROOT}/@sim/*/mission/*"


def sim_scope_token(worker: str, mission_id: str) -> str:
    """The token a worker that serves only `mission_id` declares (before its `sim_token`):
    ``imrisk/@sim/<worker>/mission/<mission>``. A worker without one serves any mission."""
    return f"{sim_token(worker)}/mission/{check_id('mission_id', mission_id)}"


def parse_sim_token(key: str) -> tuple[str, str | None]:
    """A worker token → (worker id, the mission it is bound to or None)."""
    parts = str(key).split("/")
    if parts[:2] != [ROOT, "@sim"] or len(parts) not in (3, 5) or (len(parts) == 5 and parts[3] != "mission"):
        raise SchemaError("expected imrisk/@sim/<worker>[/mission/<mission>]", reason="bad_key", field="key_expr",
                          value=key)
    return check_id("worker", parts[2]), (check_id("mission_id", parts[4]) if len(parts) == 5 else None)


def key_matches(pattern: str, key: str) -> bool:
    """Does the concrete `key` match the key expression `pattern` (zenoh's rules)?

    ``*`` is exactly one chunk, ``**`` zero or more chunks; neither matches a verbatim
    chunk (one that starts with ``@``, e.g. ``@cache``), which only matches itself.
    In-memory doubles use this; on the bus zenoh decides."""
    pat, chunks = pattern.split("/"), key.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(pat):
            return j == len(chunks)
        if pat[i] == "**":
            return any(match(i + 1, k) for k in range(j, len(chunks) + 1)
                       if all(not c.startswith("@") for c in chunks[j:k]))
        if j == len(chunks):
            return False
        if pat[i] == "*":
            return not chunks[j].startswith("@") and match(i + 1, j + 1)
        return pat[i] == chunks[j] and match(i + 1, j + 1)

    return match(0, 0)
