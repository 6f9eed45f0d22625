"""Exactly once under faults: the predictor process is SIGKILLed at random points and
restarted; every prediction it ever published equals an uninterrupted run's, bit for bit,
and the final model has learned each outcome exactly once."""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import threading
import time

import pytest

from imrisk.consumers.core.predictor import PredictorCore
from imrisk.consumers.services.recorder import Recorder
from imrisk.schemas.testing import wait_until
from imrisk.schemas.transport.bus import Bus, BusConfig

from test_predictor_core import mission

pytestmark = pytest.mark.integration  # real zenoh sessions or processes

N = 300


def _start_predictor(endpoint):
    return subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "predictor", "--mission", "m-1",
                             "--connect", endpoint, "--metrics-every", "50", "--history-timeout", "3"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


@pytest.mark.slow
def test_predictor_sigkilled_and_restarted_learns_each_outcome_once(tmp_path, endpoint):
    pairs = mission(N, seed=21)
    ref = PredictorCore()
    ref_p = {}
    for d, o in pairs:
        for ev in ref.on_event(d) + ref.on_event(o):
            if ev.KIND == "prediction":
                ref_p[ev.interaction_id] = ev.p_success
    rng = random.Random(4)
    published: dict[int, list] = {}
    metrics = []
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="test-router") as bus:
        rec = Recorder(bus, tmp_path / "store", flush_ms=100).start()
        bus.subscribe("imrisk/m-1/prediction/*", lambda ev, key: published.setdefault(ev.interaction_id, []).append(ev))
        bus.subscribe("imrisk/m-1/metrics/*", lambda ev, key: metrics.append(ev))
        dpub = bus.publisher("m-1", "detection", "perception-1")
        opub = bus.publisher("m-1", "outcome", "sim-1")
        proc = _start_predictor(endpoint)
        kills = 0
        done = threading.Event()

        def chaos():
            nonlocal proc, kills
            while not done.is_set():
                time.sleep(rng.uniform(1.0, 2.5))
                if done.is_set():
                    break
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                kills += 1
                time.sleep(rng.uniform(0.0, 0.5))  # events keep flowing while it is down
                proc = _start_predictor(endpoint)

        t = threading.Thread(target=chaos)
        t.start()
        for k, (d, o) in enumerate(pairs):
            dpub.put(d)
            if k >= 3:  # a few in flight: outcome of k-3 after detection k
                opub.put(pairs[k - 3][1])
            time.sleep(0.02)
        for _, o in pairs[-3:]:
            opub.put(o)
        assert wait_until(lambda: kills >= 3, 60), kills  # however fast the events went out
        done.set()
        t.join()
        assert proc.stdout.readline().startswith("predictor")  # the last incarnation is up
        end = time.monotonic() + 60
        while time.monotonic() < end and len(published) < N:
            time.sleep(0.1)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        time.sleep(0.5)
        rec.close()
    assert kills >= 3
    assert sorted(published) == list(range(1, N + 1)), "every interaction predicted"
    for i, preds in published.items():
        # repeats are possible (published, then killed before the recorder kept it), never different
        assert {p.p_success for p in preds} == {ref_p[i]}, i
        assert {p.model_version for p in preds} == {i - 1}
    final = [m for m in metrics if m.final]
    assert final and final[-1].n_outcomes == N  # learned once each: not N + repeats
    s = ref.models[pairs[0][0].model_key].metrics.snapshot()
    assert (final[-1].cm_ff, final[-1].cm_fs, final[-1].cm_sf, final[-1].cm_ss) == (s["cm_ff"], s["cm_fs"], s["cm_sf"], s["cm_ss"])


def _start_any_mission_predictor(endpoint):
    return subprocess.Popen([sys.executable, "-m", "imrisk.ops.cli", "predictor", "--connect", endpoint,
                             "--metrics-every", "50", "--history-timeout", "3"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


@pytest.mark.slow
def test_a_predictor_of_every_mission_rebuilds_the_shared_model_mission_after_mission(tmp_path, endpoint):
    """Without --mission the predictor serves every mission, and two missions in a row
    share one model. SIGKILLed during each and restarted, it rebuilds from the history of
    every mission, in the order they started: every prediction equals an uninterrupted
    run's, the second mission's included (which needs the first one's outcomes)."""
    first, second = mission(120, seed=31, mission_id="m-a"), mission(120, seed=32, mission_id="m-b")
    ref = PredictorCore()
    ref_p = {}
    for d, o in first + second:
        for ev in ref.on_event(d) + ref.on_event(o):
            if ev.KIND == "prediction":
                ref_p[(ev.mission_id, ev.interaction_id)] = (ev.p_success, ev.model_version)
    assert ref_p[("m-b", 1)][1] == 120  # the second mission starts from the first one's model
    published: dict[tuple, list] = {}
    with Bus.open(BusConfig(mode="router", listen=(endpoint,)), component="test-router") as bus:
        rec = Recorder(bus, tmp_path / "store", flush_ms=100).start()
        bus.subscribe("imrisk/*/prediction/*", lambda ev, key: published.setdefault(
            (ev.mission_id, ev.interaction_id), []).append(ev))
        proc = _start_any_mission_predictor(endpoint)
        assert proc.stdout.readline().startswith("predictor")
        kills = 0
        for pairs in (first, second):
            dpub = bus.publisher(pairs[0][0].mission_id, "detection", "perception-1")
            opub = bus.publisher(pairs[0][0].mission_id, "outcome", "sim-1")
            for k, (d, o) in enumerate(pairs):
                dpub.put(d)
                opub.put(o)
                time.sleep(0.01)
                if k == 70:  # mid-mission: kill, keep publishing, restart
                    proc.send_signal(signal.SIGKILL)
                    proc.wait()
                    kills += 1
                if k == 80:
                    proc = _start_any_mission_predictor(endpoint)
            end = time.monotonic() + 60
            m = pairs[0][0].mission_id
            while time.monotonic() < end and len([k for k in published if k[0] == m]) < len(pairs):
                time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        rec.close()
    assert kills == 2
    assert sorted(published) == sorted(ref_p)
    for key, preds in published.items():
        assert {(p.p_success, p.model_version) for p in preds} == {ref_p[key]}, key
