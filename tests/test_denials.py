"""Denials that break a guarantee are said out loud (issue #18, item 3's last bullet),
against the real locked-down router (`imrisk router`, TLS + mTLS + user/password + ACL,
certificates from ops/make_certs.sh).

zenoh tells neither side of an ACL denial, and a peer refused by the router still
"opens". What imrisk can see, and now reports:

- a session that dials a router and has no link after opening: `Bus.link_error` and the
  health ``errors`` (``no_link: …`` with its user), or BusError(reason="no_link");
- a stream whose events arrive live while its publisher's cache never answers the
  recorder's queries (the ACL refuses the query or the reply): a ``cache_unanswered``
  Alert naming the cache key and the source, where the same run with the full role
  table raises none;
- a refused history (no end of history: ``history_unanswered``), a put the router drops
  while a subscriber matches (no ack: ``unacknowledged``), and (on plain TCP) an outcome
  a worker returned but no recorder stored, which the driver runs again.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace

import pytest

from imrisk.ops import security
from imrisk.ops.security import client_config, render_secure
from imrisk.schemas import BusError
from imrisk.schemas.testing import example_events, free_port, wait_until
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.transport.health import HealthPublisher

pytestmark = pytest.mark.integration

M = "m-den"


@pytest.fixture(scope="module")
def certs(make_pki):
    return make_pki("router", "perception predictor recorder vessel mission")


def _router(certs, out, roles_patch=None):
    """Render a one-machine deployment (optionally with a role's grants replaced) and
    start its router; → (process, endpoint, passwords)."""
    port = free_port()
    saved = dict(security.ROLES)
    try:
        if roles_patch:
            security.ROLES.update(roles_patch)
        files = render_secure(out, certs, "one-machine", ports={"router": port})
    finally:
        security.ROLES.clear()
        security.ROLES.update(saved)
    ep = f"tls/127.0.0.1:{port}"
    log = out / "router.log"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "router", "--zenoh-config",
                                 str(files["router"]), "--listen", ep], stdout=f, stderr=subprocess.STDOUT)
    assert wait_until(lambda: "listening on " + ep in log.read_text() or proc.poll() is not None, 30)
    assert proc.poll() is None, log.read_text()
    return proc, ep, json.loads(files["passwords.json"].read_text())


def _stop(proc):
    proc.terminate()
    assert proc.wait(timeout=15) == 0


def _as(ep, certs, pw, user, **kw):
    return Bus.open(client_config([ep], user=user, password=pw[user], certs=certs, cert_name=user),
                    component=f"t-{user}", **kw)


def test_a_peer_refused_by_the_router_opens_with_no_link_and_its_health_says_who(certs, tmp_path):
    proc, ep, pw = _router(certs, tmp_path / "d")
    try:
        good = client_config([ep], user="vessel", password=pw["vessel"], certs=certs, cert_name="vessel")
        bad = replace(good, mode="peer", extra={**good.extra, "transport/auth/usrpwd/password": "guess"})
        with Bus.open(replace(good, mode="peer"), component="t-ok") as ok:
            assert ok.link_error is None and ok.links()[0] == 1
            assert HealthPublisher(ok, "t-ok", dict).snapshot()["errors"] == []
        with Bus.open(bad, component="t-refused", link_wait_s=3.0) as refused:  # a peer "opens"...
            assert refused.links() == (0, 0)
            assert "user vessel" in refused.link_error and ep in refused.link_error
            errors = HealthPublisher(refused, "t-refused", dict).snapshot()["errors"]
            assert len(errors) == 1 and errors[0].startswith("no_link:") and "user vessel" in errors[0]
        with pytest.raises(BusError) as err:
            Bus.open(bad, component="t-refused", require_link=True)
        assert err.value.reason == "no_link" and "user vessel" in str(err.value)
    finally:
        _stop(proc)


def _recorder_alerts(certs, out, roles_patch=None):
    """A perception identity publishes detections live; a real Recorder (recorder identity)
    stores them and repairs from caches. → (stored, the recorder's alerts, its stats)."""
    from imrisk.consumers.services.recorder import Recorder

    proc, ep, pw = _router(certs, out, roles_patch)
    det = example_events(M)["detection"]
    try:
        with _as(ep, certs, pw, "perception") as perc, _as(ep, certs, pw, "recorder") as rec_bus:
            with Recorder(rec_bus, out / "store", mission_id=M, recover_interval_s=0.3, flush_ms=20) as rec:
                time.sleep(1.0)  # the recorder's subscription reaches the perception client
                pub = perc.publisher(M, "detection", "perception-1")
                for i in range(1, 1000):
                    pub.put(replace(det, interaction_id=i))
                    time.sleep(0.1)
                    if i >= 40 and rec.stats().get("stored", 0) >= 20:
                        break
                stats = rec.stats()
                alerts = list(rec.intake.alerts)
    finally:
        _stop(proc)
    return stats.get("stored", 0), alerts, stats


def test_a_recorder_whose_cache_queries_are_refused_raises_cache_unanswered(certs, tmp_path):
    # the perception role without the grants of its cache (serve it, be asked): the old table's gap
    no_cache = [g for g in security.ROLES["perception"] if not all("@cache" in k for k in g.key_exprs)]
    assert len(no_cache) < len(security.ROLES["perception"])
    stored, alerts, stats = _recorder_alerts(certs, tmp_path / "refused", {"perception": no_cache})
    assert stored >= 20  # the live path works: only the repair path is refused
    found = [a for a in alerts if a.alert_kind == "cache_unanswered"]
    assert len(found) == 1, [a.message for a in alerts]
    assert f"imrisk/@cache/{M}/detection/perception-1" in found[0].message
    assert "source perception-1" in found[0].message and found[0].mission_id == M
    assert stats["recovery.unanswered"] == 1
    # the same run under the full role table: the cache answers, nothing is raised
    stored, alerts, stats = _recorder_alerts(certs, tmp_path / "full")
    assert stored >= 20 and [a for a in alerts if a.alert_kind == "cache_unanswered"] == []
    assert stats.get("recovery.unanswered", 0) == 0


def _without_history(role: str) -> list:
    """The role's grants minus every history grant (asking, replies, server tokens)."""
    return [g for g in security.ROLES[role] if not any("history" in k for k in g.key_exprs)]


def test_a_refused_history_is_an_error_and_an_alert_never_an_empty_history(certs, tmp_path):
    """A history the ACL refuses does not end: `fetch_history` raises ``history_unanswered``
    naming the key, and a predictor rebuilding from it publishes a ``history_unanswered``
    Alert and does not start. An allowed history with nothing stored is "empty, ended"."""
    from imrisk.consumers.services.predictor_service import PredictorService
    from imrisk.consumers.services.recorder import Recorder
    from imrisk.schemas.errors import StoreError
    from imrisk.schemas.transport.history import fetch_history

    proc, ep, pw = _router(certs, tmp_path / "d", {"predictor": _without_history("predictor")})
    det = example_events(M)["detection"]
    try:
        with _as(ep, certs, pw, "recorder") as rec_bus, _as(ep, certs, pw, "perception") as perc, \
                _as(ep, certs, pw, "mission") as miss, _as(ep, certs, pw, "predictor") as pred, \
                _as(ep, certs, pw, "vessel") as vessel:
            with Recorder(rec_bus, tmp_path / "store", mission_id=M, flush_ms=20):
                time.sleep(1.0)
                pub = perc.publisher(M, "detection", "perception-1")
                for i in range(1, 6):
                    pub.put(replace(det, interaction_id=i))
                # allowed: the mission identity reads detections (5) and outcomes (none stored: empty, ended)
                assert wait_until(lambda: len(fetch_history(miss, M, "detection", timeout_s=5)) == 5, 20)
                assert fetch_history(miss, M, "outcome", timeout_s=5) == []
                # refused by the ACL (the vessel may ask only for predictions): an error naming the key
                with pytest.raises(StoreError) as err:
                    fetch_history(vessel, M, "detection", timeout_s=3)
                assert err.value.reason == "history_unanswered"
                assert err.value.value == f"imrisk/{M}/history/detection/**" and "not an empty history" in str(err.value)
                assert vessel.counters["history_unanswered"] == 1
                # a predictor whose role lost its history grants: an Alert (the vessel reads alerts), no start
                alerts = []
                # (recover: a fresh publisher's first put may beat the subscription; its cache repairs it)
                vessel.subscribe(f"imrisk/{M}/alert/*", lambda ev, key: alerts.append(ev), recover=True)
                time.sleep(1.0)
                svc = PredictorService(pred, mission_id=M, history=lambda kind: fetch_history(pred, M, kind, timeout_s=3))
                with pytest.raises(StoreError) as err:
                    svc.start()
                assert err.value.reason == "history_unanswered" and err.value.value == f"imrisk/{M}/history/plan/**"
                assert wait_until(lambda: alerts, 20)
                (a,) = alerts
                assert a.alert_kind == "history_unanswered" and f"imrisk/{M}/history/plan/**" in a.message
                assert svc.counters()["history_unanswered"] == 1
    finally:
        _stop(proc)


def _acknowledged(certs, out, roles_patch=None, n=5, source="perception-1"):
    """A perception identity puts `n` detections watched against the recorders' acks
    (deadline 3 s) while a real Recorder (recorder identity) subscribes to them.
    → (the watch's alerts, its status, pending seqs, stored by the recorder, the publisher
    matched a subscriber)."""
    from imrisk.consumers.services.recorder import Recorder
    from imrisk.schemas.transport.acks import AckWatch

    proc, ep, pw = _router(certs, out, roles_patch)
    det = example_events(M)["detection"]
    try:
        with _as(ep, certs, pw, "perception") as perc, _as(ep, certs, pw, "recorder") as rec_bus:
            with Recorder(rec_bus, out / "store", mission_id=M, flush_ms=20) as rec:
                alerts = []
                watch = AckWatch(perc, deadline_s=3.0, on_alert=alerts.append, check_s=0.2)
                pub = watch.watch(perc.publisher(M, "detection", source))
                matched = wait_until(lambda: pub._pub.matching_status.matching, 20)  # zenoh: "someone listens"
                time.sleep(0.5)  # the perception's ack subscription reaches the router
                for i in range(1, n + 1):
                    pub.put(replace(det, interaction_id=i))
                assert wait_until(lambda: alerts or watch.pending() == 0, 60)
                status, pending = watch.status(), watch.pending()
                stored = rec.stats().get("stored", 0)
                watch.close()
    finally:
        _stop(proc)
    return alerts, status, pending, stored, matched


def test_a_put_the_router_drops_while_a_subscriber_matches_is_unacknowledged(certs, tmp_path):
    """zenoh's publisher sees a matching subscriber (the recorder) and the router drops the
    put (the ACL lost the perception's detection grants: its puts and its cache; the
    acks of its stream it may still read): without acks nothing says so. With them the
    publisher raises ``unacknowledged`` naming the key and the seqs."""
    key = f"imrisk/{M}/detection/perception-1"
    no_put = [g for g in security.ROLES["perception"]
              if not (g.flow == "ingress" and ("put" in g.messages or "reply" in g.messages)
                      and any("/detection/" in k for k in g.key_exprs))]
    assert len(no_put) == len(security.ROLES["perception"]) - 2
    alerts, status, pending, stored, matched = _acknowledged(certs, tmp_path / "refused", {"perception": no_put})
    assert matched and stored == 0 and pending == 5
    (a,) = alerts
    assert a.alert_kind == "unacknowledged" and a.mission_id == M and a.value == 1.0
    assert a.message.startswith(f"{key}: seqs 1..5 ") and "not acknowledged" in a.message
    assert list(status) == [key] and status[key].startswith("seqs 1..5 unacknowledged")
    # the full role table: a source that is not the identity's own is dropped the same way
    alerts, status, pending, stored, matched = _acknowledged(certs, tmp_path / "foreign", source="cam-2")
    assert matched and stored == 0 and [a.alert_kind for a in alerts] == ["unacknowledged"]
    assert alerts[0].message.startswith(f"imrisk/{M}/detection/cam-2: seqs 1..5 ")
    # ... and its own source: every put acknowledged, nothing raised
    alerts, status, pending, stored, matched = _acknowledged(certs, tmp_path / "full")
    assert matched and stored == 5 and pending == 0 and alerts == [] and status == {}


def test_an_outcome_no_recorder_acknowledged_is_run_again(tmp_path, endpoint):
    """A worker returns an Outcome to the driver but its own put never reaches the recorder
    (it died before the recorder could fetch it from its cache; here: it never publishes
    interaction 2's first outcome). The driver expects an ack of every outcome it was
    given, and at the end runs that task again: every interaction's outcome is stored."""
    import zenoh

    from imrisk.consumers.services.recorder import Recorder
    from imrisk.producers.mission import MissionDriver, MissionPlan
    from imrisk.schemas import decode_one, encode
    from imrisk.schemas.keys import sim_run_key, sim_token
    from imrisk.schemas.transport.history import fetch_history

    m = "m-lost"
    asked = []
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="mission") as bus, \
            Bus.open(BusConfig(connect=(endpoint,)), component="w1") as wbus:
        def run_task(query):
            det = decode_one(query.payload.to_bytes(), expect_kind="detection")
            asked.append(det.interaction_id)
            oc = replace(example_events(m, det.interaction_id)["outcome"], mission_id=m)
            if det.interaction_id == 2 and asked.count(2) == 1:  # returned, never published
                oc = replace(oc, source="w1-a1b2c3", seq=99)
            else:
                (oc,) = wbus.publisher(m, "outcome", "w1-a1b2c3").put(oc)
            query.reply(query.key_expr, encode(oc))
        wbus.declare(wbus.session.declare_queryable(sim_run_key("w1"), run_task))
        wbus.declare(wbus.session.liveliness().declare_token(sim_token("w1")))
        with Recorder(bus, tmp_path / "s", mission_id=m, flush_ms=20):
            driver = MissionDriver(bus, MissionPlan(m, interactions=4, in_flight=1), progress=False, ack_deadline_s=3.0)
            driver.wait_for_workers(1)
            summary = driver.run()
            stored = fetch_history(bus, m, "outcome", timeout_s=5)
    assert asked == [1, 2, 3, 4, 2]  # interaction 2 ran again, once
    assert summary["outcomes_rerun_unstored"] == 1 and summary["unacknowledged"] == {}
    assert sorted(o.interaction_id for o in stored) == [1, 2, 3, 4]
