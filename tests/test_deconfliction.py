"""Deconfliction geometry, eqs 23-31, and the cases the paper leaves open."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from planner import deconfliction as dc
from tests import strategies
from tests.strategies import point, radius


def test_phantoms_eqs_23_to_26() -> None:
    p, p_wp = dc.phantom((0.0, 0.0), (4.0, 0.0), r_a=1.0)  # type: ignore[misc]
    assert p == pytest.approx((-1.0, 0.0))  # eq 23: r_a behind the UAV
    assert p_wp == pytest.approx((5.0, 0.0))  # eq 25: r_a beyond the waypoint
    assert dc.phantom((1.0, 1.0), (1.0, 1.0), 1.0) is None  # ||r_wp - r|| = 0: undefined


def test_intersection_eqs_27_28_perpendicular() -> None:
    r_int = dc.intersect((0.0, 0.0), (4.0, 0.0), (2.0, -2.0), (2.0, 2.0), r_a=1.0)
    assert r_int == pytest.approx((2.0, 0.0))


def test_intersection_uses_p2_and_translates_back() -> None:
    # UAV 1 away from the origin and at an angle: with eq 27 as printed (p_1 in the slope)
    # or without eq 28's missing translation by r_1 this would not come out at (3, 3).
    r_int = dc.intersect((1.0, 1.0), (5.0, 5.0), (5.0, 1.0), (1.0, 5.0), r_a=0.5)
    assert r_int == pytest.approx((3.0, 3.0))
    r_int = dc.intersect((-3.0, 7.0), (1.0, 7.0), (0.0, 10.0), (-1.0, 4.0), r_a=0.5)
    assert r_int is not None
    # the point lies on both lines
    assert r_int[1] == pytest.approx(7.0)
    t = (r_int[0] - 0.0) / (-1.0 - 0.0)
    assert r_int[1] == pytest.approx(10.0 + t * (4.0 - 10.0))


def test_phantom_extension_catches_a_near_miss_at_the_ends() -> None:
    # path 2 stops 0.5 m short of path 1; with r_a = 1 the phantom waypoint reaches across
    assert dc.intersect((0.0, 0.0), (4.0, 0.0), (2.0, -3.0), (2.0, -0.5), r_a=1.0) == pytest.approx(
        (2.0, 0.0)
    )
    assert dc.intersect((0.0, 0.0), (4.0, 0.0), (2.0, -3.0), (2.0, -1.5), r_a=1.0) is None


def test_head_on_and_parallel_paths_never_intersect_in_the_paper() -> None:
    # the paper's open case: collinear head-on segments give no intersection (eq 27 divides by 0)
    assert dc.intersect((0.0, 0.0), (10.0, 0.0), (10.0, 0.0), (0.0, 0.0), 1.0) is None
    assert dc.intersect((0.0, 0.0), (10.0, 0.0), (0.0, 0.5), (10.0, 0.5), 1.0) is None


def test_closest_point_of_approach_detects_head_on() -> None:
    apr = dc.straight_cpa((0.0, 0.0), (10.0, 0.0), 0.5, (10.0, 0.0), (0.0, 0.0), 0.5, r_a=1.0)
    assert apr.sep == pytest.approx(0.0, abs=1e-9)
    assert apr.t == pytest.approx(10.0)
    # far apart in time: same crossing point, no conflict
    apr = dc.straight_cpa((0.0, 0.0), (4.0, 0.0), 0.5, (2.0, -20.0), (2.0, 2.0), 0.5, r_a=1.0)
    assert apr.sep > 1.0


def test_leader_is_nearer_the_intersection_eq_29_and_ties_go_to_the_smaller_id() -> None:
    r_int = (0.0, 0.0)
    assert dc.choose_leader(("a", "b"), ((1.0, 0.0), (0.0, 2.0)), r_int) == ("a", "b")
    assert dc.choose_leader(("a", "b"), ((3.0, 0.0), (0.0, 2.0)), r_int) == ("b", "a")
    assert dc.choose_leader(("b", "a"), ((1.0, 0.0), (0.0, 1.0)), r_int, 1e-6) == ("a", "b")


def test_tangent_point_eqs_30_31() -> None:
    r_l, wp_l, r_f = (0.0, 0.0), (5.0, 0.0), (0.0, -2.0)  # leader flies north, follower west of it
    tp = dc.tangent_point(r_l, wp_l, r_f, r_a=1.0, clamp=False, keep_right=False)
    assert tp is not None
    assert math.dist(tp, r_l) == pytest.approx(1.0)
    phi_t = math.acos(1.0 / 2.0)  # eq 31
    phi_fl = math.atan2(-2.0, 0.0)
    assert tp == pytest.approx((math.cos(phi_fl - phi_t), math.sin(phi_fl - phi_t)))  # aft: x < 0
    assert tp[0] < 0.0
    # the follower's line of sight to the tangent point touches the circle (tangent)
    v = (tp[0] - r_f[0], tp[1] - r_f[1])
    assert v[0] * tp[0] + v[1] * tp[1] == pytest.approx(0.0, abs=1e-12)


def test_arccos_undefined_inside_r_a_paper_vs_clamped() -> None:
    assert dc.tangent_phi_t(0.5, 1.0, clamp=False) is None
    assert dc.tangent_phi_t(0.5, 1.0, clamp=True) == 0.0
    tp = dc.tangent_point((0.0, 0.0), (5.0, 0.0), (0.0, -0.5), 1.0, clamp=True, keep_right=True)
    assert tp == pytest.approx((0.0, -1.0))  # straight away from the leader, at r_a


def test_head_on_tangent_point_keeps_right() -> None:
    # leader at the origin flying north at the follower, which flies south
    tp = dc.tangent_point((0.0, 0.0), (10.0, 0.0), (5.0, 0.0), 1.0, clamp=True, keep_right=True)
    assert tp is not None
    # follower heads south; its right is west (-y)
    assert tp[1] < 0.0


@given(point, point, point, radius)
def test_follower_target_is_at_r_a_from_the_leader_and_aft(
    r_l: tuple, wp_l: tuple, r_f: tuple, r_a: float
) -> None:
    assume(math.dist(r_l, wp_l) > 1e-3 and math.dist(r_l, r_f) > 1e-3)
    tp = dc.tangent_point(r_l, wp_l, r_f, r_a, clamp=True, keep_right=True)
    assert tp is not None
    assert math.dist(tp, r_l) == pytest.approx(r_a, rel=1e-9)
    # aft: no further forward along the leader's path than the other tangent point
    fwd = (wp_l[0] - r_l[0], wp_l[1] - r_l[1])
    rel = (r_f[0] - r_l[0], r_f[1] - r_l[1])
    phi_fl = math.atan2(rel[1], rel[0])
    phi_t = dc.tangent_phi_t(math.hypot(*rel), r_a, clamp=True)
    assert phi_t is not None
    along = [
        r_a * (math.cos(phi_fl + s * phi_t) * fwd[0] + math.sin(phi_fl + s * phi_t) * fwd[1])
        for s in (1.0, -1.0)
    ]
    mine = (tp[0] - r_l[0]) * fwd[0] + (tp[1] - r_l[1]) * fwd[1]
    assert mine <= min(along) + 1e-9 * r_a * math.hypot(*fwd)


def test_release_tests() -> None:
    # follower crossed the leader's path (the x axis)
    assert dc.crossed_path((0.0, 0.0), (5.0, 0.0), (2.0, -2.0), (2.1, 0.1))
    assert not dc.crossed_path((0.0, 0.0), (5.0, 0.0), (2.0, -2.0), (2.1, -0.1))
    # leader passed the intersection
    assert dc.passed_point((2.1, 0.0), (1.0, 0.0), (2.0, 0.0))
    assert not dc.passed_point((1.9, 0.0), (1.0, 0.0), (2.0, 0.0))


@given(point, point, point)
def test_safe_heading_keeps_out_of_the_leader_circle(r_f: tuple, r_l: tuple, aim: tuple) -> None:
    assume(math.dist(r_f, r_l) > 1.2 and math.dist(aim, r_f) > 1e-3)
    v_l = (0.5 * (aim[0] - r_l[0]) / max(1e-9, math.dist(aim, r_l)), 0.0)
    desired = math.atan2(r_l[1] - r_f[1], r_l[0] - r_f[0])  # straight at the leader
    psi = dc.safe_heading(r_f, 0.5, desired, r_l, v_l, radius=1.0, horizon=10.0)
    vr = (0.5 * math.cos(psi) - v_l[0], 0.5 * math.sin(psi) - v_l[1])
    rel = (r_l[0] - r_f[0], r_l[1] - r_f[1])
    apr = dc.closest_approach((0.0, 0.0), vr, rel, (0.0, 0.0), 10.0)
    assert apr.sep >= 1.0 - 1e-6


speed = st.one_of(st.just(0.0), st.floats(min_value=0.01, max_value=5.0))


@given(strategies.point, strategies.point, speed, strategies.point, strategies.point, speed)
@settings(max_examples=1000)
def test_straight_cpa_is_the_readable_cpa_bit_for_bit(
    r1: tuple, wp1: tuple, s1: float, r2: tuple, wp2: tuple, s2: float
) -> None:
    """straight_cpa is written out for speed; it must equal the readable composition."""
    r_a = 1.0
    t1 = math.hypot(wp1[0] - r1[0], wp1[1] - r1[1]) / s1 if s1 > 0 else 0.0
    t2 = math.hypot(wp2[0] - r2[0], wp2[1] - r2[1]) / s2 if s2 > 0 else 0.0
    horizon = min(t1, t2) + r_a / max(s1, s2, 1e-9)
    readable = dc.closest_approach(
        r1, dc.velocity_to(r1, wp1, s1), r2, dc.velocity_to(r2, wp2, s2), horizon
    )
    assert dc.straight_cpa(r1, wp1, s1, r2, wp2, s2, r_a) == readable
