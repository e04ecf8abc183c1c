"""Stochastic patrol, eqs 4-8, with the paper's numbers (Tables 2 and 3)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from patrol.wire import scenario
from planner import roulette
from tests.strategies import unit_draw, weights


def test_table2_initial_weights_are_one_over_n() -> None:
    sc = scenario.load("paper")
    sectors = sc.sectors()
    assert len(sectors) == 8  # 3x3 grid minus the base (centre cell)
    assert (3.0, 3.0) not in sectors  # the base cell centre is excluded
    assert sc.initial_weights() == pytest.approx([0.125] * 8, abs=1e-12)  # eq 4, Table 2


def test_table3_after_selecting_sector_1() -> None:
    w0 = [0.125] * 8
    sel = roulette.roulette(w0, 0.05)  # w < 0.125: the first sector (row 1, column 1)
    assert sel == 0
    w1 = roulette.update(w0, sel)
    assert w1[0] == 0.0  # eq 6
    assert [round(w, 4) for w in w1[1:]] == [0.1429] * 7  # eq 5, Table 3
    assert math.fsum(w1) == pytest.approx(1.0, abs=1e-12)  # eqs 9-14


@pytest.mark.parametrize(
    ("w", "expected"), [(0.0, 0), (0.1249, 0), (0.125, 1), (0.3, 2), (0.999, 7)]
)
def test_roulette_sums_until_the_sum_exceeds_w(w: float, expected: int) -> None:
    assert roulette.roulette([0.125] * 8, w) == expected


def test_roulette_skips_zero_weights_and_rejects_bad_draws() -> None:
    assert roulette.roulette([0.0, 0.5, 0.0, 0.5], 0.0) == 1
    assert roulette.roulette([0.0, 0.5, 0.0, 0.5], 0.6) == 3
    with pytest.raises(ValueError):
        roulette.roulette([1.0], 1.0)
    with pytest.raises(ValueError):
        roulette.roulette([1.0], -0.1)


def test_team_rule_excludes_own_and_assigned_sectors() -> None:
    mask = roulette.eligible_for(5, own=1, others=[3, None])
    assert mask == [True, False, True, False, True]
    # eligible draw is proportional to the eligible weights: w scales their total
    w = [0.2] * 5
    picks = {roulette.roulette(w, x / 100, mask) for x in range(100)}
    assert picks == {0, 2, 4}


def test_team_rule_never_empties_the_choice() -> None:
    # two sectors, two UAVs: only the own sector is excluded
    assert roulette.eligible_for(2, own=0, others=[1]) == [False, True]


def test_all_eligible_weight_zero_falls_back_to_uniform() -> None:
    w = [0.0, 0.0, 1.0]
    mask = [True, True, False]
    assert roulette.roulette(w, 0.2, mask) == 0
    assert roulette.roulette(w, 0.7, mask) == 1


@given(weights(), st.lists(unit_draw, min_size=1, max_size=60))
def test_weights_stay_nonnegative_and_sum_to_one(w0: list[float], draws: list[float]) -> None:
    w = w0
    own: int | None = None
    other: int | None = None
    for d in draws:
        sel, w = roulette.draw(w, d, own, [other])
        assert sel != own or len(w) == 1
        assert all(x >= 0.0 for x in w)
        assert abs(math.fsum(w) - 1.0) <= 1e-9  # eq 14, never renormalised
        assert w[sel] == 0.0 or len(w) == 1  # eq 6
        own, other = other, sel  # two UAVs taking turns


@given(weights(min_size=3), unit_draw)
def test_update_is_exactly_eqs_5_and_6(w0: list[float], d: float) -> None:
    sel = roulette.roulette(w0, d)
    w1 = roulette.update(w0, sel)
    n = len(w0)
    for i in range(n):
        expected = 0.0 if i == sel else w0[i] + w0[sel] / (n - 1)
        assert w1[i] == pytest.approx(expected, abs=1e-15)
