"""SigmaHistogram: exact bins, a smoothed empirical CDF, bounded memory, exact snapshots."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from imrisk.consumers.core.sigma_histogram import HI_EXP, LO_EXP, N_BINS, SUB, SigmaHistogram
from model_support import S_EQ8, eq8_sigmas


def _filled(rows) -> SigmaHistogram:
    h = SigmaHistogram()
    for r in rows:
        h.add([float(v) for v in r])
    return h


def test_empty_histogram_answers_one_half():
    h = SigmaHistogram()
    assert h.cdf(0, 0.01) == 0.5 and h.max_cdf([0.01] * 6) == 0.5


def test_cdf_is_the_smoothed_empirical_cdf_up_to_interpolation_in_a_bin():
    rows = eq8_sigmas(3000, seed=1)
    h = _filled(rows)
    n = len(rows)
    for q in eq8_sigmas(200, seed=2):
        for k in range(6):
            exact = ((rows[:, k] < q[k]).sum() + 1) / (n + 2)
            assert h.cdf(k, float(q[k])) == pytest.approx(exact, abs=0.01)
        assert h.max_cdf(list(q)) == max(h.cdf(k, float(q[k])) for k in range(6))


def test_cdf_is_monotone_and_inside_zero_one():
    h = _filled(eq8_sigmas(500, seed=3))
    xs = np.geomspace(1e-8, 100.0, 2000)
    for k in (0, 5):
        f = [h.cdf(k, float(x)) for x in xs]
        assert all(a <= b for a, b in zip(f, f[1:]))
        assert 0.0 < f[0] and f[-1] < 1.0


def test_bins_are_octaves_split_in_sub_equal_parts_exactly():
    h = SigmaHistogram()
    for x in (2.0**-9, 2.0**-9 * (1 + 1 / SUB), 0.0, 2.0**HI_EXP, 2.0 ** (LO_EXP - 1)):
        h.add([x] * 6)
    counts = h._counts[0]
    first = 1 + (-9 - LO_EXP) * SUB  # 2**-9 = 0.5 * 2**-8: octave e = -8, first sub-bin
    assert counts[first] == 1 and counts[first + 1] == 1  # (1 + 1/SUB) * 2**-9 starts the second sub-bin
    assert counts[0] == 2 and counts[N_BINS - 1] == 1  # 0 and below 2**LO_EXP; 2**HI_EXP overflows
    assert sum(counts) == h.n == 5 and len(counts) == N_BINS


def test_memory_does_not_grow_with_the_number_of_values():
    h = _filled(eq8_sigmas(5000, seed=4) * 1000)  # most in the overflow bin
    assert all(len(c) == N_BINS for c in h._counts)
    assert h.cdf(0, 1e6) < 1.0 and h.n == 5000


def test_snapshot_and_pickle_round_trips_are_exact():
    h = _filled(np.vstack([eq8_sigmas(700, seed=5), np.zeros((3, 6)), S_EQ8 * 1e4]))
    r = SigmaHistogram.from_state(json.loads(json.dumps(h.to_state())))
    p = pickle.loads(pickle.dumps(h))
    for q in eq8_sigmas(100, seed=6):
        assert r.max_cdf(list(q)) == h.max_cdf(list(q)) == p.max_cdf(list(q))
    assert r == h == p


@pytest.mark.parametrize("change", [
    lambda s: s.update(sub=16),
    lambda s: s.update(n=s["n"] + 1),
    lambda s: s["counts"].pop(),
    lambda s: s["counts"][0].update({str(N_BINS): 1}),
    lambda s: s["counts"][0].update({"3": 0}),
])
def test_snapshot_rejects_a_foreign_or_inconsistent_state(change):
    st = _filled(eq8_sigmas(50, seed=7)).to_state()
    change(st)
    with pytest.raises(ValueError, match="sigma histogram"):
        SigmaHistogram.from_state(st)
