"""Topology and locked-down zenoh configs: routers, clients, TLS, user/password, ACL.

One source of truth for every file in ``ops/configs/``: the committed files are renders
of `TOPOLOGIES` (a test checks they match), and a secured deployment is rendered with
fresh passwords by ``python -m imrisk.ops.security render OUT --certs CERTS``.

What the rendered configs guarantee (measured with eclipse-zenoh 1.10.2's Python wheel,
see tests/test_security.py):

- **TLS** (``tls/`` endpoints, rustls): a client that does not trust our CA cannot open a
  session; with ``mtls=True`` (default) a client must also present a certificate that
  our CA signed, and plain ``tcp/`` to a TLS port fails.
- **User/password** (``transport/auth/usrpwd``): the router only accepts sessions whose
  user and password are in its dictionary file; without them (or with a wrong
  password) ``zenoh.open`` in client mode raises — the client never gets a session.
- **Access control** (``access_control``, default deny, enforced by each router on the
  messages crossing it): each identity may send only what its role needs (`ROLES`). A
  forbidden put is dropped *at the router*: subscribers behind it never see it and the
  publisher gets no error (zenoh does not report ACL denials to the sender).
  Router-to-router links are trusted by name: the listening side knows the connecting
  router by its usrpwd user name, the connecting side knows the listener by its TLS
  certificate common name, so both are subjects of the ``routers`` policy.

Limits: ACL filters keys and message types, not payload contents (a perception identity
can still publish a wrong Detection, it is validated by consumers). Subjects are role
users (all sim workers may share ``sim``; give each host its own user by listing more
names in `Identity.usernames`). Certificates and passwords are files on disk; protect
them like any key (``ops/make_certs.sh`` makes a *test* PKI only).
"""

from __future__ import annotations

import argparse
import json
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from imrisk.consumers.services.predictor_service import TWIN_REBUILD_KINDS
from imrisk.schemas.errors import BusError
from imrisk.schemas.keys import (ack_key, cache_key, health_key, history_key, history_pattern, history_token, mission_events,
                                 rank_key, sim_run_key, sim_token, sim_twin_key, source_pattern)
from imrisk.schemas.transport.bus import BusConfig

__all__ = [
    "ROLES", "Grant", "Identity", "grants_for", "default_identities", "RouterSpec", "TOPOLOGIES", "acl_config", "router_config", "client_config",
    "client_dict", "write_json5", "write_dictionary", "render_topology", "render_secure", "main",
]

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
EXAMPLE_PKI = Path("/etc/imrisk/pki")  # only in the committed example

ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")


ME = "{me}"  # stands for each user name of an identity in the role templates below


def _own(me: str) -> tuple[str, str]:
    """The source chunks an identity with user name `me` may publish under: ``me`` and
    ``me-<anything>`` (its incarnations, `bus.incarnation_id`)."""
    return (me, f"{me}-$*")


def _events(*kinds: str, source: str = "*") -> tuple[str, ...]:
    return tuple(source_pattern(k, source) for k in kinds)


def _caches(*kinds: str, source: str = "*") -> tuple[str, ...]:
    """A publisher's cache of its recent payloads (transport.recovery)."""
    return tuple(cache_key(k) for k in _events(*kinds, source=source))


def _histories(*kinds: str) -> tuple[str, ...]:
    """History queries of `kinds` and their replies: ``imrisk/*/history/<kind>`` and
    ``…/<kind>/**`` (replies on ``…/<kind>/<source>/<first seq>``)."""
    return tuple(x for k in kinds for x in (history_key(None, k), history_key(None, k) + "/**"))


HEALTH = (health_key(None),)
HISTORY_TOKEN = (history_token(None, "x").rsplit("/", 2)[0] + "/*/*",)  # imrisk/@history/*/*
SIM_TOKEN = (sim_token(), sim_token() + "/mission/*")  # a worker, and the mission it is bound to


def _sim(worker: str) -> str:
    """A worker's token key for a worker id that may be a template or pattern chunk."""
    return sim_token().replace("*", worker)


# what a predictor rebuilds from: the plans first, then `TWIN_REBUILD_KINDS` (a superset of
# `REBUILD_KINDS`); its history grants follow from that list (a refused kind is a
# `history_unanswered` at start, no longer a silently empty rebuild)
PREDICTOR_REBUILD = ("plan",) + TWIN_REBUILD_KINDS
HISTORY_SERVED = (history_pattern(None),)  # imrisk/*/history/**: queries and their replies
RANK = (rank_key(None),)
ALL_EVENTS = (mission_events(None, None),)
ALL_CACHES = (cache_key(mission_events(None, None)),)
ACKS = (ack_key(mission_events(None, None)),)  # imrisk/@ack/*/*/*: the recorders' acknowledgements
ROUTED = ("imrisk/**", "imrisk/@sim/**", "imrisk/@health/**", "imrisk/@cache/**", "imrisk/@history/**", "imrisk/@ack/**")
# (`**` does not match `@` chunks)


@dataclass(frozen=True)
class Grant:
    """Allow `messages` on `key_exprs` in `flow` (as seen by the router enforcing it).

    ingress = what the identity sends into the router (its puts, its declarations, its
    queries, its replies); egress = what the router forwards to it. ``{me}`` in a key
    expression is replaced by each user name of the identity (`grants_for`).
    """

    messages: tuple[str, ...]
    flow: str
    key_exprs: tuple[str, ...]


def _publish(*keys: str) -> list[Grant]:
    # A zenoh 1.x client publisher sends only once it knows a matching subscriber exists
    # (write-side filtering), learned from the router's declare_subscriber. ACL checks that
    # declaration's own key expression by inclusion: a recorder on `imrisk/*/*/*` is only
    # announced under a grant that includes it, hence the wide egress key here. The
    # publisher learns which key expressions are subscribed, never any data.
    return [Grant(("put",), "ingress", keys), Grant(("declare_subscriber",), "egress", ROUTED)]


def _publish_own(*kinds: str) -> list[Grant]:
    """Put `kinds` only under the identity's own sources, and serve their caches: the
    queryable and its replies are pinned to its own cache keys; the queries it is
    forwarded may be wide (``imrisk/@cache/*/*/*?head`` of a recorder): a query carries no
    data, and ACL checks a forwarded query's key by inclusion in the grant."""
    own = tuple(k for src in _own(ME) for k in _events(*kinds, source=src))
    return _publish(*own) + _serve_own(own) + [Grant(("query",), "egress", ALL_CACHES)]


def _serve_own(own: tuple[str, ...]) -> list[Grant]:
    """For the identity's own streams `own`: serve their caches, and follow the recorders'
    acknowledgements of them (`transport.acks`: a put the router drops is seen)."""
    return [Grant(("declare_queryable", "reply"), "ingress", tuple(cache_key(k) for k in own))] + \
        _subscribe(*(ack_key(k) for k in own))


def _subscribe(*keys: str) -> list[Grant]:
    return [Grant(("declare_subscriber",), "ingress", keys), Grant(("put",), "egress", keys)]


def _serve(*keys: str) -> list[Grant]:
    return [Grant(("declare_queryable",), "ingress", keys), Grant(("query",), "egress", keys),
            Grant(("reply",), "ingress", keys)]


def _ask(*keys: str, replies: tuple[str, ...] = ()) -> list[Grant]:
    # as for publishers: a querier learns where queryables are from declare_queryable.
    # `replies`: reply keys other than the query's (history answers on the event keys)
    return [Grant(("query",), "ingress", keys), Grant(("reply",), "egress", keys + replies),
            Grant(("declare_queryable",), "egress", ROUTED)]


def _read(*kinds: str) -> list[Grant]:
    """Subscribe to `kinds` and fetch what was missed from the publishers' caches."""
    return _subscribe(*_events(*kinds)) + _ask(*_caches(*kinds))


def _history(*kinds: str) -> list[Grant]:
    """Ask the recorder's history of `kinds` (replies come under the query's key)."""
    return _ask(*_histories(*kinds)) + [
        Grant(("liveliness_query", "declare_liveliness_subscriber"), "ingress", HISTORY_TOKEN),
        Grant(("liveliness_token", "reply"), "egress", HISTORY_TOKEN)]


def _health() -> list[Grant]:
    return _publish(*HEALTH)


# role -> what it may do (templates: {me} = each of the identity's user names). Everything
# not granted is denied (default_permission "deny"). Every publisher serves the cache of
# what it sent, under its own sources only; every reader may ask the caches of what it may
# read: recovery never widens who sees what.
ROLES: dict[str, list[Grant]] = {
    # perception producers: Detections under their own sources, and their health
    "perception": _publish_own("detection") + _health()
                  + _subscribe(*_events("deadletter")),  # it sees its own rejections
    # a simulation / evaluation worker: its own Outcome + Trajectory (+ Twin) streams, its own task
    # queryable and liveliness token, and the physics twin it runs for a detection (issue #14)
    "sim": _publish_own("outcome", "trajectory", "twin") + _health()
           + _serve(*(_sim(w) + key()[len(sim_token()):] for w in _own(ME) for key in (sim_run_key, sim_twin_key)))
           + [Grant(("liveliness_token",), "ingress",
                    tuple(k for w in _own(ME) for k in (_sim(w), _sim(w) + "/mission/*")))],  # bound to a mission
    # the predictor: reads detections/outcomes, writes predictions/metrics/alerts, ranks,
    # rebuilds from history
    "predictor": _read("detection", "outcome", "plan", "twin") + _publish_own("prediction", "metrics", "alert") + _health()
                 + _serve(*RANK) + _history(*PREDICTOR_REBUILD),
    # the recorder: reads every event (live and from every cache), serves history (replies
    # under imrisk/<m>/history/<kind>/<source>/<first seq>), publishes what it rejects
    "recorder": _subscribe(*ALL_EVENTS) + _ask(*ALL_CACHES) + _health() + _serve(*HISTORY_SERVED)
                + _publish_own("deadletter") + [Grant(("liveliness_token",), "ingress", HISTORY_TOKEN)]
                + _publish(*ACKS),  # acknowledges what it stored, on the publishers' ack keys
    # the mission driver: publishes its plan and detections (its own sources), hands tasks to workers,
    # follows predictions and metrics, finds workers, reads history (`--resume`)
    "mission": _publish_own("detection", "plan", "alert") + _health() + _ask(sim_run_key(), sim_twin_key())
               + _read("prediction", "metrics", "outcome")
               + _subscribe(ack_key(source_pattern("outcome")))  # was each outcome a worker returned stored?
               + _history("detection", "outcome", "prediction")
               + [Grant(("liveliness_query", "declare_liveliness_subscriber"), "ingress", SIM_TOKEN),
                  Grant(("liveliness_token", "reply"), "egress", SIM_TOKEN)],
    # vessel systems and operators: predictions (live, missed, history), alerts, metrics
    # and health; nothing else
    "vessel": _read("prediction", "alert", "metrics") + _history("prediction") + _subscribe(*HEALTH),
    # router-to-router links: everything under imrisk/ both ways (each router enforces its own edge)
    "routers": [Grant(ALL_MESSAGES, "ingress", ROUTED), Grant(ALL_MESSAGES, "egress", ROUTED)],
}


def grants_for(role: str, username: str) -> list[Grant]:
    """The role's grants for one user name (``{me}`` replaced)."""
    return [Grant(g.messages, g.flow, tuple(k.replace(ME, username) for k in g.key_exprs)) for g in ROLES[role]]


@dataclass(frozen=True)
class Identity:
    """Who a role is: usrpwd user names; with mTLS each user must also present a
    certificate whose common name is that same name (`acl_config`).

    A user name is the prefix of every source it may publish under (``name`` and
    ``name-*``): give each perception host and each sim worker its own name (``sim1``,
    ``sim2``) and no name may be another's prefix followed by ``-``.
    ``sources``: more source chunks it may publish under (zenoh patterns), e.g. the
    mission driver's default ``perception-1``.
    """

    role: str
    usernames: tuple[str, ...]
    sources: tuple[str, ...] = ()


def default_identities(routers: Iterable[str] = (), users: Sequence[str] | None = None) -> list[Identity]:
    """One identity per role (user name = role), sim workers ``sim`` and ``evaluation``
    (and every ``sim<N>`` in `users`), the mission driver also as ``perception-1``."""
    users = list(users or [])
    ids = []
    for r in ROLES:
        if r == "routers":
            continue
        names = (r,) + tuple(u for u in users if r == "sim" and u.startswith("sim") and u[3:].isdigit())
        if r == "sim":
            names += ("evaluation",)
        ids.append(Identity(r, names, ("perception-1",) if r == "mission" else ()))
    return ids + [Identity("routers", tuple(routers))] if routers else ids


def acl_config(identities: Sequence[Identity], router_names: Sequence[str] = (), *, mtls: bool = True) -> dict:
    """The `access_control` section: default deny; per identity and user name its role's
    rules with ``{me}`` = that name, for the subject "that user name *and* (with
    ``mtls``) a certificate of that common name". zenoh matches a subject only when every
    attribute it lists matches, so a valid certificate of one identity with another's
    user and password matches no subject: that session is denied everything."""
    rules, subjects, policies = [], [], []
    by_role = {i.role: i for i in identities}
    if router_names:
        by_role["routers"] = Identity("routers", tuple(router_names))
    for role, ident in by_role.items():
        if role not in ROLES:
            raise BusError(f"roles are {', '.join(ROLES)}", reason="bad_config", field="role", value=role)
        if role == "routers":
            if not ident.usernames:
                continue
            ids = []
            for n, g in enumerate(ROLES[role]):
                rules.append({"id": f"routers-{n}", "messages": list(g.messages), "flows": [g.flow],
                              "permission": "allow", "key_exprs": list(g.key_exprs)})
                ids.append(f"routers-{n}")
            # the listening side knows a dialling router by its usrpwd name, the dialling
            # side knows the listener by its certificate
            subjects.append({"id": "routers", "usernames": list(ident.usernames)})
            subjects.append({"id": "routers-by-cert", "cert_common_names": list(ident.usernames)})
            policies.append({"id": "routers", "rules": ids, "subjects": ["routers", "routers-by-cert"]})
            continue
        for user in ident.usernames:
            ids = []
            grants = grants_for(role, user)
            own_puts = [k for g in ROLES[role] if "put" in g.messages and g.flow == "ingress"
                        for k in g.key_exprs if k.endswith("/" + ME)]
            extra = tuple(k[: -len(ME)] + src for src in ident.sources for k in own_puts)
            if extra:
                grants += _publish(*extra) + _serve_own(extra)
            for n, g in enumerate(grants):
                rid = f"{role}-{user}-{n}"
                rules.append({"id": rid, "messages": list(g.messages), "flows": [g.flow],
                              "permission": "allow", "key_exprs": list(g.key_exprs)})
                ids.append(rid)
            subj = {"id": f"{role}-{user}", "usernames": [user]}
            if mtls:
                subj["cert_common_names"] = [user]
            subjects.append(subj)
            policies.append({"id": f"{role}-{user}", "rules": ids, "subjects": [subj["id"]]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _base(mode: str, listen: Sequence[str], connect: Sequence[str]) -> dict:
    return {"mode": mode,
            "listen": {"endpoints": list(listen)},
            "connect": {"endpoints": list(connect)},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}}}


def _tls(certs: Path, name: str | None, mtls: bool, listen: bool) -> dict:
    tls: dict = {"root_ca_certificate": str(certs / "ca.pem"), "enable_mtls": mtls, "verify_name_on_connect": True}
    if name and listen:
        tls |= {"listen_certificate": str(certs / f"{name}.pem"), "listen_private_key": str(certs / f"{name}.key")}
    if name and (mtls or listen):  # a router dialling another router presents its certificate under mTLS
        tls |= {"connect_certificate": str(certs / f"{name}.pem"), "connect_private_key": str(certs / f"{name}.key")}
    return tls


def router_config(name: str, *, listen: Sequence[str], connect: Sequence[str] = (), certs: Path | str | None = None,
                  dictionary_file: Path | str | None = None, password: str | None = None,
                  identities: Sequence[Identity] | None = None, router_names: Sequence[str] = (),
                  mtls: bool = True) -> dict:
    """A router's zenoh config as a dict (write it with `write_json5`).

    certs: a directory from ``ops/make_certs.sh`` (``ca.pem``, ``<name>.pem/.key``);
    without it the links are plain tcp. dictionary_file: ``user:password`` lines the router
    accepts; `password` is this router's own password when it dials other routers (its
    user name is `name`). identities: enable ACL with these roles (None: no ACL).
    """
    cfg = _base("router", listen, connect)
    for ep in list(listen):
        if not ep.split("/", 1)[-1].startswith(("127.0.0.1:", "localhost:")) and certs is None:
            raise BusError("a plain-tcp config listens on loopback only", reason="bad_config", field="listen", value=ep)
    if certs is not None:
        cfg["transport"] = {"link": {"tls": _tls(Path(certs), name, mtls, listen=True)}}
    if dictionary_file is not None or password is not None:
        usrpwd: dict = {}
        if dictionary_file is not None:
            usrpwd["dictionary_file"] = str(dictionary_file)
        if password is not None:
            usrpwd |= {"user": name, "password": password}
        cfg.setdefault("transport", {})["auth"] = {"usrpwd": usrpwd}
    if identities is not None:
        cfg["access_control"] = acl_config(identities, router_names, mtls=mtls and certs is not None)
    return cfg


def client_dict(connect: Sequence[str], *, user: str | None = None, password: str | None = None,
                certs: Path | str | None = None, cert_name: str | None = None, mtls: bool = True,
                mode: str = "client") -> dict:
    """A client's zenoh config as a dict (`client_config` gives the same as a BusConfig)."""
    cfg = _base(mode, [], connect)
    if certs is not None:
        cfg["transport"] = {"link": {"tls": _tls(Path(certs), cert_name if mtls else None, mtls, listen=False)}}
    if user is not None:
        cfg.setdefault("transport", {})["auth"] = {"usrpwd": {"user": user, "password": password}}
    return cfg


def client_config(connect: Sequence[str], *, user: str | None = None, password: str | None = None,
                  certs: Path | str | None = None, cert_name: str | None = None, mtls: bool = True) -> BusConfig:
    """A client-mode BusConfig for `Bus.open` (credentials and TLS paths via ``extra``)."""
    extra: dict = {}
    if certs is not None:
        for k, v in _tls(Path(certs), cert_name if mtls else None, mtls, listen=False).items():
            extra[f"transport/link/tls/{k}"] = v
    if user is not None:
        extra["transport/auth/usrpwd/user"] = user
        extra["transport/auth/usrpwd/password"] = password
    return BusConfig(mode="client", connect=tuple(connect), extra=extra)


def write_json5(path: Path | str, cfg: Mapping, comment: str = "") -> Path:
    """Write `cfg` as JSON (valid json5) with a leading comment; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    head = "".join(f"// {line}\n" for line in comment.strip().splitlines()) if comment else ""
    path.write_text(head + json.dumps(cfg, indent=2) + "\n")
    return path


def write_dictionary(path: Path | str, users: Mapping[str, str]) -> Path:
    """The router's usrpwd dictionary: ``user:password`` per line, mode 0600."""
    path = Path(path)
    for u, p in users.items():
        if ":" in u or ":" in p or "\n" in u + p:
            raise BusError("user and password may not contain ':' or newlines", reason="bad_config", field="user", value=u)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.touch(mode=0o600)
    path.write_text("".join(f"{u}:{p}\n" for u, p in users.items()))
    path.chmod(0o600)
    return path


# ---- topologies -------------------------------------------------------------------------

@dataclass(frozen=True)
class RouterSpec:
    """A router standing in for one host: its port on loopback and the routers it dials."""

    name: str
    port: int
    dials: tuple[str, ...] = ()
    clients: tuple[str, ...] = ()  # client config files rendered for this router (their names)


@dataclass(frozen=True)
class Topology:
    name: str
    doc: str
    routers: tuple[RouterSpec, ...]


TOPOLOGIES: dict[str, Topology] = {t.name: t for t in (
    Topology("one-machine", "one router on tcp/127.0.0.1:7447; every component is its client",
             (RouterSpec("router", 7447, (), ("client",)),)),
    Topology("vessel-rov-shore", "a router on the vessel, the ROV and shore; ROV and shore dial the vessel",
             (RouterSpec("vessel-router", 7447, (), ("vessel-client",)),
              RouterSpec("rov-router", 7448, ("vessel-router",), ("rov-client",)),
              RouterSpec("shore-router", 7449, ("vessel-router",), ("shore-client",)))),
    Topology("sim-farm", "vessel-rov-shore plus one router per farm host (dialling shore); workers are clients "
             "of their host's router",
             (RouterSpec("vessel-router", 7447, (), ("vessel-client",)),
              RouterSpec("rov-router", 7448, ("vessel-router",), ("rov-client",)),
              RouterSpec("shore-router", 7449, ("vessel-router",), ("shore-client",)),
              RouterSpec("farm-a-router", 7450, ("shore-router",), ("farm-a-worker",)),
              RouterSpec("farm-b-router", 7451, ("shore-router",), ("farm-b-worker",)))),
)}


def render_topology(topology: str, out: Path | str, *, ports: Mapping[str, int] | None = None, host: str = "127.0.0.1",
                    scheme: str = "tcp", security: Mapping | None = None) -> dict[str, Path]:
    """Write one json5 per router and per client of `topology` into `out`; returns name -> path.

    ports: override router ports (tests use free ports). security: None for plain tcp, or
    ``{"certs": DIR, "dictionary": FILE, "passwords": {user: pw}, "mtls": bool, "client_users":
    {client_file_name: (user, cert_name)}}`` for TLS + usrpwd + ACL on every router.
    """
    topo = TOPOLOGIES[topology]
    out = Path(out)
    port = {r.name: (ports or {}).get(r.name, r.port) for r in topo.routers}
    ep = {name: f"{scheme}/{host}:{p}" for name, p in port.items()}
    names = [r.name for r in topo.routers]
    files: dict[str, Path] = {}
    sec = security or {}
    for r in topo.routers:
        cfg = router_config(
            r.name, listen=[ep[r.name]], connect=[ep[d] for d in r.dials],
            certs=sec.get("certs"), dictionary_file=sec.get("dictionary"),
            password=(sec.get("passwords") or {}).get(r.name) if sec else None,
            identities=default_identities(users=list(sec.get("client_users") or ())) if sec else None,
            router_names=names if sec else (), mtls=sec.get("mtls", True))
        dials = f", dials {', '.join(r.dials)}" if r.dials else ""
        files[r.name] = write_json5(out / f"{r.name}.json5", cfg, f"zenoh router {r.name!r} on {ep[r.name]}{dials}.\n"
                                    f"Start: imrisk router --zenoh-config {r.name}.json5 --listen {ep[r.name]}")
        for c in r.clients:
            if sec:
                for user, cert in (sec.get("client_users") or {}).items():
                    cfg = client_dict([ep[r.name]], user=user, password=sec["passwords"][user], certs=sec["certs"],
                                      cert_name=cert, mtls=sec.get("mtls", True))
                    files[f"{c}-{user}"] = write_json5(out / f"{c}-{user}.json5", cfg,
                                                       f"identity {user!r}, a client of {r.name}")
            else:
                files[c] = write_json5(out / f"{c}.json5", client_dict([ep[r.name]]),
                                       f"a client of {r.name} (any component: --zenoh-config {c}.json5 --mode client --connect {ep[r.name]})")
    return files


def render_secure(out: Path | str, certs: Path | str, topology: str = "one-machine", *,
                  ports: Mapping[str, int] | None = None, mtls: bool = True,
                  users: Sequence[str] = ("perception", "sim", "predictor", "recorder", "mission", "vessel")) -> dict[str, Path]:
    """A whole locked-down deployment: fresh passwords, dictionary, router and client configs.

    Every user name in `users` must have a certificate ``<user>.pem`` in `certs` when mTLS
    is on. Writes ``passwords.json`` (0600) for the operator, ``users.txt`` (the dictionary).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    routers = [r.name for r in TOPOLOGIES[topology].routers]
    passwords = {u: secrets.token_urlsafe(18) for u in (*users, *routers)}
    dictionary = write_dictionary(out / "users.txt", passwords)
    pw = out / "passwords.json"
    pw.touch(mode=0o600)
    pw.write_text(json.dumps(passwords, indent=2))
    pw.chmod(0o600)
    sec = {"certs": Path(certs).resolve(), "dictionary": dictionary.resolve(), "passwords": passwords, "mtls": mtls,
           "client_users": {u: u for u in users}}
    files = render_topology(topology, out, ports=ports, scheme="tls", security=sec)
    for f in files.values():  # they hold passwords (clients, dialling routers)
        f.chmod(0o600)
    return files | {"users.txt": dictionary, "passwords.json": pw}


def render_committed(out: Path | str = CONFIG_DIR) -> dict[str, Path]:
    """The plain-tcp topology configs committed in ops/configs (loopback stand-ins for hosts)."""
    files = render_topology("one-machine", out) | render_topology("sim-farm", out)  # sim-farm ⊃ vessel-rov-shore
    # for review: what a locked-down router looks like (render_secure makes the real ones)
    example = router_config("router", listen=["tls/127.0.0.1:7447"], certs=EXAMPLE_PKI,
                            dictionary_file=EXAMPLE_PKI.parent / "users.txt", identities=default_identities())
    files["secure-router.example"] = write_json5(
        Path(out) / "secure-router.example.json5", example,
        "EXAMPLE (for review) of a locked-down router: TLS with mTLS, user/password, default-deny ACL.\n"
        "Real ones: python -m imrisk.ops.security render DIR --certs PKI (fresh passwords, your paths).")
    return files


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m imrisk.ops.security",
                                description="render imrisk's zenoh topology and locked-down configs")
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("committed", help="re-render the plain-tcp configs in ops/configs")
    c.add_argument("--out", default=str(CONFIG_DIR))
    s = sub.add_parser("render", help="TLS + user/password + ACL configs with fresh passwords")
    s.add_argument("out")
    s.add_argument("--certs", required=True, help="a directory made by ops/make_certs.sh")
    s.add_argument("--topology", choices=list(TOPOLOGIES), default="one-machine")
    s.add_argument("--no-mtls", action="store_true", help="clients need no certificate (routers still do)")
    a = p.parse_args(argv)
    if a.cmd == "committed":
        files = render_committed(a.out)
    else:
        files = render_secure(a.out, a.certs, a.topology, mtls=not a.no_mtls)
    for name, path in files.items():
        print(f"{name}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
