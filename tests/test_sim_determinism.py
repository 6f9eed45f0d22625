"""Same inputs -> bit-identical outcomes, in any episode order and in a fresh process."""

import pytest
import json
import subprocess
import sys

import numpy as np

from imrisk.producers.perception import sample_detection
from imrisk.producers.sim import Simulator
from imrisk.producers.task import XI0

pytestmark = pytest.mark.integration  # real zenoh sessions or processes

SCRIPT = """
import json, sys
import numpy as np
from imrisk.producers.perception import sample_detection
from imrisk.producers.sim import Simulator
from imrisk.producers.task import XI0
rng = np.random.default_rng(int(sys.argv[1]))
dets = [sample_detection(rng, XI0) for _ in range(int(sys.argv[2]))]
with Simulator() as sim:
    print(json.dumps([[r.failure_mode, r.steps, r.end_pose.tobytes().hex()]
                      for r in (sim.run(d.estimated_pose, XI0) for d in dets)]))
"""


def _fingerprint(r):
    return [r.failure_mode, r.steps, r.end_pose.tobytes().hex()]


def test_determinism_across_order_and_process():
    seed, n = 314, 20
    rng = np.random.default_rng(seed)
    dets = [sample_detection(rng, XI0) for _ in range(n)]
    with Simulator() as sim:
        forward = [_fingerprint(sim.run(d.estimated_pose, XI0)) for d in dets]
        backward = [_fingerprint(sim.run(d.estimated_pose, XI0)) for d in reversed(dets)][::-1]
        # interleave a disruptive episode (a missed grasp leaves contacts behind) before each
        shuffled_idx = np.random.default_rng(1).permutation(n)
        shuffled = {}
        for i in shuffled_idx:
            sim.run(XI0 + np.array([0, 0, 0.05, 0, 0, 0, 0]), XI0)  # 5 cm too high: a miss
            shuffled[int(i)] = _fingerprint(sim.run(dets[i].estimated_pose, XI0))
    assert len({f[0] for f in forward}) > 1, "the sample should mix outcomes"
    assert forward == backward
    assert forward == [shuffled[i] for i in range(n)]
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(seed), str(n)], check=True,
                         capture_output=True, text=True).stdout
    assert json.loads(out.strip().splitlines()[-1]) == forward
