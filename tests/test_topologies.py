"""Topologies from ops/configs: real `imrisk router` processes on loopback, one port per
stand-in host, clients attached to different routers.

- the committed configs load in zenoh, listen on loopback only, and are exactly what
  ops/security.py renders (one source of truth);
- vessel + ROV + shore: a Detection published at the ROV router's client reaches a
  subscriber at the shore router's client, and a query from the ROV side is answered
  from the shore side — plain tcp, and again fully locked down (TLS, mTLS, usrpwd, ACL
  on all three routers, router links trusted by name);
- sim farm: a worker on a farm host's router answers a task query from the vessel, and
  its Outcome reaches the shore recorder.
"""

from __future__ import annotations

from imrisk.schemas.testing import wait_until
import json
import subprocess
import sys
import time
from contextlib import ExitStack, contextmanager

import pytest
import zenoh

from imrisk.ops.security import CONFIG_DIR, TOPOLOGIES, client_config, render_committed, render_secure
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.testing import example_events, free_port

pytestmark = pytest.mark.integration  # real zenoh sessions or processes

M = "m-topo"


def _wait(pred, timeout=15.0):
    return wait_until(pred, timeout)


@contextmanager
def routers(files: dict, names: list[str], endpoints: dict[str, str]):
    """Start `imrisk router --zenoh-config FILE --listen EP` for each name, in order."""
    procs = []
    try:
        for n in names:
            p = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "router", "--zenoh-config", str(files[n]),
                                  "--listen", endpoints[n]], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            procs.append(p)
            line = p.stdout.readline()
            assert f"listening on {endpoints[n]}" in line, (n, line, p.stderr.read() if p.poll() is not None else "")
        time.sleep(1.0)  # router-router links and link-state settle
        yield procs
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            assert p.wait(timeout=15) == 0


def _ports(topology: str) -> dict[str, int]:
    return {r.name: free_port() for r in TOPOLOGIES[topology].routers}


def test_committed_configs_are_the_rendered_ones_and_listen_on_loopback_only(tmp_path):
    fresh = render_committed(tmp_path)
    committed = sorted(p.name for p in CONFIG_DIR.glob("*.json5"))
    assert committed == sorted(p.name for p in fresh.values())
    for p in fresh.values():
        assert (CONFIG_DIR / p.name).read_text() == p.read_text(), f"re-run: python -m imrisk.ops.security committed"
        cfg = zenoh.Config.from_file(str(CONFIG_DIR / p.name))
        for ep in json.loads(cfg.get_json("listen/endpoints")):
            assert ep.startswith(("tcp/127.0.0.1:", "tls/127.0.0.1:")), (p.name, ep)
    router = zenoh.Config.from_file(str(CONFIG_DIR / "router.json5"))
    assert json.loads(router.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_vessel_rov_shore_detection_crosses_three_routers_and_a_query_is_answered(tmp_path):
    ports = _ports("vessel-rov-shore")
    ep = {n: f"tcp/127.0.0.1:{p}" for n, p in ports.items()}
    from imrisk.ops.security import render_topology
    files = render_topology("vessel-rov-shore", tmp_path, ports=ports)
    # rov and shore dial the vessel: the ROV's detections cross vessel to reach shore
    assert json.loads(zenoh.Config.from_file(str(files["rov-router"])).get_json("connect/endpoints")) == [ep["vessel-router"]]
    got = []
    with routers(files, ["vessel-router", "rov-router", "shore-router"], ep), \
         Bus.open(BusConfig(config_file=str(files["shore-client"]), mode="client"), "shore") as shore, \
         Bus.open(BusConfig(config_file=str(files["rov-client"]), mode="client"), "rov") as rov:
        shore.subscribe(f"imrisk/{M}/detection/*", lambda ev, key: got.append(ev))
        shore.declare(shore.session.declare_queryable(f"imrisk/{M}/history/*",
                                                      lambda q: q.reply(str(q.key_expr), b"from-shore")))
        pub = rov.publisher(M, "detection", "perception-rov")
        # declarations travel shore -> vessel -> rov; send until the first one lands
        assert _wait(lambda: pub.put(example_events(M)["detection"]) and len(got) > 0)
        assert got[0].KIND == "detection" and got[0].source == "perception-rov" and got[0].mission_id == M
        replies = [r.ok.payload.to_bytes() for r in rov.session.get(f"imrisk/{M}/history/detection", timeout=5.0) if r.ok]
        assert replies == [b"from-shore"]


@pytest.fixture(scope="module")
def certs(make_pki):
    return make_pki("vessel-router rov-router shore-router farm-a-router farm-b-router",
                    "perception sim recorder mission vessel")


@pytest.mark.parametrize("mtls", [True, False], ids=["mtls", "server-tls-only"])
def test_locked_down_sim_farm_across_five_routers(tmp_path, certs, mtls):
    """TLS+usrpwd+ACL on every router (clients with or without certificates): ROV perception
    -> shore recorder; vessel mission -> farm-a worker task -> Outcome at the shore recorder;
    vessel history query; a vessel Outcome is dropped."""
    ports = _ports("sim-farm")
    ep = {n: f"tls/127.0.0.1:{p}" for n, p in ports.items()}
    files = render_secure(tmp_path, certs, "sim-farm", ports=ports, mtls=mtls,
                          users=("perception", "sim", "recorder", "mission", "vessel"))
    tls = json.loads(zenoh.Config.from_file(str(files["shore-router"])).get_json("transport/link/tls"))
    assert tls["enable_mtls"] is mtls
    pw = json.loads(files["passwords.json"].read_text())

    def as_(user, router):
        return Bus.open(client_config([ep[router]], user=user, password=pw[user], certs=certs, cert_name=user, mtls=mtls), user)

    recorded, vessel_preds = [], []
    with routers(files, list(ports), ep), ExitStack() as stack:
        rec = stack.enter_context(as_("recorder", "shore-router"))
        ves = stack.enter_context(as_("vessel", "vessel-router"))
        mission = stack.enter_context(as_("mission", "vessel-router"))
        perc = stack.enter_context(as_("perception", "rov-router"))
        worker = stack.enter_context(as_("sim", "farm-a-router"))
        rec.subscribe(f"imrisk/{M}/*/*", lambda ev, key: recorded.append(key))
        rec.declare(rec.session.declare_queryable(f"imrisk/{M}/history/*", lambda q: q.reply(str(q.key_expr), b"hist")))
        ves.subscribe(f"imrisk/{M}/prediction/*", lambda ev, key: vessel_preds.append(key))
        out_pub = worker.publisher(M, "outcome", "sim-a1")

        def run(q):
            (oc,) = out_pub.put(example_events(M)["outcome"])
            q.reply(str(q.key_expr), f"done {oc.seq}".encode())
        worker.declare(worker.session.declare_queryable("imrisk/@sim/sim-a1/run", run))
        worker.declare(worker.session.liveliness().declare_token("imrisk/@sim/sim-a1"))

        det = perc.publisher(M, "detection", "perception-rov")
        assert _wait(lambda: det.put(example_events(M)["detection"]) and f"imrisk/{M}/detection/perception-rov" in recorded)
        assert _wait(lambda: any(str(r.ok.key_expr) == "imrisk/@sim/sim-a1"
                                 for r in mission.session.liveliness().get("imrisk/@sim/*", timeout=2.0) if r.ok))
        ves.publisher(M, "outcome", "vessel-x").put(example_events(M)["outcome"])  # no right: dropped
        answers = [r.ok.payload.to_bytes() for r in mission.session.get("imrisk/@sim/sim-a1/run", timeout=5.0) if r.ok]
        assert len(answers) == 1 and answers[0].startswith(b"done ")
        assert _wait(lambda: f"imrisk/{M}/outcome/sim-a1" in recorded)
        hist = [r.ok.payload.to_bytes() for r in ves.session.get(f"imrisk/{M}/history/prediction", timeout=5.0) if r.ok]
        assert hist == [b"hist"]
        # a vessel reads the history of predictions only (ops/README.md)
        assert [r for r in ves.session.get(f"imrisk/{M}/history/outcome", timeout=1.5) if r.ok] == []
        # the vessel, two routers from the recorder, still may not ask the worker anything
        assert [r for r in ves.session.get("imrisk/@sim/sim-a1/run", timeout=1.5) if r.ok] == []
        assert vessel_preds == []  # nobody published a prediction
    assert f"imrisk/{M}/outcome/vessel-x" not in recorded


@pytest.mark.parametrize("drop", [None, "routers-policy", "routers-by-cert"])
def test_without_trusting_the_other_routers_nothing_crosses(tmp_path, certs, drop):
    """Default deny applies to router links too. Dropping the `routers` policy stops
    everything; keeping only its user-name subject stops it as well, because usrpwd is
    one-way: the dialling router cannot know the listener by user name, only by its
    certificate's common name. (drop=None: the same edit-and-start path with nothing removed, as a control.)"""
    names = ["vessel-router", "rov-router", "shore-router"]
    ports = _ports("vessel-rov-shore")
    ep = {n: f"tls/127.0.0.1:{p}" for n, p in ports.items()}
    files = render_secure(tmp_path, certs, "vessel-rov-shore", ports=ports, users=("perception", "recorder"))
    pw = json.loads(files["passwords.json"].read_text())
    for n in names:
        text = files[n].read_text()
        cfg = json.loads("\n".join(line for line in text.splitlines() if not line.startswith("//")))
        acl = cfg["access_control"]
        if drop is None:
            pass
        elif drop == "routers-policy":
            acl["policies"] = [p for p in acl["policies"] if p["id"] != "routers"]
        else:
            acl["subjects"] = [s for s in acl["subjects"] if s["id"] != "routers-by-cert"]
            for p in acl["policies"]:
                p["subjects"] = [s for s in p["subjects"] if s != "routers-by-cert"]
        files[n].write_text(json.dumps(cfg))
    got = []
    with routers(files, names, ep), \
         Bus.open(client_config([ep["shore-router"]], user="recorder", password=pw["recorder"], certs=certs,
                                cert_name="recorder"), "rec") as rec, \
         Bus.open(client_config([ep["rov-router"]], user="perception", password=pw["perception"], certs=certs,
                                cert_name="perception"), "perc") as perc:
        rec.subscribe(f"imrisk/{M}/*/*", lambda ev, key: got.append(key))
        pub = perc.publisher(M, "detection", "perception-rov")
        end = time.monotonic() + 4.0
        while time.monotonic() < end and not (drop is None and got):
            pub.put(example_events(M)["detection"])
            time.sleep(0.2)
    if drop is None:
        assert got and got[0] == f"imrisk/{M}/detection/perception-rov"
    else:
        assert got == []
