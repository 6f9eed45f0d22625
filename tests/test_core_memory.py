"""The predictor core's memory does not grow per interaction beyond its metrics' packed
predictions, and forgetting done interactions keeps exactly-once: a repeated or late event
of a done interaction is counted a duplicate and changes nothing, in both protocols."""

from __future__ import annotations

import gc
import tracemalloc
from dataclasses import replace

import numpy as np
import pytest

from imrisk.consumers.core.predictor import PredictorCore
from imrisk.schemas import Prediction, Twin
from imrisk.schemas.testing import example_events
from imrisk.schemas.vocabulary import S_EQ8

M = "m-mem"


def _pairs(n: int, seed: int = 0, mission_id: str = M):
    """(Detection, Outcome) for interactions 1..n, one model key, eq.-8 sigma."""
    ex = example_events(mission_id)
    sig = np.abs(np.random.default_rng(seed).normal(0, 1, (n, 6))) * np.array(S_EQ8)
    out = []
    for i in range(1, n + 1):
        s = tuple(float(x) for x in sig[i - 1])
        d = replace(ex["detection"], source="cam-1", seq=i, interaction_id=i, covariance=None, sigma=s)
        o = replace(ex["outcome"], source="sim-1", seq=i, interaction_id=i, success=bool(sum(s) < 0.12))
        out.append((d, o))
    return out


def _twin(d, seed: int = 0, status: str = "ok") -> Twin:
    ok = status == "ok"
    return Twin(mission_id=d.mission_id, interaction_id=d.interaction_id, source="simw-1", seq=d.interaction_id,
                detection_source=d.source, detection_seq=d.seq, model_key=d.model_key, status=status,
                n_sims=32 if ok else 0, n_success=(7 * d.interaction_id + seed) % 33 if ok else 0, seed=seed)


def _fold(core, events, **kw):
    out = []
    for e in events:
        out += core.on_event(e, **kw)
    return out


def _retained(core, warm_up, events, *, trace_warm_up: bool) -> int:
    """Bytes the Python heap holds more after folding `events` than after `warm_up`
    (traced from the start with ``trace_warm_up``, so what the warm-up allocated and the
    run frees counts as freed; else from the warm-up's end)."""
    if not trace_warm_up:
        _fold(core, warm_up)
    gc.collect()
    tracemalloc.start()
    try:
        if trace_warm_up:
            _fold(core, warm_up)
            gc.collect()
        before = tracemalloc.take_snapshot()
        _fold(core, events)
        gc.collect()
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    return sum(s.size_diff for s in after.compare_to(before, "filename"))


@pytest.mark.parametrize("protocol", ["prequential", "live"])
def test_memory_per_interaction_stays_a_few_bytes(protocol):
    # Growth traced over 6000 interactions after 3000 of warm-up (traced from the warm-up's
    # end, so a buffer reallocated in the window counts whole, warm-up part included).
    # Measured with this test: 418 B (prequential) and 386 B (live) per interaction before
    # done interactions left MissionState's dicts and the metrics were packed; 46 B in both
    # after: the three PrequentialMetrics' sorted p, y and arrival index (13 B a prediction
    # each, here counted with the warm-up's share as the arrays are reallocated) and their
    # slack. (9 000 interactions stay inside the predictor's metrics window: the next test.)
    warm, n = 3000, 6000
    events = [e for pair in _pairs(warm + n) for e in pair]
    core = PredictorCore(protocol, metrics_every=10**9)
    per = _retained(core, events[:2 * warm], events[2 * warm:], trace_warm_up=False) / n
    assert core.counts["learned"] == warm + n and core.counts["predicted"] == warm + n
    assert per < 80, f"{per:.0f} B retained per interaction"
    ms = core.missions[M]
    assert not (ms.detections or ms.outcomes or ms.predicted or ms.learned or ms.twins)
    assert ms.done.ranges() == [(1, warm + n)]


def test_with_its_metrics_window_full_the_core_keeps_nothing_per_interaction(monkeypatch):
    # The predictor's metrics keep the last METRICS_WINDOW predictions (ECE and Table 2 over
    # those, compacted every window/4): once the window is full (here 1 000, filled in the
    # warm-up) nothing more is kept per interaction. Traced from the start (so a buffer the
    # window reallocates counts as freed too), compared between two points of the same
    # compaction phase, 6 000 interactions apart. Measured with this test: 1.8 B an
    # interaction, against 46 B without the window (the test above).
    import imrisk.consumers.core.predictor as predictor

    monkeypatch.setattr(predictor, "METRICS_WINDOW", 1000)
    warm, n = 6000, 6000
    events = [e for pair in _pairs(warm + n) for e in pair]
    core = PredictorCore("live", metrics_every=500)
    per = _retained(core, events[:2 * warm], events[2 * warm:], trace_warm_up=True) / n
    st = next(iter(core.models.values()))
    assert st.metrics.window == 1000 and st.metrics.n_outcomes == warm + n
    assert per < 4, f"{per:.1f} B retained per interaction"


def _state(core: PredictorCore) -> tuple:
    st = next(iter(core.models.values()))
    return (st.model.to_state(), st.metrics.snapshot(), st.metrics_gnb.snapshot(), st.ensemble.aggregation,
            st.unpublished, core.idle(), core.holds())


@pytest.mark.parametrize("protocol", ["prequential", "live"])
@pytest.mark.parametrize("twin", [False, True])
def test_repeats_of_done_interactions_are_duplicates_and_change_nothing(protocol, twin):
    pairs = _pairs(60, seed=3)
    pairs[10] = (pairs[10][0], replace(pairs[10][1], failure_mode="aborted", success=False))  # done too
    stream = []
    for i, (d, o) in enumerate(pairs[:50]):
        stream += ([_twin(d), d] if i % 2 else [d, _twin(d)]) if twin else [d]
        stream += [o]
    core = PredictorCore(protocol, metrics_every=10**9, twin=twin)
    first = _fold(core, stream)
    ref = PredictorCore(protocol, metrics_every=10**9, twin=twin)
    _fold(ref, stream)
    ms = core.missions[M]
    assert ms.done.ranges() == [(1, 50)] and not (ms.detections or ms.outcomes or ms.predicted or ms.twins)
    counts, state = dict(core.counts), _state(core)

    # every event again, from other sources (a resumed producer), and our own predictions seen
    again = [replace(e, source=e.source + "-b", seq=e.seq + 1000) for e in stream]
    again += [p for p in first if isinstance(p, Prediction)]
    assert _fold(core, again) == [] and _fold(core, again, replaying=True) == []
    dup = {"detections": 2 * 50, "outcomes": 2 * 50, "twins": 2 * 50 if twin else 0}
    assert core.counts == {**counts, **{f"duplicate_{k}": counts[f"duplicate_{k}"] + v for k, v in dup.items()}}
    assert _state(core) == state
    assert not (ms.detections or ms.outcomes or ms.predicted or ms.twins)

    # and the mission goes on as if they had never come
    rest = []
    for d, o in pairs[50:]:
        rest += ([_twin(d)] if twin else []) + [d, o]
    got, want = _fold(core, rest), _fold(ref, rest)
    assert [(type(e), e.interaction_id, getattr(e, "p_success", None)) for e in got] == \
           [(type(e), e.interaction_id, getattr(e, "p_success", None)) for e in want]
    assert _state(core) == _state(ref)


def test_a_first_twin_of_a_done_interaction_without_one_still_counts_as_a_twin():
    # A rebuild can fold an interaction's logged Prediction and Outcome before its Twin (or
    # without it): it is learned, done, without a twin. A Twin that comes later is the first
    # for it (counted ``twins``, as before done interactions were forgotten); a second is a
    # duplicate.
    (d, o), = _pairs(1)
    live = PredictorCore("prequential", twin=True)
    pred = next(e for e in _fold(live, [_twin(d), d, o]) if isinstance(e, Prediction))
    core = PredictorCore("prequential", twin=True)
    assert _fold(core, [pred, d, o], replaying=True) == []
    assert core.counts["learned"] == 1 and core.missions[M].done.ranges() == [(1, 1)]
    core.on_event(_twin(d))
    assert (core.counts["twins"], core.counts["duplicate_twins"]) == (1, 0)
    core.on_event(_twin(d))
    assert (core.counts["twins"], core.counts["duplicate_twins"]) == (1, 1)
