"""Decision support (paper 5.3)."""

from __future__ import annotations

import pytest

from imrisk.schemas.errors import ImriskError
from imrisk.consumers.core.decision import CostPolicy, PolicyError, rank_alternatives

POLICY = CostPolicy(consequence_cost=1000.0, proceed_below=0.2, abort_above=0.6)


@pytest.mark.parametrize(
    "p_failure, expected",
    [(0.0, "proceed"), (0.1999, "proceed"), (0.2, "re-observe"), (0.4, "re-observe"), (0.6, "re-observe"), (0.6001, "abort"), (1.0, "abort")],
)
def test_thresholds_on_p_failure(p_failure, expected):
    d = POLICY.decide(p_failure)
    assert d.recommendation == expected
    assert d.expected_cost == pytest.approx(p_failure * 1000.0)
    assert d.p_failure == p_failure


def test_ood_overrides_the_probability():
    for p in (0.01, 0.9):
        d = POLICY.decide(p, ood_flag=True)
        assert d.recommendation == "re-observe" and "OOD" in d.reason
        assert d.expected_cost == pytest.approx(p * 1000.0)


def test_untrained_means_re_observe_without_a_cost():
    d = POLICY.decide(None)
    assert (d.recommendation, d.expected_cost) == ("re-observe", None)
    assert "untrained" in d.reason


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(consequence_cost=-1.0, proceed_below=0.2, abort_above=0.6), "consequence_cost"),
        (dict(consequence_cost=float("inf"), proceed_below=0.2, abort_above=0.6), "consequence_cost"),
        (dict(consequence_cost=1.0, proceed_below=-0.1, abort_above=0.6), "proceed_below"),
        (dict(consequence_cost=1.0, proceed_below=0.2, abort_above=1.5), "abort_above"),
        (dict(consequence_cost=1.0, proceed_below=0.7, abort_above=0.6), "proceed_below"),
        (dict(consequence_cost=1.0, proceed_below=float("nan"), abort_above=0.6), "proceed_below"),
    ],
)
def test_invalid_policy_names_field_and_value(kwargs, field):
    with pytest.raises(PolicyError) as e:
        CostPolicy(**kwargs)
    assert e.value.field == field
    assert f"{field}={kwargs[field]!r}" in str(e.value)
    assert isinstance(e.value, ImriskError)
    assert isinstance(e.value, ValueError)


def test_equal_thresholds_are_allowed():
    p = CostPolicy(1.0, 0.5, 0.5)
    assert [p.decide(x).recommendation for x in (0.49, 0.5, 0.51)] == ["proceed", "re-observe", "abort"]


def test_bad_p_failure_is_refused():
    with pytest.raises(PolicyError, match="p_failure=1.2"):
        POLICY.decide(1.2)


def test_rank_alternatives_by_p_success_ties_stable_none_last():
    alts = [("a", 0.5), ("b", 0.9), ("c", None), ("d", 0.5), ("e", 0.1), ("f", None), ("g", 0.9)]
    assert rank_alternatives(alts) == [("b", 0.9), ("g", 0.9), ("a", 0.5), ("d", 0.5), ("e", 0.1), ("c", None), ("f", None)]
    assert rank_alternatives([]) == []


def test_rank_alternatives_refuses_bad_probability():
    with pytest.raises(PolicyError, match="p_success\\['x'\\]=2"):
        rank_alternatives([("x", 2)])
