"""Every learner of the experts and the aggregate follows one protocol (river's checks).

Parametrised over every learner (the six experts and the ensemble under each
aggregation): inputs never mutated, a refused input leaves the state unchanged, the state
round-trips (through JSON) to identical predictions and identical further learning, and
a replay of the same outcomes equals the live fold bit for bit.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from river import naive_bayes

from imrisk.consumers.core.aggregate import AGGREGATIONS, Ensemble
from imrisk.consumers.core.experts import (
    BaseRate, GNBExpert, Learner, LogGNB, LogisticExpert, ToleranceExpert, expert_from_state,
)
from imrisk.consumers.core.model import FEATURES, ModelInputError
from imrisk.producers.reallike import reallike_stream

STREAM = reallike_stream(300, seed=11, correlation=0.5, failure_rate=0.35)
PAIRS = [(tuple(map(float, s)), bool(y)) for s, y in zip(STREAM.sigma, STREAM.success)]
QUERIES = [tuple(map(float, s)) for s in reallike_stream(50, seed=12).sigma] + [(0.0,) * 6, (1.0,) * 6]

FACTORIES = {
    "gnb": lambda: GNBExpert(),
    "gnb_log": lambda: LogGNB(),
    "lr": lambda: LogisticExpert(log_sigma=False),
    "lr_log": lambda: LogisticExpert(log_sigma=True),
    "base": lambda: BaseRate(),
    "tol": lambda: ToleranceExpert(),
    **{f"ensemble-{a}": (lambda a=a: Ensemble(aggregation=a)) for a in AGGREGATIONS},
}


def _rebuild(learner, state):
    if isinstance(learner, Ensemble):
        return Ensemble.from_state(state)
    return expert_from_state(state)


def _trained(name, n=200):
    m = FACTORIES[name]()
    for s, y in PAIRS[:n]:
        m.learn_one(s, y)
    return m


def _answers(m):
    return [m.predict_proba_one(q) for q in QUERIES]


@pytest.fixture(params=list(FACTORIES))
def name(request):
    return request.param


def test_every_learner_has_the_protocol(name):
    m = FACTORIES[name]()
    assert isinstance(m, Learner)


@pytest.mark.parametrize("kind", ["dict", "list", "ndarray"])
def test_input_is_never_mutated(name, kind):
    m = _trained(name, 60)
    s = PAIRS[70][0]
    x = {"dict": dict(zip(FEATURES, s)), "list": list(s), "ndarray": np.array(s)}[kind]
    before = copy.deepcopy(x)
    m.predict_proba_one(x)
    m.learn_one(x, True)
    if kind == "ndarray":
        assert np.array_equal(x, before)
    else:
        assert x == before


@pytest.mark.parametrize("bad,label,field", [
    ((0.01, 0.01, -0.01, 0.03, 0.03, 0.03), True, "sigma_z_m"),
    ((0.01, float("nan"), 0.01, 0.03, 0.03, 0.03), True, "sigma_y_m"),
    ((0.01,) * 5, True, "sigma"),
    ((0.01,) * 6, 1, "success"),
])
def test_bad_input_is_refused_and_changes_nothing(name, bad, label, field):
    m = _trained(name, 80)
    state = json.dumps(m.to_state(), sort_keys=True)
    with pytest.raises(ModelInputError) as e:
        m.learn_one(bad, label)
    assert e.value.field == field
    assert json.dumps(m.to_state(), sort_keys=True) == state


def test_state_round_trips_through_json_to_identical_predictions_and_learning(name):
    m = _trained(name, 150)
    r = _rebuild(m, json.loads(json.dumps(m.to_state())))
    assert _answers(r) == _answers(m)
    for s, y in PAIRS[150:220]:
        m.learn_one(s, y)
        r.learn_one(s, y)
    assert _answers(r) == _answers(m)
    assert r.to_state() == m.to_state()


def test_replay_equals_live_bit_for_bit(name):
    live = FACTORIES[name]()
    live_p = []
    for s, y in PAIRS:
        live_p.append(live.predict_proba_one(s))
        live.learn_one(s, y)
    # a crash after 137 outcomes: restore from the snapshot, replay the rest
    first = FACTORIES[name]()
    replay_p = []
    for s, y in PAIRS[:137]:
        replay_p.append(first.predict_proba_one(s))
        first.learn_one(s, y)
    again = _rebuild(first, json.loads(json.dumps(first.to_state())))
    for s, y in PAIRS[137:]:
        replay_p.append(again.predict_proba_one(s))
        again.learn_one(s, y)
    assert replay_p == live_p
    assert again.to_state() == live.to_state()


def test_probabilities_are_probabilities(name):
    m = _trained(name, 200)
    for q in QUERIES:
        p = m.predict_proba_one(q)
        if p is not None:
            assert set(p) == {True, False} and 0.0 <= p[True] <= 1.0 and abs(p[True] + p[False] - 1.0) < 1e-12


def test_gnb_expert_is_river_bit_for_bit_on_a_real_like_stream_with_zero_axes():
    assert (STREAM.sigma == 0).any()  # the stream does carry exact zeros
    ours, ref = Ensemble(), naive_bayes.GaussianNB()
    for s, y in PAIRS:
        x = dict(zip(FEATURES, s))
        v = ours.assess(s)
        r = ref.predict_proba_one(x)
        if len(r) == 2:
            assert v.raw["gnb"] == r[True]
        else:
            assert v.raw["gnb"] is None
        ours.learn_one(s, y)
        ref.learn_one(x, y)


def test_the_mixture_bound_holds_against_every_expert():
    """Bayesian mixture, log loss: Σ loss(mix) <= Σ loss(expert k) + ln K, for every k
    (Cesa-Bianchi & Lugosi Prop. 3.1), on the calibrated experts it mixes."""
    import math
    ens = Ensemble(aggregation="mixture")
    loss = {k: 0.0 for k in ens.names}
    loss_mix = 0.0
    for s, y in PAIRS:
        v = ens.assess(s)
        if v.p_success is not None and all(c is not None for c in v.calibrated.values()):
            for k, c in v.calibrated.items():
                loss[k] -= math.log(c if y else 1.0 - c)
            loss_mix -= math.log(v.p_success if y else 1.0 - v.p_success)
        ens.learn_one(s, y)
    for k in ens.names:
        assert loss_mix <= loss[k] + math.log(len(ens.names)) + 1e-9, k


@pytest.mark.parametrize("d", [6, 12])
def test_the_standardizers_written_out_steps_are_its_loops(d):
    """`Standardizer.add`/`transform` (written out per d) against their loops, bit for bit,
    through zero spread (repeated values) and clipping (far values)."""
    import random

    from imrisk.consumers.core.experts import Standardizer
    rng = random.Random(d)
    fast, ref = Standardizer(d), Standardizer(d)
    for i in range(400):
        x = [rng.choice([0.0, 1e-3, rng.gauss(0, 1), rng.gauss(0, 1) * 1e6]) if i > 3 else 0.5 for _ in range(d)]
        q = [rng.gauss(0, 50) for _ in range(d)]
        assert [v.hex() for v in fast.transform(q)] == [v.hex() for v in ref.transform_by_loop(q)]
        fast.add(x)
        ref.add_by_loop(x)
        assert fast.n == ref.n and fast.mean == ref.mean and fast.m2 == ref.m2
