"""`imrisk up` gives up instead of looping (issue #13): a taken port or a store that is a
file stops it before anything starts; a component that keeps failing is restarted with
exponential backoff until its start limit, then everything stops with its last error;
SIGINT works even when inherited as ignored (a process started with `&`)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys

import pytest

from imrisk.ops.supervisor import Supervisor, UpConfig, check_port_free
from imrisk.schemas.errors import BusError
from imrisk.schemas.testing import loopback_endpoint

UP_TIMEOUT_S = 30  # the bound: a wait, not a measured duration

pytestmark = pytest.mark.integration  # real processes and zenoh sessions


def _up(*argv, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "up", "--workers", "0", *argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _port(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


def test_up_with_a_busy_port_exits_2_saying_why(tmp_path):
    endpoint = loopback_endpoint()
    with socket.socket() as s:
        s.bind(("127.0.0.1", _port(endpoint)))
        s.listen()
        p = _up("--listen", endpoint, "--store", str(tmp_path / "store"))
        out, err = p.communicate(timeout=UP_TIMEOUT_S)
    assert p.returncode == 2, err
    assert "[port_in_use]" in err and endpoint in err and "Traceback" not in err
    assert not (tmp_path / "store").exists()  # nothing was started


def test_up_with_a_store_that_is_a_file_exits_2_saying_why(tmp_path):
    f = tmp_path / "store"
    f.write_text("not a directory")
    p = _up("--listen", loopback_endpoint(), "--store", str(f))
    out, err = p.communicate(timeout=UP_TIMEOUT_S)
    assert p.returncode == 2 and "[not_a_directory]" in err and str(f) in err and "Traceback" not in err, err


def test_a_component_that_keeps_failing_reaches_its_start_limit_and_up_exits_1(tmp_path):
    store = tmp_path / "store"
    (store / ".maintenance.lock").mkdir(parents=True)  # the recorder cannot take the store's lock
    cfg, endpoint = tmp_path / "up.json", loopback_endpoint()
    cfg.write_text(json.dumps({"listen": endpoint, "store": str(store), "workers": 0, "mission": "m-x",
                               "restart_backoff_s": 0.1, "start_limit_burst": 3, "start_limit_interval_s": 600}))
    p = _up("--config", str(cfg))
    out, err = p.communicate(timeout=120)
    assert p.returncode == 1, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("imrisk up: gave up: recorder exited 3 times within 600 s (start limit)"), last
    assert "cannot open the store's lock file" in last  # the recorder's own last error line
    assert err.count("[recorder] imrisk recorder: [bad_store]") == 3 and "Traceback" not in err  # one typed line each
    check_port_free(endpoint)  # the router was stopped too


def test_backoff_doubles_up_to_its_cap():
    sup = Supervisor(UpConfig(restart_backoff_s=0.5, restart_backoff_max_s=3.0, workers=0))
    assert [sup.backoff_s(n) for n in range(1, 6)] == [0.5, 1.0, 2.0, 3.0, 3.0]


def test_start_limit_counts_only_failures_inside_the_window(tmp_path):
    """Injected clock, real (short-lived) processes."""
    now = [0.0]
    sup = Supervisor(UpConfig(workers=0, restart_backoff_s=1.0, start_limit_burst=3, start_limit_interval_s=10),
                     clock=lambda: now[0], stderr=open("/dev/null", "w"))
    fail = [sys.executable, "-c", "import sys; sys.exit('boom')"]
    c = sup.components[1]
    sup.components = [c]
    c.argv = fail
    sup._spawn(c)
    for step in range(6):  # exits 20 s apart never reach 3 within 10 s
        c.proc.wait(timeout=30)
        now[0] += 20
        assert sup.check() == [] and sup.gave_up is None  # noted; restart due after its backoff
        now[0] += 1.0
        assert sup.check() == [c.name]
    assert c.restarts == 6 and c.consecutive == 1  # each run was longer than stable_s: no doubling
    for _ in range(3):  # now three quick ones
        c.proc.wait(timeout=30)
        now[0] += 0.1
        sup.check()
        now[0] += 8.0
        sup.check()
    assert sup.gave_up and sup.gave_up.startswith(f"{c.name} exited 3 times") and sup.gave_up.endswith("boom")
    sup.stop()


def test_while_the_router_is_down_the_others_wait_and_their_exits_do_not_count():
    """They cannot open a session without the router (a router restart under load takes
    seconds): counting those exits would reach the start limit for nothing."""
    endpoint = loopback_endpoint()
    now = [0.0]
    sup = Supervisor(UpConfig(workers=0, listen=endpoint, restart_backoff_s=0.1, start_limit_burst=2),
                     clock=lambda: now[0], stderr=open("/dev/null", "w"))
    router, c = sup.components[0], sup.components[1]
    sup.components = [router, c]
    router.argv = [sys.executable, "-c", "import time; time.sleep(120)"]  # running, not listening
    c.argv = [sys.executable, "-c", "import sys; sys.exit('cannot connect')"]
    sup._spawn(router)
    sup._spawn(c)
    try:
        c.proc.wait(timeout=30)
        for _ in range(5):
            now[0] += 1.0
            assert sup.check() == [] and sup.gave_up is None
        assert c.restarts == 0 and len(c.failures) == 0
        router.proc.kill()
        router.proc.wait()
        router.argv = [sys.executable, "-c", "import socket, sys, time; s = socket.socket(); "
                       f"s.bind(('127.0.0.1', {_port(endpoint)})); s.listen(); print('up', flush=True); time.sleep(120)"]
        router.proc = subprocess.Popen(router.argv, stdout=subprocess.PIPE, text=True)
        assert router.proc.stdout.readline() == "up\n"
        router.restart_at = None
        now[0] += 1.0
        assert sup.check() == [c.name]  # the router listens: restarted, and now its exits count
    finally:
        sup.stop()


@pytest.mark.parametrize("command", [["router"], ["up", "--workers", "0"]])
def test_sigint_stops_a_command_that_inherited_it_ignored(tmp_path, command):
    """Like `imrisk up &` from a script: SIGINT ignored in the parent is inherited."""
    endpoint = loopback_endpoint()
    argv = [sys.executable, "-m", "imrisk.ops.cli", *command, "--listen", endpoint]
    if command[0] == "up":
        argv += ["--store", str(tmp_path / "store")]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        first = p.stdout.readline()  # printed once it is running
        assert first.startswith(f"imrisk {command[0]}"), (first, p.stderr.read() if p.poll() is not None else "")
        p.send_signal(signal.SIGINT)
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode in (0, 130), p.stderr.read()
    check_port_free(endpoint)  # the router (its own or the supervised one) is gone


def _running_with(arg: str) -> list[int]:
    """The live processes whose command line holds `arg` (Linux /proc; zombies are gone)."""
    import os
    out = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if arg.encode() not in f.read().split(b"\0"):
                    continue
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] != "Z":
                    out.append(int(pid))
        except (FileNotFoundError, ProcessLookupError):
            continue
    return out


def test_sigint_while_up_is_still_starting_ends_its_children_too(tmp_path):
    """A Ctrl-C that comes while `imrisk up` starts its components (before its ready line)
    stops it without leaving the router, recorder or predictor running."""
    from imrisk.schemas.testing import wait_until

    endpoint = loopback_endpoint()
    p = subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "up", "--workers", "0", "--listen", endpoint,
                          "--store", str(tmp_path / "store")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def started_one():  # a component is spawned: up is inside its start
        with open(f"/proc/{p.pid}/task/{p.pid}/children") as f:
            return bool(f.read().split())
    try:
        assert wait_until(started_one, 60, poll_s=0.001)
        p.send_signal(signal.SIGINT)
        p.wait(timeout=60)
        assert wait_until(lambda: not _running_with(endpoint), 30), _running_with(endpoint)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode in (0, 130), p.stderr.read()
    check_port_free(endpoint)


def test_port_check_names_the_endpoint():
    endpoint = loopback_endpoint()
    with socket.socket() as s:
        s.bind(("127.0.0.1", _port(endpoint)))
        s.listen()
        with pytest.raises(BusError) as e:
            check_port_free(endpoint)
    assert e.value.reason == "port_in_use" and e.value.value == endpoint


def test_status_once_has_an_overall_healthy_field(endpoint):
    """Healthy while every component heard is alive and each --expect-ed one was heard;
    one that must run and is silent makes it unhealthy (exit 1)."""
    from imrisk.schemas.transport.bus import Bus, BusConfig
    from imrisk.schemas.transport.health import HealthPublisher

    def status(*extra):
        r = subprocess.run([sys.executable, "-m", "imrisk.ops.cli", "status", "--once", "--wait", "2.5",
                            "--connect", endpoint, *extra], capture_output=True, text=True, timeout=60)
        return r.returncode, json.loads(r.stdout)

    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="router") as bus:
        hp = HealthPublisher(bus, "comp-a", lambda: {"n": 1}, interval_s=0.2).start()
        try:
            code, ok = status("--expect", "comp-a")
            code_missing, missing = status("--expect", "comp-a", "--expect", "recorder")
        finally:
            hp.close()
    assert code == 0 and ok["healthy"] is True and ok["alive"] == 1 and ok["missing"] == []
    assert ok["components"]["comp-a"]["alive"] is True and ok["components"]["comp-a"]["counters"] == {"n": 1}
    assert code_missing == 1 and missing["healthy"] is False and missing["missing"] == ["recorder"]
