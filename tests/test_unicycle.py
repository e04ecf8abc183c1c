"""Unicycle kinematics, eqs 1-3."""

from __future__ import annotations

import math

import pytest

from patrol.geometry import beyond, next_heading, wrap
from sim.unicycle import State, step


def test_constant_speed_straight_line_eqs_1_2() -> None:
    s = State(0.0, 0.0, 0.0, 0.0)
    for _ in range(10):
        s = step(s, math.pi / 2, 0.5, 0.1, None)  # head east at 0.5 m/s
    assert s.x == pytest.approx(0.0, abs=1e-12)
    assert s.y == pytest.approx(0.5, abs=1e-12)
    assert s.v == 0.5


def test_instantaneous_heading_is_the_papers_assumption() -> None:
    s = step(State(0.0, 0.0, 0.0, 0.5), math.pi, 0.5, 0.1, None)
    assert s.psi == pytest.approx(math.pi)
    assert s.x == pytest.approx(-0.05)


def test_turn_rate_limit_eq_3() -> None:
    s = State(0.0, 0.0, 0.0, 0.5)
    s = step(s, math.pi / 2, 0.5, 0.1, turn_rate=1.0)  # |u| <= 1 rad/s
    assert s.psi == pytest.approx(0.1)
    # turns the short way across +-pi
    s = step(State(0.0, 0.0, 3.0, 0.5), -3.0, 0.5, 0.1, turn_rate=1.0)
    assert s.psi == pytest.approx(wrap(3.1))


def test_hover_with_zero_speed() -> None:
    s = step(State(1.0, 2.0, 0.3, 0.5), 1.0, 0.0, 0.1, None)
    assert (s.x, s.y) == (1.0, 2.0)


def test_wrap() -> None:
    assert wrap(3 * math.pi) == pytest.approx(math.pi)
    assert wrap(-math.pi) == pytest.approx(math.pi)
    assert wrap(0.5) == pytest.approx(0.5)


def _wrap_by_fmod(angle: float) -> float:
    """geometry.wrap as it was written with math.fmod (the oracle of its exact fast path)."""
    a = math.fmod(angle + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def test_wrap_is_the_fmod_wrap_to_the_bit() -> None:
    edges = [k * math.pi for k in range(-6, 7)]
    angles = [0.0, -0.0, 1e-300, -1e-300, 5e300, -5e300, math.nan]
    for e in edges:  # every float within 40 ulps of each multiple of pi
        up = down = e
        for _ in range(40):
            up, down = math.nextafter(up, math.inf), math.nextafter(down, -math.inf)
            angles += [up, down]
    angles += [math.sin(k) * 13.0 for k in range(20000)]
    for a in angles:
        got, want = wrap(a), _wrap_by_fmod(a)
        assert got == want or (math.isnan(got) and math.isnan(want)), a
        assert math.copysign(1.0, got) == math.copysign(1.0, want) or math.isnan(got), a


def test_beyond_answers_as_hypot_does_at_and_near_the_bound() -> None:
    for k in range(-40, 10):
        bound = 1.7**k
        for scale in (1.0, 1.0 + 1e-16, 1.0 - 1e-16, 1.0 + 1e-12, 1.0 - 1e-12, 0.5, 2.0):
            for angle in (0.0, 0.3, 1.0, 2.5, -2.0):
                r = bound * scale
                dx, dy = r * math.cos(angle), r * math.sin(angle)
                assert beyond(dx, dy, bound) == (math.hypot(dx, dy) > bound), (dx, dy, bound)
        for dx in (bound, math.nextafter(bound, 0.0), math.nextafter(bound, math.inf)):
            assert beyond(dx, 0.0, bound) == (dx > bound)
    assert not beyond(math.nan, 1.0, 1.0) and beyond(1.0, 1.0, -1.0) and not beyond(0, 0, 0)


def test_next_heading_clamps_as_max_of_min_does() -> None:
    """next_heading's turn, clamped without max and min, is max(-lim, min(lim, err)) to the
    bit: at the limits, at signed zeros, and a NaN error (it turns by the limit)."""
    rates = [0.0, 1e-9, 0.3, 3.0, 1e6]
    values = [0.0, -0.0, 1e-300, math.pi, -math.pi, 2.0, -2.0, 7.5, math.nan]
    values += [math.sin(k) * 4.0 for k in range(3000)]
    for rate in rates:
        lim = rate * 0.1
        values += [lim, -lim, math.nextafter(lim, 0.0), math.nextafter(-lim, 0.0)]
    for rate in rates:
        for psi in (0.0, -0.0, 1.0, -3.0, math.pi):
            for cmd in values:
                err, lim = wrap(cmd - psi), rate * 0.1
                want = wrap(psi + max(-lim, min(lim, err)))
                got = next_heading(psi, cmd, rate, 0.1)
                assert got == want or (math.isnan(got) and math.isnan(want)), (psi, cmd, rate)
                assert math.copysign(1.0, got) == math.copysign(1.0, want) or math.isnan(got)
