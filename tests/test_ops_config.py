"""Config boundaries of ops: policy files, the `up` config, mission CLI arguments, and
the supervisor restarting a killed component."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from imrisk.ops.policy import load_policies
from imrisk.ops.supervisor import Supervisor, UpConfig, load_up_config
from imrisk.schemas.errors import ConfigError

pytestmark = pytest.mark.integration  # real zenoh sessions or processes


def test_policy_file_is_loaded_per_key(tmp_path):
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"default": {"consequence_cost": 10, "proceed_below": 0.2, "abort_above": 0.5},
                             "pick_place_x20cm_rz90": {"consequence_cost": 500, "proceed_below": 0.1, "abort_above": 0.3}}))
    default, per_key = load_policies(str(f))
    assert default.consequence_cost == 10 and per_key["pick_place_x20cm_rz90"].abort_above == 0.3


@pytest.mark.parametrize("content,field", [
    (None, "--policy"),
    ("{not json", "--policy"),
    ("[1, 2]", "--policy"),
    ('{"default": {"consequence_cost": 1}}', "policy[default]"),
    ('{"x": {"consequence_cost": -5, "proceed_below": 0.2, "abort_above": 0.5}}', "policy[x].consequence_cost"),
    ('{"x": {"consequence_cost": 5, "proceed_below": 0.7, "abort_above": 0.5}}', "policy[x].proceed_below"),
])
def test_bad_policy_file_names_the_field(tmp_path, content, field):
    f = tmp_path / "p.json"
    if content is not None:
        f.write_text(content)
    with pytest.raises(ConfigError) as e:
        load_policies(str(f))
    assert e.value.field == field


@pytest.mark.parametrize("raw,field", [
    ({"workers": -1}, "workers"), ({"workers": "2"}, "workers"), ({"protocol": "batch"}, "protocol"),
    ({"mission": "a/b"}, "mission"), ({"listen": "7447"}, "listen"), ({"surprise": 1}, "config"),
])
def test_bad_up_config_names_the_field(tmp_path, raw, field):
    f = tmp_path / "up.json"
    f.write_text(json.dumps(raw))
    with pytest.raises(Exception) as e:
        load_up_config(str(f))
    assert getattr(e.value, "field", None) == field


@pytest.mark.parametrize("argv,needle", [
    (["--interactions", "0"], "interactions"), (["--workers", "-1"], "--workers"),
    (["--in-flight", "0"], "in_flight"), (["--mission-id", "a b"], "mission_id"),
    (["--candidates-file", "x.npz"], "--candidates-file"), (["--perception", "lidar"], "invalid choice"),
])
def test_mission_run_bad_arguments_exit_2_naming_the_field(tmp_path, argv, needle):
    r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "mission", "run", "--store", str(tmp_path), *argv],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr


def test_supervisor_restarts_a_killed_component(tmp_path):
    from imrisk.schemas.testing import loopback_endpoint
    sup = Supervisor(UpConfig(listen=loopback_endpoint(), store=str(tmp_path / "s"), workers=0, mission="m-sup",
                              restart_backoff_s=0.1)).start()
    try:
        pred = next(c for c in sup.components if c.name == "predictor")
        old = pred.proc.pid
        pred.proc.send_signal(signal.SIGKILL)
        pred.proc.wait()
        restarted = []
        for _ in range(200):  # the restart waits its backoff: poll, bounded
            restarted += sup.check()
            if restarted:
                break
            time.sleep(0.05)
        assert restarted == ["predictor"]
        assert pred.proc.pid != old and pred.restarts == 1
        time.sleep(0.5)
        assert all(s["alive"] for s in sup.status().values())
    finally:
        sup.stop()
    assert not any(s["alive"] for s in sup.status().values())


def _up_json(tmp_path, **kw):
    from imrisk.schemas.testing import loopback_endpoint
    cfg = {"listen": loopback_endpoint(), "store": str(tmp_path / "st"), "workers": 1, "mission": "m-cfg",
           "protocol": "live"} | kw
    path = tmp_path / "up.json"
    path.write_text(json.dumps(cfg))
    return path, cfg


def test_each_component_takes_the_up_config_and_its_flags_override_it(tmp_path):
    from imrisk.ops.cli import parse_args
    path, cfg = _up_json(tmp_path)
    a = parse_args(["recorder", "--config", str(path)])
    assert (a.store, a.mission, a.connect) == (cfg["store"], "m-cfg", [cfg["listen"]])
    a = parse_args(["recorder", "--config", str(path), "--store", "elsewhere", "--mission", "m-2"])
    assert (a.store, a.mission) == ("elsewhere", "m-2")
    a = parse_args(["predictor", "--config", str(path)])
    assert (a.mission, a.protocol, a.connect) == ("m-cfg", "live", [cfg["listen"]])
    assert parse_args(["router", "--config", str(path)]).listen == [cfg["listen"]]
    assert parse_args(["sim-worker", "--config", str(path)]).connect == [cfg["listen"]]
    assert parse_args(["recorder", "--store", "s"]).connect is None  # no config, no defaults


@pytest.mark.parametrize("content, field", [("[1]", "--config"), ('{"workers": "two"}', "workers"),
                                            ('{"listen": "tcp/127.0.0.1:1", "stor": "x"}', "config")])
def test_a_bad_up_config_given_to_a_component_exits_2_naming_the_field(tmp_path, content, field):
    path = tmp_path / "up.json"
    path.write_text(content)
    r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "recorder", "--config", str(path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr


def test_router_and_recorder_run_alone_from_the_same_up_config(tmp_path):
    path, cfg = _up_json(tmp_path)
    router = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "router", "--config", str(path)],
                              stdout=subprocess.PIPE, text=True)
    rec = None
    try:
        assert cfg["listen"] in router.stdout.readline()
        rec = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "recorder", "--config", str(path)],
                               stdout=subprocess.PIPE, text=True)
        ready = json.loads(rec.stdout.readline())
        assert ready == {"event": "ready", "store": cfg["store"], "mission": "m-cfg"}
        from imrisk.schemas.transport.bus import Bus, BusConfig
        from imrisk.schemas.testing import example_events, wait_until
        with Bus.open(BusConfig(mode="client", connect=(cfg["listen"],)), component="t") as bus:
            assert wait_until(lambda: [r for r in bus.session.liveliness().get("imrisk/@history/m-cfg/*", timeout=1)
                                       if r.ok], 10)  # the recorder is reachable through the router
            bus.publisher("m-cfg", "detection", "p").put(example_events("m-cfg")["detection"])
            time.sleep(0.5)
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(timeout=30) == 0
        assert list((tmp_path / "st" / "events" / "detection").glob("mission=m-cfg/*.parquet"))
    finally:
        for p in (rec, router):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(timeout=20)


@pytest.mark.parametrize("content,field,value,nearest", [
    ('{"defualt": {"consequence_cost": 1, "proceed_below": 0.2, "abort_above": 0.5}}', "policy", "defualt", "default"),
    ('{"default": {"consequence_cost": 1, "proceed_bellow": 0.2, "abort_above": 0.5}}', "policy[default]",
     "proceed_bellow", "proceed_below"),
    ('{"x": {"consequence_cost": 1, "proceed_below": 0.2, "abort_above": 0.5, "abort_abov": 1}}', "policy[x]",
     "abort_abov", "abort_above"),
])
def test_a_policy_typo_is_refused_naming_the_key_and_the_nearest_valid_one(tmp_path, content, field, value, nearest):
    f = tmp_path / "p.json"
    f.write_text(content)
    with pytest.raises(ConfigError) as e:
        load_policies(str(f))
    assert (e.value.reason, e.value.field, e.value.value) == ("unknown_key", field, value)
    assert f"did you mean {nearest!r}" in str(e.value)


def test_an_up_config_typo_names_the_key_and_the_nearest_valid_one(tmp_path):
    f = tmp_path / "up.json"
    f.write_text(json.dumps({"restart_backof_s": 1}))
    with pytest.raises(ConfigError) as e:
        load_up_config(str(f))
    assert (e.value.reason, e.value.value) == ("unknown_key", "restart_backof_s")
    assert "did you mean 'restart_backoff_s'" in str(e.value)
    r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "recorder", "--config", str(f)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "did you mean 'restart_backoff_s'" in r.stderr and r.stderr.count("\n") == 1
