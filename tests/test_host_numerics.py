"""The fold's published bits do not depend on numpy's CPU dispatch.

On an AVX-512 host numpy 2.x computes exp/log1p with its own vector code, which differs in
the last bit from the C library's for ~5 % of arguments. The suite runs with those paths off
(tests/conftest.py). Here the same events are folded by a child process with numpy's
dispatch as it comes, and every Prediction field must be the same bits. On a host without
AVX-512 both sides compute the same way, and ``avx512_active`` says which case ran.
"""

import json
import math
import os
import platform
import random
import subprocess
import sys

import pytest

# numpy 2.4's X86_V4 (its AVX-512 group) names nothing elsewhere, and numpy refuses to import
# with a feature it does not know: the question is an x86-64 one
pytestmark = pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"),
                                reason="numpy's AVX-512 dispatch exists on x86-64 only")

CHILD = r"""
import json, math, sys
import numpy as np
from tests.test_predictor_golden import _data, _digests, _fields
from imrisk.ops.cmd_eval import events_of, fold
inp = json.load(sys.stdin)
sigma = [[float.fromhex(v) for v in row] for row in inp["sigma"]]
preds = fold(*events_of(_data(sigma, inp["success"])))
probe = np.linspace(-30.0, 30.0, 4001)
active = bool((np.exp(probe) != np.array([math.exp(v) for v in probe])).any())
print(json.dumps({"digests": _digests(preds, _fields()), "n": len(preds), "avx512_active": active}))
"""


def _stream(n=1000, seed=11):
    """Eq.-8 sigma (|N(0, S)|, a tenth of them exact zeros on one axis) and outcomes, in pure
    Python: the same on any host. The classes overlap, so the GNB is seldom certain and its
    logsumexp's last bit reaches the published numbers."""
    from imrisk.schemas.vocabulary import S_EQ8
    rng = random.Random(seed)
    sigma, success = [], []
    for _ in range(n):
        row = [abs(rng.gauss(0.0, s)) for s in S_EQ8]
        if rng.random() < 0.1:
            row[rng.randrange(6)] = 0.0
        sigma.append(row)
        z = 1.0 - 10.0 * sum(row[:3]) - 1.0 * sum(row[3:])
        success.append(rng.random() < 1.0 / (1.0 + math.exp(-z)))
    return sigma, success


def _fold_in_child(env_extra: dict, sigma, success) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"} | env_extra
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    inp = json.dumps({"sigma": [[v.hex() for v in row] for row in sigma], "success": success})
    out = subprocess.run([sys.executable, "-c", CHILD], input=inp, capture_output=True, text=True, timeout=300,
                         env=env, cwd=root, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_published_bits_are_the_same_with_numpys_avx512_paths_on_and_off():
    sigma, success = _stream()
    on = _fold_in_child({}, sigma, success)  # numpy's dispatch as this host offers it
    off = _fold_in_child({"NPY_DISABLE_CPU_FEATURES": "X86_V4"}, sigma, success)
    assert not off["avx512_active"]  # the switch works: numpy's exp is the C library's
    assert on["n"] == off["n"] == len(sigma)
    bad = [i for i, (a, b) in enumerate(zip(on["digests"], off["digests"])) if a != b]
    assert not bad, (f"blocks {bad} differ (numpy's AVX-512 paths active: {on['avx512_active']}): "
                     "the fold depends on numpy's CPU dispatch")
