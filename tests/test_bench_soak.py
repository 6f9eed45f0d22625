"""The soak's memory figures: the second half's growth per service from medians of
per-second samples (a compaction's transient peak is not growth), its publisher caches
apart, and the Python heap's blocks a health beat carries."""

from __future__ import annotations

from imrisk.ops.bench.bench_soak import SERVICES, W, second_half
from imrisk.schemas.transport.bus import Bus, BusConfig
from imrisk.schemas.transport.health import HealthPublisher


def _series(n, rss, cache, blocks):
    trace = [{"router": 150.0, **{k: rss(i) for k in SERVICES}} for i in range(n)]
    beats = [{k: {"cache_mib": cache(i), "heap_blocks": blocks(i)} for k in SERVICES} for i in range(n)]
    return trace, beats


def test_flat_memory_with_one_peak_at_the_end_is_no_growth():
    trace, beats = _series(60, lambda i: 300.0 + (90.0 if i == 58 else 0.0), lambda i: 64.0, lambda i: 800_000)
    g = second_half(trace, beats, 120_000)
    assert set(g) == set(SERVICES)
    assert all(v["rss_mib"] == 0.0 and v["heap_blocks"] == 0 for v in g.values())


def test_growth_is_split_into_caches_and_the_rest_and_heap_blocks_per_1000_interactions():
    # resident +1 MiB a second, of it the caches +0.5; the heap +10 blocks a second
    trace, beats = _series(60, lambda i: 200.0 + i, lambda i: 0.5 * i, lambda i: 500_000 + 10 * i)
    g = second_half(trace, beats, 120_000)["predictor"]
    span = (60 - 1 - W // 2) - 30  # median of the last W samples minus that of the W around half-way
    assert g["rss_mib"] == span and g["cache_mib"] == 0.5 * span
    assert g["beyond_caches_mib"] == 0.5 * span and g["cache_mib_end"] == 29.5
    assert g["heap_blocks"] == 10 * span and g["heap_blocks_per_1000"] == round(1000 * 10 * span / 60_000, 1)


def test_too_few_samples_give_no_figures_and_a_missing_heap_count_drops_that_service():
    assert second_half(*_series(3, lambda i: 1.0, lambda i: 0.0, lambda i: 1), 100) == {}
    trace, beats = _series(20, lambda i: 1.0, lambda i: 0.0, lambda i: 1)
    beats[5]["recorder"]["heap_blocks"] = None  # a service that sent no beat yet
    assert set(second_half(trace, beats, 100)) == {"predictor"}


def test_a_health_beat_carries_the_python_heaps_blocks():
    with Bus.open(BusConfig(), component="t-health") as bus:
        snap = HealthPublisher(bus, "t-health", dict).snapshot()
    assert isinstance(snap["heap_blocks"], int) and snap["heap_blocks"] > 1000
