"""Every published number of the PredictorCore fold, bit for bit, against a recorded run.

The speed work on the fold (issue #14: ``imrisk eval`` on 10k rows in < 5 s) must not
move a single published bit. ``tests/golden_predictions.json`` holds, per stream, the
SHA-256 of every Prediction field it names (floats as ``float.hex``; the envelope's
wall-clock ``t_ns`` left out; fields added to the schema later are not held) per block of
250 interactions, first recorded from main at 6c731ed before the speed work, and
re-recorded once since, when the grasp-tolerance expert ``tol`` joined the mixture (its
published numbers changed by design; the paper's ``gnb`` columns did not). The streams cover what the fast paths touch: correlated log-normal sigma with
exact zeros (the log floor), eq.-8 sigma with a burst of the paper's Dataset 2 (tight,
biased: both OOD tests and the conformal withheld references), two model keys
interleaved, the three aggregations, and a warm start (a second mission on the same key).

Regenerate (only when a change of the published numbers is intended, and say so in the
commit): ``python tests/test_predictor_golden.py --write``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).with_name("golden_predictions.json")
BLOCK = 250


def _fields() -> list[str]:
    from imrisk.schemas import Prediction
    return [f.name for f in dataclasses.fields(Prediction) if f.name != "t_ns"]


def _rows(pred, fields) -> str:
    out = []
    for name in fields:
        v = getattr(pred, name)
        out.append(f"{name}={v.hex() if isinstance(v, float) else repr(v)}")
    return ";".join(out)


def _digests(preds, fields) -> list[str]:
    return [hashlib.sha256("\n".join(_rows(p, fields) for p in preds[i:i + BLOCK]).encode()).hexdigest()
            for i in range(0, len(preds), BLOCK)]


def _data(sigma, success, keys=None):
    n = len(success)
    if keys is None:
        keys = np.array([["o", "t", "c"]] * n, dtype=object)
    return {"sigma": np.asarray(sigma, dtype=float), "success": np.asarray(success, dtype=bool), "n": n, "keys": keys}


def _eq8_with_dataset2(n1=700, n2=150, seed=3):
    from imrisk.schemas.vocabulary import S_EQ8
    rng = np.random.default_rng(seed)
    s1 = np.abs(rng.normal(0, 1, (n1, 6))) * np.array(S_EQ8)
    y1 = rng.random(n1) < 1 / (1 + np.exp(-(2.0 - 40 * s1[:, :3].sum(axis=1) - 4 * s1[:, 3:].sum(axis=1))))
    s2 = np.abs(rng.normal(0, 1, (n2, 6))) * np.array(S_EQ8) * 0.05  # precise ...
    y2 = rng.random(n2) < 0.2  # ... and wrong
    return np.vstack([s1, s2]), np.concatenate([y1, y2])


def streams() -> dict:
    """name -> list of Predictions of that fold."""
    from imrisk.ops.cmd_eval import events_of, fold, fold_core
    from imrisk.producers.reallike import reallike_stream
    out = {}
    s = reallike_stream(2000, 5, correlation=0.5, failure_rate=0.4)
    out["reallike_mixture"] = fold(*events_of(_data(s.sigma, s.success)))
    sig, y = _eq8_with_dataset2()
    out["eq8_dataset2"] = fold(*events_of(_data(sig, y)))
    s = reallike_stream(1200, 6, correlation=0.7, failure_rate=0.25)
    keys = np.array([["a" if i % 3 else "b", "t", "c"] for i in range(1200)], dtype=object)
    out["two_keys"] = fold(*events_of(_data(s.sigma, s.success, keys)))
    s = reallike_stream(800, 7, correlation=0.5, failure_rate=0.5)
    for agg in ("fixed_share", "stack"):
        out[f"reallike_{agg}"] = fold(*events_of(_data(s.sigma, s.success)), aggregation=agg)
    a, b = reallike_stream(600, 8, failure_rate=0.3), reallike_stream(600, 9, failure_rate=0.3)
    warm = fold_core([("first", _data(a.sigma, a.success)), ("second", _data(b.sigma, b.success))])
    out["warm_start"] = warm["first"] + warm["second"]
    return out


@pytest.fixture(scope="module")
def folded():
    return streams()


@pytest.mark.parametrize("name", ["reallike_mixture", "eq8_dataset2", "two_keys", "reallike_fixed_share",
                                  "reallike_stack", "warm_start"])
def test_every_prediction_field_is_bit_identical_to_the_recorded_run(folded, name):
    recorded = json.loads(GOLDEN.read_text())
    golden = recorded[name]
    got = _digests(folded[name], recorded["fields"])  # the fields recorded: a field added later is not held
    assert len(folded[name]) == golden["n"]
    bad = [i * BLOCK + 1 for i, (g, w) in enumerate(zip(got, golden["sha256"])) if g != w]
    assert not bad, f"{name}: predictions differ in the blocks starting at interactions {bad}"


def test_the_golden_streams_exercise_the_paths_they_claim(folded):
    """The recording is not vacuous: OOD flags fired, both keys and all aggregations ran."""
    assert sum(p.ood_flag for p in folded["eq8_dataset2"]) >= 50
    assert {p.model_key for p in folded["two_keys"]} == {"a/t/c", "b/t/c"}
    assert {p.aggregation for p in folded["reallike_stack"]} == {"stack"}
    assert folded["warm_start"][600].model_version == 600


if __name__ == "__main__":  # pragma: no cover
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: python tests/test_predictor_golden.py --write")
    fields = _fields()
    GOLDEN.write_text(json.dumps({"fields": fields, **{k: {"n": len(v), "sha256": _digests(v, fields)}
                                                       for k, v in streams().items()}}, indent=1) + "\n")
    print(f"wrote {GOLDEN}")


def test_the_written_out_platt_step_is_bayeslogit_on_logit_p_bit_for_bit():
    """BayesPlatt's d = 2 arithmetic against the general BayesLogit on phi = [logit(p), 1]."""
    from imrisk.consumers.core.aggregate import BayesPlatt
    from imrisk.consumers.core.experts import BayesLogit, logit
    rng = np.random.default_rng(4)
    fast, ref = BayesPlatt(), BayesLogit(2, prior_mean=[1.0, 0.0], prior_var=[1.0, 1.0])
    for p, y in zip(rng.beta(0.5, 0.5, 3000), rng.random(3000) < 0.7):
        p = float(p)
        want = min(max(ref.predict([logit(p), 1.0]), 1e-6), 1 - 1e-6)
        assert fast.calibrate(p) == want
        fast.learn(p, bool(y))
        ref.learn([logit(p), 1.0], bool(y))
        assert fast.post.m == ref.m and fast.post.S == ref.S
    assert fast.post.n == ref.n == 3000
