"""The physics twin expert (issue #14): its pure fold, its wire contract, and the predictor
holding a detection until its Twin is folded, so a replay rebuilds it bit for bit."""

from __future__ import annotations

import math
import random
import struct
from dataclasses import replace

import numpy as np
import pytest

from imrisk.consumers.core.aggregate import Ensemble
from imrisk.consumers.core.experts import TwinExpert
from imrisk.consumers.core.predictor import PredictorCore
from imrisk.schemas import Detection, Outcome, Prediction, SchemaError, Twin, decode_one, encode
from imrisk.schemas.codec import arrow_schema
from imrisk.schemas.keys import parse_twin_parameters
from imrisk.schemas.testing import XI0, example_events
from imrisk.schemas.vocabulary import S_EQ8

S = np.array(S_EQ8)
KEY = ("pump-part", "pick-place", "panda-sim")


def true_p(sigma: np.ndarray) -> float:
    """A known P(success | sigma) for test streams: falls with sigma_x and the tilt (test data only)."""
    z = 2.5 - 3.0 * sigma[0] / S[0] - 1.0 * sigma[4] / S[4]
    return 1.0 / (1.0 + math.exp(-z))


def stream(n: int, k: int = 32, seed: int = 5, mission_id: str = "m-t"):
    """(Detection, Twin, Outcome) per interaction: twin counts ~ Binomial(k, p), the outcome ~ Bernoulli(p)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(1, n + 1):
        sigma = np.abs(rng.normal(0, S))
        p = true_p(sigma)
        det = Detection(mission_id=mission_id, interaction_id=i, source="perception-1", seq=i, object_key=KEY[0],
                        task_key=KEY[1], config_key=KEY[2], estimated_pose=XI0, sigma=tuple(float(x) for x in sigma))
        tw = Twin(mission_id=mission_id, interaction_id=i, source="sim-1", seq=i, detection_source="perception-1",
                  detection_seq=i, model_key=det.model_key, status="ok", n_sims=k, n_success=int(rng.binomial(k, p)),
                  seed=i, sim_s=1.0, worker="sim-1")
        y = bool(rng.random() < p)
        oc = Outcome(mission_id=mission_id, interaction_id=i, source="sim-1", seq=i, success=y,
                     failure_mode="none" if y else "missed_grasp", worker="sim-1")
        out.append((det, tw, oc, p))
    return out


def bits(v):
    return struct.pack("<d", v) if isinstance(v, float) else v


def compared(p: Prediction) -> tuple:
    return tuple(bits(getattr(p, f)) for f in ("interaction_id", "model_version", "status", "p_success", "p_failure",
                                               "p_success_twin", "weight_twin", "p_success_gnb", "recommendation"))


# ----------------------------------------------------------------------------- the pure expert

def test_twin_before_any_twin_is_the_beta_1_1_smoothed_fraction():
    t = TwinExpert()
    xs = [0.01, 0.01, 0.01, 0.03, 0.03, 0.03]
    assert t.p_one(xs, 25, 32) == (25 + 1) / (32 + 2)
    assert t.p_one(xs, 0, 32) == 1 / 34 and t.p_one(xs, 32, 32) == 33 / 34
    assert t.p_one(xs, None, None) is None and t.p_one(xs, 0, 0) is None  # no twin: asleep


def test_empirical_bayes_prior_beats_the_plain_fraction_against_the_known_truth():
    """Shrinking K = 32 simulated outcomes towards a model of the earlier twins removes
    sampling noise: over twins 101-400 the squared error to the true p falls at least by
    half against (k+1)/(K+2) (measured here: 6x)."""
    t = TwinExpert()
    se_raw, se_eb = [], []
    for i, (det, tw, _, p) in enumerate(stream(400, seed=11)):
        xs = list(det.sigma)
        if i >= 100:
            se_raw.append(((tw.n_success + 1) / (tw.n_sims + 2) - p) ** 2)
            se_eb.append((t.p_one(xs, tw.n_success, tw.n_sims) - p) ** 2)
        t.learn_twin(xs, tw.n_success, tw.n_sims)
    assert np.mean(se_eb) < 0.5 * np.mean(se_raw), (np.mean(se_eb), np.mean(se_raw))
    assert TwinExpert.C_MIN < t.strength() <= TwinExpert.C_MAX


def test_twin_expert_state_round_trips_to_identical_predictions():
    t = TwinExpert()
    for det, tw, _, _ in stream(60):
        t.learn_twin(list(det.sigma), tw.n_success, tw.n_sims)
    u = TwinExpert.from_state(t.to_state())
    xs = [0.02, 0.01, 0.005, 0.05, 0.02, 0.01]
    assert bits(u.p_one(xs, 20, 32)) == bits(t.p_one(xs, 20, 32))
    e = Ensemble(twin=True)
    for det, tw, oc, _ in stream(40):
        e.learn_xs(list(det.sigma), oc.success, twin=(tw.n_success, tw.n_sims))
    f = Ensemble.from_state(e.to_state())
    assert f.names == e.names == ("gnb", "gnb_log", "lr", "lr_log", "base", "tol", "twin")
    assert f.assess_xs(xs, twin=(20, 32)) == e.assess_xs(xs, twin=(20, 32))


# ----------------------------------------------------------------------------- the predictor

def fold(events, core=None, **kw):
    core = core or PredictorCore("prequential", metrics_every=10**9, twin=True, **kw)
    out = []
    for ev in events:
        out += core.on_event(ev)
    return core, {p.interaction_id: p for p in out if isinstance(p, Prediction)}


def test_a_detection_is_held_until_its_twin_and_then_published_from_interaction_1():
    (det, tw, oc, _), (det2, tw2, _, _) = stream(2)
    core, p = fold([det])
    assert p == {} and core.holds()[0]["waiting_for"] == 1  # held: no twin yet
    alerts = core.on_tick(0) + core.on_tick(int(11e9))
    assert [a.alert_kind for a in alerts] == ["held"] and "physics twin of interaction 1" in alerts[0].message
    _, p = fold([tw], core)
    pr = p[1]
    assert (pr.status, pr.model_version) == ("ok", 0)  # usable before any outcome
    assert pr.p_success_twin == (tw.n_success + 1) / (tw.n_sims + 2) and pr.p_success is not None
    # the mixture's prior: log weight ln 6 on the twin (half the mass of all seven); at
    # interaction 1 only base, lr and lr_log are awake beside it, at log weight 0 each
    assert pr.weight_twin == pytest.approx(6 / 9, abs=1e-12)
    # an unavailable twin (a task the simulator does not know) releases the detection without
    # it: what the learned experts say alone (one outcome learned: one class, no probability)
    un = replace(tw2, status="unavailable", n_sims=0, n_success=0, reason="unknown_config")
    _, p = fold([oc, det2, un], core)
    assert (p[2].status, p[2].p_success, p[2].p_success_twin, p[2].weight_twin) == ("one_class", None, None, None)


def test_without_twin_the_predictor_ignores_twin_events_and_predicts_as_before():
    evs = stream(30)
    plain = fold([e for d, _, o, _ in evs for e in (d, o)], PredictorCore("prequential", metrics_every=10**9))[1]
    with_twins = fold([e for d, t, o, _ in evs for e in (t, d, o)], PredictorCore("prequential", metrics_every=10**9))
    assert with_twins[0].counts["twins"] == 0
    assert [compared(p) for p in plain.values()] == [compared(p) for p in with_twins[1].values()]
    assert all(p.p_success_twin is None for p in plain.values())


def test_replay_in_any_arrival_order_rebuilds_every_twin_prediction_bit_for_bit():
    """Prequential. Live: each twin just before its detection. Replays: the rebuild's order
    (all twins, then detections, then outcomes), and everything scrambled."""
    evs = stream(60, seed=2)
    live = [e for d, t, o, _ in evs for e in (d, t, o)]
    _, p_live = fold(live)
    rebuild = [t for _, t, _, _ in evs] + [d for d, *_ in evs] + [o for _, _, o, _ in evs]
    scrambled = list(rebuild)
    random.Random(4).shuffle(scrambled)
    for order in (rebuild, scrambled):
        _, p = fold(order)
        assert [compared(p[i]) for i in sorted(p)] == [compared(p_live[i]) for i in sorted(p_live)]
    assert len(p_live) == 60 and all(p.p_success_twin is not None for p in p_live.values())


def test_live_protocol_waits_for_the_twin_too_and_replays_in_log_order():
    """Live predicts at once with what is learned, so only the log's own order replays it;
    a detection still waits for its twin, and its outcome is learned after its prediction."""
    evs = stream(30, seed=3)
    log = [e for d, t, o, _ in evs for e in (d, o, t)]  # the outcome even before the twin
    core, p = fold(log, PredictorCore("live", metrics_every=10**9, twin=True))
    assert sorted(p) == list(range(1, 31)) and core.counts["learned"] == 30
    assert [p[i].model_version for i in range(1, 31)] == list(range(30))
    _, again = fold(log, PredictorCore("live", metrics_every=10**9, twin=True))
    assert [compared(again[i]) for i in range(1, 31)] == [compared(p[i]) for i in range(1, 31)]


def test_rebuild_from_history_restores_the_twin_expert_exactly():
    """The service's rebuild: logged predictions first, then twins, detections, outcomes
    (replaying=True). The rebuilt core then predicts the next interaction bit for bit."""
    evs = stream(81, seed=9)
    core, p = fold([e for d, t, o, _ in evs[:80] for e in (d, t, o)])
    re = PredictorCore("prequential", metrics_every=10**9, twin=True)
    for ev in list(p.values()) + [t for _, t, _, _ in evs[:80]] + [d for d, *_ in evs[:80]] + [o for _, _, o, _ in evs[:80]]:
        re.on_event(ev, replaying=True)
    key = evs[0][0].model_key
    assert re.models[key].ensemble.to_state() == core.models[key].ensemble.to_state()
    d, t, o, _ = evs[80]
    _, a = fold([t, d], core)
    _, b = fold([t, d], re)
    assert compared(a[81]) == compared(b[81])


def test_a_twin_of_another_model_key_is_not_used():
    (det, tw, _, _), = stream(1)
    _, p = fold([replace(tw, model_key="other/task/config"), det])
    assert p[1].p_success_twin is None and p[1].status == "untrained"


# ----------------------------------------------------------------------------- the wire

def test_twin_round_trips_and_bad_twins_are_rejected_with_the_field_and_value():
    tw = example_events()["twin"]
    assert decode_one(encode(tw)) == tw
    for change, field, reason in ((dict(n_success=33), "n_success", "out_of_range"),
                                  (dict(status="maybe"), "status", "out_of_range"),
                                  (dict(status="unavailable"), "n_sims", "out_of_range"),
                                  (dict(sim_s=-1.0), "sim_s", "out_of_range"),
                                  (dict(detection_source="a/b"), "detection_source", "bad_key")):
        with pytest.raises(SchemaError) as e:
            encode(replace(tw, **change))
        assert (e.value.field, e.value.reason) == (field, reason)
    with pytest.raises(SchemaError) as e:
        arrow_schema("twin", 1)
    assert e.value.reason == "unknown_version"  # a version-2 kind


def _without_last(pred, n):
    import pyarrow as pa
    full = pa.ipc.open_stream(encode(pred)).read_all()
    old = full.select(full.column_names[:-n]).replace_schema_metadata(full.schema.metadata)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, old.schema) as w:
        w.write_table(old)
    return sink.getvalue().to_pybytes()


def test_a_v2_prediction_written_before_the_twin_columns_still_decodes():
    pred = example_events()["prediction"]
    # before the tolerance expert (2 columns), and before the twin too (4 columns)
    for n in (2, 4):
        back = decode_one(_without_last(pred, n))
        assert back == pred and back.p_success_tol is None and back.weight_tol is None
    assert decode_one(_without_last(pred, 4)).p_success_twin is None
    for n, field in ((1, "weight_tol"), (3, "weight_twin")):  # only a whole era's tail may be absent
        with pytest.raises(SchemaError) as e:
            decode_one(_without_last(pred, n))
        assert (e.value.reason, e.value.field) == ("missing_field", field)


@pytest.mark.parametrize("params", ["", "k=0", "k=1025", "k=-3", "k=abc", "n=4"])
def test_a_twin_query_needs_k_in_range(params):
    with pytest.raises(SchemaError) as e:
        parse_twin_parameters(params)
    assert e.value.field == "k"
    assert parse_twin_parameters("k=32") == 32


def test_bench_twin_scores_a_run_stopped_early_from_its_contiguous_prefix(tmp_path):
    import json
    from imrisk.ops.bench.bench_twin import load_sim
    rows = [{"interaction_id": i, "success": True, "n_success": 3, "n_sims": 4} for i in (1, 2, 4, 3, 6)]
    ck = tmp_path / "b.json.partial.jsonl"
    ck.write_text("\n".join(json.dumps(x) for x in [{"n": 10, "k": 4, "seed": 0, "procs": 2, "mission_id": "b"}] + rows))
    sim = load_sim(str(ck))
    assert sim["n"] == 4 and [r["interaction_id"] for r in sim["rows"]] == [1, 2, 3, 4] and sim["stopped_early"]


def test_bench_twin_summary_pools_the_seeds_and_refuses_runs_on_different_oracles(tmp_path):
    """``--summary``: the table of finished runs, each seed and pooled. One run pooled with
    itself has that run's Brier; runs scored on different oracles are not pooled."""
    import json
    from imrisk.ops.bench.bench_twin import main as bench_twin
    rng = np.random.default_rng(3)
    oracle = tmp_path / "oracle.json"
    oracle.write_text(json.dumps({"M": 40, "R": 2, "success": 0.6, "constant_brier": 0.24, "constant_brier_ci95": [0.2, 0.28],
                                  "oracle_brier": 0.18, "oracle_brier_ci95": [0.15, 0.21]}))
    ck = tmp_path / "s.json.partial.jsonl"
    rows = [{"interaction_id": i, "success": bool(rng.random() < 0.6), "failure_mode": None, "plain_s": 0.1,
             "n_success": int(rng.integers(0, 5)), "n_sims": 4, "seed": i, "twin_s": 0.4, "twin_outcomes": [1, 0, 1, 1]}
            for i in range(1, 41)]
    ck.write_text("\n".join(json.dumps(x) for x in [{"n": 40, "k": 4, "seed": 5, "procs": 1, "mission_id": "b"}] + rows))
    run = tmp_path / "s.json"
    assert bench_twin(["--from", str(ck), "--oracle", str(oracle), "--out", str(run)]) == 0
    assert bench_twin(["--summary", str(run), str(run), "--results", str(tmp_path / "res")]) == 0
    one = json.loads(run.read_text())["skill"]["models"]["published_twin"]
    pooled = json.loads((tmp_path / "res" / "twin.json").read_text())["pooled"]["published_twin"]
    assert pooled["brier"] == pytest.approx(one["brier"]) and pooled["n"] == 2 * 36
    assert "| published, with the twin |" in (tmp_path / "res" / "twin.md").read_text()
    assert (tmp_path / "res" / "twin.png").stat().st_size > 0
    other = json.loads(run.read_text())
    other["oracle_figures"]["oracle_brier"] = 0.17
    (tmp_path / "o.json").write_text(json.dumps(other))
    with pytest.raises(SystemExit, match="different oracles"):
        bench_twin(["--summary", str(run), str(tmp_path / "o.json")])
