"""The locked-down bus: a real TLS router process (`imrisk router`) with mTLS, user/password
authentication and default-deny access control, on loopback.

What eclipse-zenoh 1.10.2's Python wheel does, asserted exactly:
- a client that cannot authenticate (no CA, no client certificate, no or wrong password)
  gets no session at all: `zenoh.open` in client mode raises, so `Bus.open` raises BusError;
- a forbidden put is dropped at the router: the publisher sees no error, a subscriber
  behind the router never receives it;
- a forbidden subscription is not registered: nothing is forwarded to it.
"""

from __future__ import annotations

from imrisk.schemas.testing import wait_until
import os
import re
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import zenoh

from imrisk.ops.security import ROLES, ROUTED, client_config, render_secure
from imrisk.schemas import BusError
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.testing import example_events, free_port

pytestmark = pytest.mark.integration  # real zenoh sessions or processes

M = "m-sec"
SETTLE_S = 0.8
ROUTER_WITH_ACL_LOG = "import sys, zenoh; zenoh.try_init_log_from_env(); from imrisk.ops.cli import main; sys.exit(main(sys.argv[1:]))"  # declarations propagate client -> router -> client


def _wait(pred, timeout=10.0):
    return wait_until(pred, timeout)


@pytest.fixture(scope="module")
def certs(make_pki):
    return make_pki("router", "perception sim predictor recorder vessel mission")


@pytest.fixture(scope="module")
def deployment(certs, tmp_path_factory):
    """A secured one-machine deployment rendered by ops/security.py, its router running."""
    out = tmp_path_factory.mktemp("deploy")
    port = free_port()
    files = render_secure(out, certs, "one-machine", ports={"router": port})
    import json
    passwords = json.loads(files["passwords.json"].read_text())
    ep = f"tls/127.0.0.1:{port}"
    log = out / "router.log"
    # `imrisk router` itself, with zenoh's ACL decisions logged (zenoh-python logs only when told to)
    env = dict(os.environ, RUST_LOG="zenoh::net::routing::interceptor::access_control=trace", NO_COLOR="1")
    with open(log, "w") as out_f:  # zenoh's logger writes to stdout, like the router's banner
        router = subprocess.Popen([sys.executable, "-c", ROUTER_WITH_ACL_LOG, "router", "--zenoh-config",
                                   str(files["router"]), "--listen", ep], stdout=out_f, stderr=subprocess.STDOUT, env=env)
    try:
        assert _wait(lambda: "listening on " + ep in log.read_text() or router.poll() is not None, 30)
        assert router.poll() is None, log.read_text()
        yield {"ep": ep, "certs": certs, "pw": passwords, "files": files, "log": log}
    finally:
        router.terminate()
        assert router.wait(timeout=15) == 0


def _acl_decisions(log: Path) -> list[tuple[str, str, str]]:
    """(session zid, "authorized"/"unauthorized", key) for every put the router received.

    zenoh's ACL logs one such trace line per message it checks against its cache.
    """
    pat = re.compile(r"Using cached result: ([0-9a-f]+) is (authorized|unauthorized) to Put \(ingress\) on (\S+)")
    return [m.groups() for m in pat.finditer(log.read_text())]


def _as(d, user, *, password=None, cert=None):
    cert = user if cert is None else cert
    return Bus.open(client_config([d["ep"]], user=user, password=password or d["pw"][user], certs=d["certs"],
                                  cert_name=cert), component=f"t-{user}")


def test_make_certs_gives_a_router_cert_for_localhost_and_127_0_0_1(certs):
    text = subprocess.run(["openssl", "x509", "-in", str(certs / "router.pem"), "-noout", "-ext", "subjectAltName"],
                          capture_output=True, text=True, check=True).stdout
    assert "DNS:localhost" in text and "IP Address:127.0.0.1" in text
    for name in ("router", "perception", "vessel"):
        ok = subprocess.run(["openssl", "verify", "-CAfile", str(certs / "ca.pem"), str(certs / f"{name}.pem")],
                            capture_output=True, text=True)
        assert ok.returncode == 0, ok.stderr
    assert (certs / "vessel.key").stat().st_mode & 0o077 == 0


def test_the_router_config_is_tls_usrpwd_mtls_and_default_deny(deployment):
    cfg = zenoh.Config.from_file(str(deployment["files"]["router"]))
    import json
    tls = json.loads(cfg.get_json("transport/link/tls"))
    assert tls["enable_mtls"] is True and tls["listen_certificate"].endswith("router.pem")
    assert json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file")).endswith("users.txt")
    acl = json.loads(cfg.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in acl["rules"])
    assert json.loads(cfg.get_json("listen/endpoints")) == [deployment["ep"]]
    for name in ("client-vessel", "users.txt", "passwords.json"):  # they hold passwords
        assert deployment["files"][name].stat().st_mode & 0o077 == 0, name


@pytest.mark.parametrize("case", ["no_tls_trust", "no_client_cert", "no_password", "wrong_password",
                                  "unknown_user", "plain_tcp"])
def test_a_client_that_cannot_authenticate_gets_no_session(deployment, case):
    d = deployment
    ep, certs = d["ep"], d["certs"]
    cfg = {
        # no CA: the router's certificate is not trusted (rustls falls back to WebPKI roots)
        # (it has its client certificate and password)
        "no_tls_trust": BusConfig(mode="client", connect=(ep,), extra={
            "transport/link/tls/enable_mtls": True,
            "transport/link/tls/connect_certificate": str(certs / "vessel.pem"),
            "transport/link/tls/connect_private_key": str(certs / "vessel.key"),
            "transport/auth/usrpwd/user": "vessel", "transport/auth/usrpwd/password": d["pw"]["vessel"]}),
        # trusts the CA and has the password, but mTLS wants a client certificate
        "no_client_cert": client_config([ep], user="vessel", password=d["pw"]["vessel"], certs=certs, mtls=False),
        # TLS fully valid, no user/password
        "no_password": client_config([ep], certs=certs, cert_name="vessel"),
        "wrong_password": client_config([ep], user="vessel", password="guess", certs=certs, cert_name="vessel"),
        "unknown_user": client_config([ep], user="mallory", password="x", certs=certs, cert_name="vessel"),
        "plain_tcp": client_config([ep.replace("tls/", "tcp/")], user="vessel", password=d["pw"]["vessel"]),
    }[case]
    with pytest.raises(BusError) as err:
        Bus.open(cfg, component="intruder").close()
    assert err.value.reason == "open_failed" and "Unable to connect" in str(err.value)


def test_the_same_client_with_its_credentials_does_connect(deployment):
    with _as(deployment, "vessel") as bus:
        assert str(bus.session.zid())


def test_identities_without_the_right_cannot_publish_detections_or_outcomes(deployment):
    d = deployment
    seen = []
    with _as(d, "recorder") as rec, _as(d, "vessel") as ves, _as(d, "predictor") as pred, \
         _as(d, "perception") as perc, _as(d, "sim") as sim:
        zid = {name: str(b.session.zid()) for name, b in
               {"vessel": ves, "predictor": pred, "perception": perc, "sim": sim}.items()}
        rec.subscribe(f"imrisk/{M}/*/*", lambda ev, key: seen.append(key))
        pred_in = []  # the predictor's own inputs
        for kind in ("detection", "outcome"):
            pred.subscribe(f"imrisk/{M}/{kind}/*", lambda ev, key: pred_in.append(key))
        time.sleep(SETTLE_S)
        ev = example_events(M)
        # forbidden: sent first, and each publisher gets no error (zenoh does not tell it)
        ves.publisher(M, "detection", "vessel-1").put(ev["detection"])
        ves.publisher(M, "outcome", "vessel-1").put(ev["outcome"])
        pred.publisher(M, "outcome", "predictor-1").put(ev["outcome"])
        pred.publisher(M, "detection", "predictor-1").put(replace(ev["detection"], interaction_id=99))  # (its own
        # subscribers see it in-session: another interaction, or perc-1's would be a conflict there)
        perc.publisher(M, "outcome", "perception-1").put(ev["outcome"])
        sim.publisher(M, "detection", "sim-1").put(ev["detection"])
        sim.publisher(M, "prediction", "sim-1").put(ev["prediction"])
        # allowed, after them on the same router
        perc.publisher(M, "detection", "perception-1").put(ev["detection"])
        sim.publisher(M, "outcome", "sim-1").put(ev["outcome"])
        sim.publisher(M, "trajectory", "sim-1").put(ev["trajectory"])
        pred.publisher(M, "prediction", "predictor-1").put(ev["prediction"])
        assert _wait(lambda: len(seen) >= 4 and len(pred_in) >= 2), (seen, pred_in)
        time.sleep(0.5)
    # (its own puts reach its own subscribers inside its session, router or not)
    assert sorted(k for k in pred_in if not k.endswith("/predictor-1")) == [f"imrisk/{M}/detection/perception-1",
                                                                       f"imrisk/{M}/outcome/sim-1"]
    decisions = [x for x in _acl_decisions(d["log"]) if f"/{M}/" in x[2]]
    assert sorted(seen) == sorted([f"imrisk/{M}/detection/perception-1", f"imrisk/{M}/outcome/sim-1",
                                   f"imrisk/{M}/trajectory/sim-1", f"imrisk/{M}/prediction/predictor-1"])
    # the refused puts did reach the router and were dropped there
    vessel = {x for x in decisions if x[0] == zid["vessel"]}
    assert sorted(x for x in decisions if x[0] != zid["vessel"]) == sorted([
        (zid["predictor"], "unauthorized", f"imrisk/{M}/outcome/predictor-1"),
        (zid["predictor"], "unauthorized", f"imrisk/{M}/detection/predictor-1"),
        (zid["perception"], "unauthorized", f"imrisk/{M}/outcome/perception-1"),
        (zid["sim"], "unauthorized", f"imrisk/{M}/detection/sim-1"),
        (zid["sim"], "unauthorized", f"imrisk/{M}/prediction/sim-1"),
        (zid["perception"], "authorized", f"imrisk/{M}/detection/perception-1"),
        (zid["sim"], "authorized", f"imrisk/{M}/outcome/sim-1"),
        (zid["sim"], "authorized", f"imrisk/{M}/trajectory/sim-1"),
        (zid["predictor"], "authorized", f"imrisk/{M}/prediction/predictor-1"),
    ])
    # the vessel's puts are refused at the router too, or (timing-dependent) never leave its
    # session at all: the router announces no subscriber to an identity without the right,
    # and a zenoh 1.x client only sends once it knows a matching subscriber. Both seen.
    assert vessel <= {(zid["vessel"], "unauthorized", f"imrisk/{M}/detection/vessel-1"),
                      (zid["vessel"], "unauthorized", f"imrisk/{M}/outcome/vessel-1")}


def test_a_vessel_identity_reads_predictions_and_history_and_nothing_else(deployment):
    d = deployment
    narrow, wide, replies = [], [], []
    with _as(d, "recorder") as rec, _as(d, "predictor") as pred, _as(d, "perception") as perc, \
         _as(d, "vessel") as ves, _as(d, "vessel") as ves_wide:
        # the recorder serves history; the predictor serves rank
        rec.declare(rec.session.declare_queryable(f"imrisk/{M}/history/*",
                                                  lambda q: q.reply(str(q.key_expr), b"history")))
        pred.declare(pred.session.declare_queryable(f"imrisk/{M}/rank", lambda q: q.reply(str(q.key_expr), b"rank")))
        ves.subscribe(f"imrisk/{M}/prediction/*", lambda ev, key: narrow.append(key))
        ves_wide.subscribe("imrisk/**", lambda ev, key: wide.append(key))  # not allowed: registered nowhere
        time.sleep(SETTLE_S)
        ev = example_events(M)
        perc.publisher(M, "detection", "perception-1").put(ev["detection"])
        pred.publisher(M, "prediction", "predictor-1").put(ev["prediction"])
        assert _wait(lambda: len(narrow) == 1)
        hist = [r.ok.payload.to_bytes() for r in ves.session.get(f"imrisk/{M}/history/prediction", timeout=3.0) if r.ok]
        rank = [r.ok.payload.to_bytes() for r in ves.session.get(f"imrisk/{M}/rank", timeout=1.5) if r.ok]
        wide_seen = list(wide)
        # nor may a vessel publish: from another vessel session (a session delivers its own
        # puts to its own subscribers locally, without the router)
        got_by_pred = []
        pred.subscribe(f"imrisk/{M}/detection/*", lambda e, k: got_by_pred.append(k))
        time.sleep(SETTLE_S)
        ves_wide.publisher(M, "prediction", "vessel-1").put(ev["prediction"])
        ves_wide.publisher(M, "detection", "vessel-1").put(ev["detection"])
        time.sleep(0.5)
        replies = (hist, rank)
    assert narrow == [f"imrisk/{M}/prediction/predictor-1"]
    assert replies == ([b"history"], [])
    assert wide_seen == []
    assert got_by_pred == []


def test_the_predictor_may_ask_the_history_of_every_kind_it_rebuilds_from():
    """Before history answers ended (issue #18) a refused kind (the hold decisions in
    `alert`) rebuilt as empty, silently; now it stops the predictor: the table must cover it."""
    from imrisk.consumers.services.predictor_service import REBUILD_KINDS, TWIN_REBUILD_KINDS
    asked = {k.split("/")[3] for g in ROLES["predictor"] if g.flow == "ingress" and "query" in g.messages
             for k in g.key_exprs if "/history/" in k}
    assert {"plan", *REBUILD_KINDS, *TWIN_REBUILD_KINDS} <= asked


def test_roles_grant_only_their_own_kinds():
    """The ACL table itself: who may put which event kind (ingress puts)."""
    def puts(role):
        return {k.split("/")[2] for g in ROLES[role] if g.flow == "ingress" and "put" in g.messages
                for k in g.key_exprs if k.startswith("imrisk/*/")}
    assert puts("perception") == {"detection"}
    assert puts("mission") == {"detection", "plan", "alert"}  # its plan before its detections; `unacknowledged`
    assert puts("sim") == {"outcome", "trajectory", "twin"}  # the physics twin (issue #14) too
    assert puts("predictor") == {"prediction", "metrics", "alert"}
    assert puts("recorder") == {"deadletter"} and puts("vessel") == set()
    # acknowledgements (issue #18): only a recorder says what was stored; a publisher reads its own streams' acks
    ack_puts = {r for r in ROLES if any(g.flow == "ingress" and "put" in g.messages and k.startswith("imrisk/@ack/")
                                        for g in ROLES[r] for k in g.key_exprs)}
    assert ack_puts == {"recorder", "routers"}  # routers forward everything between them
    vessel = {(m, g.flow, k) for g in ROLES["vessel"] for m in g.messages for k in g.key_exprs}
    data = {x for x in vessel if x[0] in ("declare_subscriber", "put", "query", "reply") and x[1] != "egress"
            or x[0] in ("put", "reply") and x[1] == "egress"}
    # predictions, alerts and metrics live and missed (from the publishers' caches); the
    # history of predictions (replies under the query's key); health
    kinds = ("prediction", "alert", "metrics")
    assert data == ({("declare_subscriber", "ingress", f"imrisk/*/{k}/*") for k in kinds + ()}
                    | {("put", "egress", f"imrisk/*/{k}/*") for k in kinds}
                    | {("query", "ingress", f"imrisk/@cache/*/{k}/*") for k in kinds}
                    | {("reply", "egress", f"imrisk/@cache/*/{k}/*") for k in kinds}
                    | {("query", "ingress", "imrisk/*/history/prediction"),
                       ("query", "ingress", "imrisk/*/history/prediction/**"),
                       ("reply", "egress", "imrisk/*/history/prediction"),
                       ("reply", "egress", "imrisk/*/history/prediction/**"),
                       ("declare_subscriber", "ingress", "imrisk/@health/*"), ("put", "egress", "imrisk/@health/*"),
                       ("reply", "egress", "imrisk/@history/*/*")})
    # besides, it is told where queryables are (key expressions only, egress)
    assert {x for x in vessel if x[0] == "declare_queryable"} == {("declare_queryable", "egress", k) for k in ROUTED}
    # every identity puts events only under its own sources ({me}, {me}-*)
    for role in set(ROLES) - {"routers"}:
        for g in ROLES[role]:
            if g.flow == "ingress" and "put" in g.messages:
                assert all(k.split("/")[3] in ("{me}", "{me}-$*") for k in g.key_exprs if k.startswith("imrisk/*/")), role
    # every cache a role may serve is of a kind it may put
    for role in set(ROLES) - {"routers"}:
        served = {k.split("/")[3] for g in ROLES[role] if "declare_queryable" in g.messages and g.flow == "ingress"
                  for k in g.key_exprs if k.startswith("imrisk/@cache/")}
        assert served <= puts(role), role


def test_the_real_sim_worker_command_works_under_the_sim_identity(deployment):
    """`imrisk sim-worker` with the rendered client config: the mission identity hands it a
    task, its Outcome and Trajectory reach the recorder identity — the role table fits the
    worker's real keys (queryable, liveliness token, outcome/trajectory puts) — and its
    physics twin reaches the recorder and the predictor identities."""
    from dataclasses import replace

    from imrisk.schemas import decode_one, encode

    d = deployment
    seen = []
    worker = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "sim-worker", "--zenoh-config",
                               str(d["files"]["client-sim"]), "--mode", "client", "--connect", d["ep"],
                               "--id", "sim-t1", "--max-tasks", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    try:
        assert "sim-worker sim-t1 joined" in worker.stdout.readline()
        with _as(d, "recorder") as rec, _as(d, "mission") as mission:
            rec.subscribe(f"imrisk/{M}/*/*", lambda ev, key: seen.append(key))
            assert _wait(lambda: any(str(r.ok.key_expr) == "imrisk/@sim/sim-t1"
                                     for r in mission.session.liveliness().get("imrisk/@sim/*", timeout=2.0) if r.ok))
            det = replace(example_events(M)["detection"], object_key="brass_pump_flange_v1",
                          task_key="pick_place_x20cm_rz90", config_key="panda-pybullet-v3")  # what the worker simulates
            payload = encode(det)
            # the physics twin (issue #14) under the ACL: asked by the mission, run and published by
            # the worker, stored by the recorder, folded by the predictor
            with _as(d, "predictor") as pred:
                twins = []
                pred.subscribe(f"imrisk/{M}/twin/*", lambda ev, key: twins.append(ev))
                rs = list(mission.session.get("imrisk/@sim/sim-t1/twin?k=2", payload=payload, timeout=60.0))
                assert [r.err.payload.to_bytes() for r in rs if r.err] == []
                (tw,) = [decode_one(r.ok.payload.to_bytes(), expect_kind="twin") for r in rs if r.ok]
                assert tw.n_sims == 2 and tw.status == "ok" and tw.worker == "sim-t1"
                assert _wait(lambda: len(twins) == 1 and twins[0].n_success == tw.n_success)
                assert _wait(lambda: any(k.startswith(f"imrisk/{M}/twin/sim-t1-") for k in seen))
            rs = list(mission.session.get("imrisk/@sim/sim-t1/run", payload=payload, timeout=60.0))
            assert [r.err.payload.to_bytes() for r in rs if r.err] == []
            replies = [r.ok.payload.to_bytes() for r in rs if r.ok]
            assert len(replies) == 1
            oc = decode_one(replies[0], expect_kind="outcome")
            assert oc.worker == "sim-t1" and oc.mission_id == M
            # published as this run of sim-t1 (sim-t1-<6 hex>): a restart never reuses a seq
            assert _wait(lambda: {k.rsplit("-", 1)[0] for k in seen} >= {f"imrisk/{M}/outcome/sim-t1",
                                                                         f"imrisk/{M}/trajectory/sim-t1"})
        assert worker.wait(timeout=30) == 0
    finally:
        if worker.poll() is None:
            worker.terminate()
            worker.wait(timeout=10)


def test_recovery_from_caches_works_under_the_acl_and_never_widens_it(deployment):
    """What the predictor missed comes back from the sim worker's cache; a vessel may fetch
    missed Predictions from the predictor's cache but not Detections from perception's."""
    from dataclasses import replace

    d = deployment
    ev = example_events(M)
    with _as(d, "sim") as sim, _as(d, "perception") as perc, _as(d, "predictor") as pred_bus:
        oc_pub = sim.publisher(M, "outcome", "sim-rc")
        det_pub = perc.publisher(M, "detection", "perception-rc")
        for i in range(1, 6):  # nobody subscribed yet: zenoh delivers these to no one
            oc_pub.put(replace(ev["outcome"], interaction_id=i))
            det_pub.put(replace(ev["detection"], interaction_id=i))
        pred_pub = pred_bus.publisher(M, "prediction", "predictor-rc")
        for i in range(1, 4):
            pred_pub.put(replace(ev["prediction"], interaction_id=i))
        got_oc, got_pred, got_det = [], [], []
        pred_bus.subscribe(f"imrisk/{M}/outcome/*", lambda e, k: got_oc.append(e.seq), recover=True,
                           recover_interval_s=0.3)
        with _as(d, "vessel") as ves:
            ves.subscribe(f"imrisk/{M}/prediction/*", lambda e, k: got_pred.append(e.seq), recover=True,
                          recover_interval_s=0.3)
            ves.subscribe(f"imrisk/{M}/detection/*", lambda e, k: got_det.append(e.seq), recover=True,
                          recover_interval_s=0.3)
            assert _wait(lambda: len(got_oc) >= 5 and len(got_pred) >= 3, 15)
            time.sleep(1.5)
    assert sorted(got_oc) == [1, 2, 3, 4, 5]
    assert sorted(got_pred) == [1, 2, 3]
    assert got_det == []  # no right to detections: neither live nor from the cache


def test_each_identity_publishes_only_under_its_own_sources(deployment):
    """What binds a source to an identity: the ACL lets user U put events only under the
    sources ``U`` and ``U-*`` (ops/README.md). A perception identity cannot forge another
    camera's detections, a worker cannot publish as the predictor."""
    d = deployment
    seen = []
    ev = example_events(M)
    with _as(d, "recorder") as rec, _as(d, "perception") as perc, _as(d, "sim") as sim:
        rec.subscribe(f"imrisk/{M}/*/*", lambda e, key: seen.append(key))
        time.sleep(SETTLE_S)
        perc.publisher(M, "detection", "cam-2").put(replace(ev["detection"], interaction_id=201))
        sim.publisher(M, "outcome", "predictor-x").put(replace(ev["outcome"], interaction_id=201))
        sim.publisher(M, "outcome", "perception-1").put(replace(ev["outcome"], interaction_id=202))
        perc.publisher(M, "detection", "perception-7").put(replace(ev["detection"], interaction_id=203))
        sim.publisher(M, "outcome", "sim-x").put(replace(ev["outcome"], interaction_id=203))
        assert _wait(lambda: len(seen) >= 2)
        time.sleep(0.5)
    assert sorted(seen) == [f"imrisk/{M}/detection/perception-7", f"imrisk/{M}/outcome/sim-x"]


def test_a_certificate_of_one_identity_with_another_users_password_gets_nothing(deployment):
    """A valid vessel certificate presented with the predictor's user and password: the
    session opens (TLS and usrpwd each pass) but no ACL subject matches "user predictor
    with certificate CN predictor", so the router drops everything it sends and forwards
    nothing to it."""
    d = deployment
    seen, stolen = [], []
    ev = example_events(M)
    with _as(d, "vessel") as ves, _as(d, "perception") as perc, \
         _as(d, "predictor", cert="vessel") as fake, _as(d, "predictor") as real:
        ves.subscribe(f"imrisk/{M}/prediction/*", lambda e, key: seen.append(key))
        fake.subscribe(f"imrisk/{M}/detection/*", lambda e, key: stolen.append(key))
        time.sleep(SETTLE_S)
        fake.publisher(M, "prediction", "predictor-fake").put(replace(ev["prediction"], interaction_id=301))
        perc.publisher(M, "detection", "perception-9").put(replace(ev["detection"], interaction_id=301))
        real.publisher(M, "prediction", "predictor-real").put(replace(ev["prediction"], interaction_id=301))
        assert _wait(lambda: seen)
        time.sleep(0.5)
    assert seen == [f"imrisk/{M}/prediction/predictor-real"]
    assert stolen == []


def test_history_recovery_and_metrics_flow_under_the_acl(deployment, tmp_path):
    """The guarantees recovery needs, under the locked-down router: a real Recorder (the
    recorder identity) fetches from a perception identity's cache what it missed while it
    was down, serves it as history to the predictor identity (replies on the event keys),
    and the mission identity reads the predictor's Metrics."""
    from imrisk.consumers.services.recorder import Recorder
    from imrisk.schemas.transport.history import fetch_history

    d = deployment
    ev = example_events(M)
    metrics = []
    with _as(d, "perception") as perc, _as(d, "predictor") as pred, _as(d, "mission") as mission, \
         _as(d, "recorder") as rec_bus:
        pub = perc.publisher(M, "detection", "perception-h")
        for i in range(401, 406):  # no recorder yet: only the publisher's cache holds them
            pub.put(replace(ev["detection"], interaction_id=i))
        mission.subscribe(f"imrisk/{M}/metrics/*", lambda e, key: metrics.append(e.model_key))
        with Recorder(rec_bus, tmp_path / "store", mission_id=M, recover_interval_s=0.3, flush_ms=20) as rec:
            assert _wait(lambda: rec.stats().get("stored", 0) >= 5, 15), rec.stats()
            got = fetch_history(pred, M, "detection", timeout_s=5)
            time.sleep(SETTLE_S)
            pred.publisher(M, "metrics", "predictor-h").put(ev["metrics"])
            assert _wait(lambda: metrics)
    assert sorted(e.interaction_id for e in got if e.source == "perception-h") == list(range(401, 406))
    assert metrics == [ev["metrics"].model_key]
