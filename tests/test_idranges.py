"""IdRanges: a set of ints as sorted disjoint ranges, merged when they touch."""

from __future__ import annotations

import random

import pytest

from imrisk.consumers.core.idranges import IdRanges


def test_consecutive_ids_stay_one_range():
    r = IdRanges()
    for i in range(1, 10_001):
        r.add(i)
    assert r.ranges() == [(1, 10_000)] and len(r) == 10_000
    assert 1 in r and 10_000 in r and 0 not in r and 10_001 not in r


def test_adding_merges_left_right_and_fills_gaps():
    r = IdRanges()
    for i in (5, 7, 3):
        r.add(i)
    assert r.ranges() == [(3, 3), (5, 5), (7, 7)]
    r.add(6)  # joins both neighbours
    assert r.ranges() == [(3, 3), (5, 7)]
    r.add(2)  # extends a range to the left
    r.add(8)  # and one to the right
    assert r.ranges() == [(2, 3), (5, 8)]
    r.add(4)
    assert r.ranges() == [(2, 8)]
    r.add(5)  # already in: nothing changes
    assert r.ranges() == [(2, 8)] and len(r) == 7
    assert list(r) == list(range(2, 9))


def test_negative_and_zero_ids():
    r = IdRanges()
    for i in (0, -1, 2):
        r.add(i)
    assert r.ranges() == [(-1, 0), (2, 2)] and -1 in r and 1 not in r and -2 not in r


@pytest.mark.parametrize("seed", range(20))
def test_random_add_orders_agree_with_a_set(seed):
    rng = random.Random(seed)
    n = rng.choice([10, 50, 300])
    ids = [rng.randrange(-5, n) for _ in range(rng.randrange(1, 2 * n))]
    if seed % 2:  # mostly consecutive, a little shuffled: the missions' pattern
        ids = list(range(n))
        for _ in range(n // 3):
            a, b = rng.randrange(n), rng.randrange(n)
            ids[a], ids[b] = ids[b], ids[a]
        ids = ids[: rng.randrange(1, n + 1)]
    r, s = IdRanges(), set()
    for i in ids:
        r.add(i)
        s.add(i)
        assert i in r
    assert [i for i in range(-10, n + 10) if i in r] == sorted(s) == list(r)
    assert len(r) == len(s)
    rs = r.ranges()
    assert all(lo <= hi for lo, hi in rs)
    assert all(h + 1 < lo for (_, h), (lo, _) in zip(rs, rs[1:]))  # disjoint, not even touching
