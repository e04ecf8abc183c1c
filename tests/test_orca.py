"""The onboard velocity filter (onboard.orca): RVO2's linear programs and ORCA half-planes,
and the unicycle tracking of the chosen velocity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from onboard import orca
from sim.unicycle import State, step
from tests.strategies import angle

speed = st.floats(min_value=0.0, max_value=1.0)


def half_plane(px: float, py: float, dx: float, dy: float) -> orca.Line:
    """A half-plane record (orca.Line) from its point and direction."""
    return orca.Line(px, py, dx, dy)


def peer_at(x: float, y: float, vx: float, vy: float) -> orca.Line:
    """A peer's record (orca.Line) at (x, y) [m] flying (vx, vy) [m/s]."""
    return orca.Line(x=x, y=y, vx=vx, vy=vy)


small = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)
vec = st.tuples(small, small)


def test_no_constraint_gives_the_preferred_velocity_clipped_to_the_speed_disc() -> None:
    assert orca.solve([], 0.5, (0.3, 0.1)) == (0.3, 0.1)
    v = orca.solve([], 0.5, (3.0, 4.0))
    assert v == pytest.approx((0.3, 0.4))


def test_one_half_plane_projects_the_preferred_velocity_onto_its_boundary() -> None:
    # permitted side: left of the direction (0, 1) through (0.1, 0), i.e. x <= 0.1
    line = half_plane(0.1, 0.0, 0.0, 1.0)
    assert orca.solve([line], 1.0, (0.5, 0.2)) == pytest.approx((0.1, 0.2))
    assert orca.solve([line], 1.0, (-0.5, 0.2)) == pytest.approx((-0.5, 0.2))  # inside


def test_infeasible_half_planes_minimise_the_largest_violation() -> None:
    # x <= -0.5 and x >= 0.5 cannot both hold: linearProgram3 splits the difference
    lines = [half_plane(-0.5, 0.0, 0.0, 1.0), half_plane(0.5, 0.0, 0.0, -1.0)]
    v = orca.solve(lines, 1.0, (0.9, 0.0))
    assert v[0] == pytest.approx(0.0, abs=1e-9)


@settings(max_examples=300)
@given(st.lists(st.tuples(vec, angle), min_size=1, max_size=8), vec)
def test_solution_is_inside_the_disc_and_every_half_plane_when_feasible(
    raw: list[tuple[tuple[float, float], float]], pref: tuple[float, float]
) -> None:
    lines = [half_plane(p[0], p[1], math.cos(a), math.sin(a)) for p, a in raw]
    fail, v = orca.linear_program2(lines, 1.0, pref, False)
    assert math.hypot(*v) <= 1.0 + 1e-9
    if fail == len(lines):
        assert orca.satisfies(lines, v, tol=1e-6)
    else:
        v3 = orca.linear_program3(lines, fail, 1.0, v)
        assert math.hypot(*v3) <= 1.0 + 1e-6


def test_head_on_pair_each_takes_half_and_passes_to_its_right() -> None:
    # a at the origin flying north, b 2 m north flying south; radius 0.8 m, horizon 2 s
    va, vb = (0.5, 0.0), (-0.5, 0.0)
    [la] = orca.orca_lines([peer_at(2.0, 0.0, *vb)], (0.0, 0.0), va, 0.8, 2.0, 0.1)
    [lb] = orca.orca_lines([peer_at(0.0, 0.0, *va)], (2.0, 0.0), vb, 0.8, 2.0, 0.1)
    a = orca.solve([la], 0.5, orca.rotate(va, math.radians(30.0)))
    b = orca.solve([lb], 0.5, orca.rotate(vb, math.radians(30.0)))
    assert orca.satisfies([la], a, 1e-9) and orca.satisfies([lb], b, 1e-9)
    assert a[1] > 0.0 > b[1]  # a veers east (its right), b west (its right): they pass
    # the pair keeps the radius for the horizon at the chosen velocities
    assert not orca.in_obstacle(a, [peer_at(2.0, 0.0, *b)], (0.0, 0.0), 0.8 - 1e-6, 2.0)


@given(vec, vec, st.floats(min_value=0.85, max_value=3.0), angle)
def test_ray_speed_satisfies_the_half_planes_when_a_speed_on_the_ray_can(
    peer_v: tuple[float, float], own_v: tuple[float, float], dist: float, bearing: float
) -> None:
    peer = (dist * math.cos(bearing), dist * math.sin(bearing), *peer_v)
    [line] = orca.orca_lines([peer_at(*peer)], (0.0, 0.0), own_v, 0.8, 2.0, 0.1)
    for heading in (0.0, 1.0, 2.5, -2.0):
        s = orca.ray_speed([line], heading, 0.5, 0.5)
        assert 0.0 <= s <= 0.5
        ok = [
            orca.satisfies([line], (k / 50 * math.cos(heading), k / 50 * math.sin(heading)))
            for k in range(26)
        ]
        if any(ok):
            v = (s * math.cos(heading), s * math.sin(heading))
            assert orca.satisfies([line], v, tol=1e-9)


@given(angle, angle, st.floats(min_value=0.05, max_value=0.5))
def test_track_flies_a_velocity_the_unicycle_reaches_next_period(
    psi: float, want: float, v: float
) -> None:
    heading, s = orca.track([], (v * math.cos(want), v * math.sin(want)), psi, 0.5, 3.0, 0.1, psi)
    nxt = step(State(0.0, 0.0, psi, 0.0), heading, s, 0.1, 3.0)
    err = abs(math.remainder(want - psi, 2.0 * math.pi))
    assume(abs(err - math.pi) > 1e-6)  # exactly behind: either way round
    # heading turned by at most 0.3 rad towards `want`; speed = projection (0 if > 90 deg off)
    assert abs(math.remainder(nxt.psi - psi, 2.0 * math.pi)) <= 0.3 + 1e-9
    assert s == pytest.approx(max(0.0, v * math.cos(want - nxt.psi)), abs=1e-9)


peer = st.tuples(small, small, small, small)  # (x, y, vx, vy) [m, m/s]


@settings(max_examples=300)
@given(peer, vec, st.floats(min_value=0.05, max_value=2.0), vec, vec, st.sampled_from([0.8, 1.3]))
def test_velocities_in_both_half_planes_keep_the_radius_for_the_horizon(
    b: tuple[float, float, float, float],
    va: tuple[float, float],
    gap: float,
    pref_a: tuple[float, float],
    pref_b: tuple[float, float],
    radius: float,
) -> None:
    """ORCA's reciprocity: a at the origin, b beyond the radius; each takes a velocity in
    its own half-plane of the other, and the pair keeps the radius for the horizon."""
    d = math.hypot(b[0], b[1])
    assume(d > 1e-3)
    scale = (radius + gap) / d  # b placed `gap` beyond the radius
    bx, by, vb = b[0] * scale, b[1] * scale, (b[2], b[3])
    [la] = orca.orca_lines([peer_at(bx, by, *vb)], (0.0, 0.0), va, radius, 2.0, 0.1)
    [lb] = orca.orca_lines([peer_at(0.0, 0.0, *va)], (bx, by), vb, radius, 2.0, 0.1)
    for line in (la, lb):
        assert math.hypot(line.dx, line.dy) == pytest.approx(1.0)
    a_new = orca.solve([la], 3.0, pref_a)
    b_new = orca.solve([lb], 3.0, pref_b)
    assume(orca.satisfies([la], a_new, 1e-12) and orca.satisfies([lb], b_new, 1e-12))
    assert not orca.in_obstacle(a_new, [peer_at(bx, by, *b_new)], (0.0, 0.0), radius - 1e-6, 2.0)


def plain_ray_speed(lines: list[orca.Line], heading: float, s_pref: float, v_max: float) -> float:
    """ray_speed as its docstring reads it, one speed and one half-plane at a time."""
    c = (math.cos(heading), math.sin(heading))
    ab = [
        (dx * c[1] - dy * c[0], dx * py - dy * px) for px, py, dx, dy in map(orca.Line.plane, lines)
    ]
    lo = max([0.0] + [b / a for a, b in ab if a > 1e-12])
    hi = min([v_max] + [b / a for a, b in ab if a < -1e-12])
    if lo <= hi and not any(b > 0.0 for a, b in ab if -1e-12 <= a <= 1e-12):
        return min(max(s_pref, lo), hi)
    best_s, best_v = 0.0, math.inf
    for k in range(21):
        s = v_max * k / 20
        worst = max(b - s * a for a, b in ab)
        if worst < best_v - 1e-12:
            best_s, best_v = s, worst
    return best_s


@settings(max_examples=300)
@given(st.lists(st.tuples(vec, angle), min_size=1, max_size=16), angle, speed)
def test_ray_speed_is_the_plain_sampled_minimum_bit_for_bit(
    raw: list[tuple[tuple[float, float], float]], heading: float, s_pref: float
) -> None:
    """ray_speed's loop without min/max calls and its numpy samples (the infeasible case)
    give the floats of the plain computation."""
    lines = [half_plane(p[0], p[1], math.cos(a), math.sin(a)) for p, a in raw]
    for v_max in (0.5, 1.0):
        s = orca.ray_speed(lines, heading, min(s_pref, v_max), v_max)
        assert repr(s) == repr(plain_ray_speed(lines, heading, min(s_pref, v_max), v_max))


def largest_violation(lines: list[orca.Line], v: tuple[float, float]) -> float:
    """[m/s] How far ``v`` lies outside the half-plane it violates most (<= 0: inside all)."""
    return max(
        dx * (py - v[1]) - dy * (px - v[0]) for px, py, dx, dy in map(orca.Line.plane, lines)
    )


@settings(max_examples=300)
@given(
    st.lists(peer, min_size=2, max_size=12),
    st.lists(st.tuples(vec, angle, st.sampled_from([0, 1, 2])), max_size=4),
    vec,
    vec,
)
def test_linear_program3_minimises_the_largest_violation(
    near: list[tuple[float, float, float, float]],
    raw: list[tuple[tuple[float, float], float, int]],
    own_v: tuple[float, float],
    pref: tuple[float, float],
) -> None:
    """Where the half-planes do not intersect inside the disc, no velocity in the disc
    violates the worst of them less than linear_program3's: in crowds (the filter's
    half-planes, mostly infeasible) and with parallel and anti-parallel lines."""
    lines = orca.orca_lines(
        [peer_at(x, y, 0.5 * vx, 0.5 * vy) for x, y, vx, vy in near],
        (0.0, 0.0),
        (0.5 * own_v[0], 0.5 * own_v[1]),
        0.8,
        2.0,
        0.1,
    )
    for p, a, twin in raw:
        lines.append(half_plane(p[0], p[1], math.cos(a), math.sin(a)))
        if twin:  # a parallel line (1: same direction, 2: opposite) elsewhere
            sign = 1.0 if twin == 1 else -1.0
            lines.append(half_plane(p[0] + 0.3, p[1] - 0.2, sign * math.cos(a), sign * math.sin(a)))
    v_max = 0.5
    fail, v = orca.linear_program2(lines, v_max, pref, False)
    assume(fail < len(lines))
    best = orca.linear_program3(lines, fail, v_max, v)
    assert math.hypot(*best) <= v_max + 1e-9
    worst = largest_violation(lines, best)
    n = 40  # a polar grid over the disc
    for i in range(n + 1):
        for j in range(4 * n):
            s, a = v_max * i / n, 2.0 * math.pi * j / (4 * n)
            assert worst <= largest_violation(lines, (s * math.cos(a), s * math.sin(a))) + 1e-9


def _in_obstacle_clamped(
    v: tuple[float, float], near: list[orca.Line], own: tuple[float, float], r: float, tau: float
) -> bool:
    """in_obstacle as it was written, with t clamped to [0, tau] (the oracle of its
    branch on closing and receding peers)."""
    for q in near:
        px, py = q.x - own[0], q.y - own[1]
        wx, wy = v[0] - q.vx, v[1] - q.vy
        ww = wx * wx + wy * wy
        t = (px * wx + py * wy) / ww if ww > 1e-12 else 0.0
        t = tau if t > tau else 0.0 if t < 0.0 else t
        dx, dy = px - wx * t, py - wy * t
        if dx * dx + dy * dy < r * r:
            return True
    return False


def test_in_obstacle_is_the_clamped_closest_approach() -> None:
    """Closing, receding, at rest relative to each other, inside the radius already, at
    the horizon, and NaN or infinite velocities: the same answer as the clamped form."""
    rng = np.random.default_rng(11)
    special = [0.0, -0.0, 1e-7, 0.8, math.nan, math.inf, -math.inf]
    for k in range(20000):
        x, y, vx, vy, qvx, qvy = rng.uniform(-3.0, 3.0, 6)
        if k % 5 == 0:  # relative velocities at rest, tiny or not numbers
            qvx, qvy = vx + rng.choice(special), vy + rng.choice(special)
        peer = orca.Line(x=float(x), y=float(y), vx=float(qvx), vy=float(qvy))
        v = (float(vx), float(vy))
        args = ([peer], (0.0, 0.0), 0.8, 2.0)
        assert orca.in_obstacle(v, *args) == _in_obstacle_clamped(v, *args), (v, x, y, qvx, qvy)
