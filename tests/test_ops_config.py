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
        assert sup.check() == ["predictor"]
        assert pred.proc.pid != old and pred.restarts == 1
        time.sleep(0.5)
        assert all(s["alive"] for s in sup.status().values())
    finally:
        sup.stop()
    assert not any(s["alive"] for s in sup.status().values())
