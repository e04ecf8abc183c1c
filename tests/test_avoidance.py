"""Emergency collision avoidance, eqs 18-22, and the onboard mode table."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given

from onboard.avoidance import escape_heading, escape_target
from onboard.core import OnboardCore, OnboardParams
from patrol.wire import Pose, Target
from tests.strategies import point, radius

P = OnboardParams(r_a=1.0, r_s=0.5, speed=0.5, peer_timeout=0.5, target_timeout=1.5)


def pose(uav: str, x: float, y: float, t: float = 0.0, heading: float = 0.0) -> Pose:
    return Pose(stamp=t, uav=uav, x=x, y=y, heading=heading, speed=0.5)


def target(uav: str, x: float, y: float, t: float = 0.0) -> Target:
    return Target(stamp=t, uav=uav, target=(x, y), sector=0)


def test_eqs_19_to_22_two_uavs_head_straight_apart() -> None:
    r1, r2 = (0.0, 0.0), (0.3, 0.4)
    psi1 = escape_heading("uav1", r1, [("uav2", *r2)])
    psi2 = escape_heading("uav2", r2, [("uav1", *r1)])
    assert psi1 == pytest.approx(math.atan2(-0.4, -0.3))  # eq 19 (atan2, not arctan)
    assert psi2 == pytest.approx(math.atan2(0.4, 0.3))  # eq 20
    tp1 = escape_target(r1, psi1, 1.0)
    assert tp1 == pytest.approx((-0.6, -0.8))  # eq 21: r_a ahead along psi_1


def test_arctan_quadrant_fix() -> None:
    # arctan((y1-y2)/(x1-x2)) gives the same angle for both UAVs here; atan2 does not.
    psi1 = escape_heading("a", (0.0, 0.0), [("b", 1.0, 1.0)])
    psi2 = escape_heading("b", (1.0, 1.0), [("a", 0.0, 0.0)])
    assert math.cos(psi1 - psi2) == pytest.approx(-1.0)


def test_coincident_positions_break_the_tie_by_id() -> None:
    a = escape_heading("uav1", (1.0, 1.0), [("uav2", 1.0, 1.0)])
    b = escape_heading("uav2", (1.0, 1.0), [("uav1", 1.0, 1.0)])
    assert math.cos(a - b) == pytest.approx(-1.0)


@given(point, point, radius)
def test_escape_target_points_away_from_the_peer(own: tuple, peer: tuple, r_a: float) -> None:
    assume(math.dist(own, peer) > 1e-6)
    psi = escape_heading("a", own, [("b", *peer)])
    tp = escape_target(own, psi, r_a)
    away = (own[0] - peer[0], own[1] - peer[1])
    step = (tp[0] - own[0], tp[1] - own[1])
    assert math.hypot(*step) == pytest.approx(r_a)
    assert step[0] * away[0] + step[1] * away[1] > 0.0
    assert math.dist(tp, peer) > math.dist(own, peer)


def _core_with_target() -> OnboardCore:
    core = OnboardCore("uav1", P)
    core.on_target(target("uav1", 10.0, 0.0), 0.0)
    return core


def test_emergency_hysteresis_band_fig_5b() -> None:
    core = _core_with_target()
    core.on_peer(pose("uav2", 0.6, 0.0))
    cmd, _ = core.step(0.0, pose("uav1", 0.0, 0.0))
    assert core.mode == "transit"  # 0.6 m > r_s
    core.on_peer(pose("uav2", 0.5, 0.0, t=0.1))
    cmd, st = core.step(0.1, pose("uav1", 0.0, 0.0, t=0.1))
    assert core.mode == "emergency"  # eq 18: <= r_s
    assert st is not None and st.mode == "emergency"
    assert math.cos(cmd.heading - math.pi) == pytest.approx(1.0)  # away from the peer
    # inside the band (r_s, r_a): still emergency
    core.on_peer(pose("uav2", 0.9, 0.0, t=1.0))
    core.step(1.0, pose("uav1", 0.0, 0.0, t=1.0))
    assert core.mode == "emergency"
    # back at r_a and past the dwell: released
    core.on_peer(pose("uav2", 1.0, 0.0, t=1.1))
    core.step(1.1, pose("uav1", 0.0, 0.0, t=1.1))
    assert core.mode == "transit"
    assert core.emergencies == 1


def test_emergency_minimum_dwell_prevents_chattering() -> None:
    core = _core_with_target()
    core.on_peer(pose("uav2", 0.5, 0.0))
    core.step(0.0, pose("uav1", 0.0, 0.0))
    core.on_peer(pose("uav2", 1.2, 0.0, t=0.1))
    core.step(0.1, pose("uav1", 0.0, 0.0, t=0.1))
    assert core.mode == "emergency"  # outside r_a but the 0.5 s dwell has not passed
    core.on_peer(pose("uav2", 1.2, 0.0, t=0.5))
    core.step(0.5, pose("uav1", 0.0, 0.0, t=0.5))
    assert core.mode == "transit"


def test_no_target_and_silent_planner_mean_hold() -> None:
    core = OnboardCore("uav1", P)
    cmd, st = core.step(0.0, pose("uav1", 0.0, 0.0))
    assert core.mode == "hold" and cmd.speed == 0.0
    core.on_target(target("uav1", 5.0, 0.0), 0.0)
    cmd, _ = core.step(0.1, pose("uav1", 0.0, 0.0, t=0.1))
    assert core.mode == "transit" and cmd.speed == P.speed
    cmd, st = core.step(1.7, pose("uav1", 0.0, 0.0, t=1.7))  # > target_timeout since 0.0
    assert core.mode == "hold" and cmd.speed == 0.0
    assert st is not None and st.reason == "planner silent"


def test_stale_peer_makes_the_uav_hover() -> None:
    core = _core_with_target()
    core.on_peer(pose("uav2", 5.0, 5.0, t=0.0))
    core.step(0.2, pose("uav1", 0.0, 0.0, t=0.2))
    assert core.mode == "transit"
    cmd, _ = core.step(0.8, pose("uav1", 0.0, 0.0, t=0.8))  # peer pose 0.8 s old > 0.5 s
    assert core.mode == "hold" and cmd.speed == 0.0
    core.on_peer_left("uav2", 0.9)  # liveliness token gone: still unknown for peer_forget
    core.on_target(target("uav1", 10.0, 0.0, t=0.9), 0.9)
    core.step(0.9, pose("uav1", 0.0, 0.0, t=0.9))
    assert core.mode == "hold"  # a vanished token (router crash?) is no reason to relax
    core.on_target(target("uav1", 10.0, 0.0, t=5.9), 5.9)
    core.step(5.9, pose("uav1", 0.0, 0.0, t=5.9))  # 5 s later: forgotten
    assert core.mode == "transit" and "uav2" not in core.peers


def test_a_peer_heard_again_after_its_token_went_away_is_not_forgotten() -> None:
    core = _core_with_target()
    core.on_peer(pose("uav2", 5.0, 5.0, t=0.0))
    core.on_peer_left("uav2", 0.1)
    core.on_peer(pose("uav2", 5.0, 5.0, t=0.2))  # back (e.g. the router restarted)
    core.on_target(target("uav1", 10.0, 0.0, t=6.0), 6.0)
    core.on_peer(pose("uav2", 5.0, 5.0, t=6.0))
    core.step(6.0, pose("uav1", 0.0, 0.0, t=6.0))
    assert "uav2" in core.peers and core.mode == "transit"


def test_emergency_works_with_no_planner_at_all() -> None:
    core = OnboardCore("uav1", P)  # never received a target
    core.on_peer(pose("uav2", 0.3, 0.0))
    cmd, _ = core.step(0.0, pose("uav1", 0.0, 0.0))
    assert core.mode == "emergency" and cmd.speed == P.speed


def test_emergency_disabled_in_the_none_configuration() -> None:
    core = OnboardCore("uav1", OnboardParams(r_a=1.0, r_s=0.5, speed=0.5, emergency_enabled=False))
    core.on_target(target("uav1", 10.0, 0.0), 0.0)
    core.on_peer(pose("uav2", 0.1, 0.0))
    core.step(0.0, pose("uav1", 0.0, 0.0))
    assert core.mode == "transit"


def test_reaction_time_look_ahead_starts_the_escape_earlier() -> None:
    # head-on at 0.65 m, closing at 1 m/s: 0.45 m <= r_s expected within 0.2 s
    me = Pose(stamp=0.0, uav="uav1", x=0.0, y=0.0, heading=0.0, speed=0.5)
    peer = Pose(stamp=0.0, uav="uav2", x=0.65, y=0.0, heading=math.pi, speed=0.5)
    for reaction, expected in ((0.0, "transit"), (0.2, "emergency")):
        core = OnboardCore(
            "uav1", OnboardParams(r_a=1.0, r_s=0.5, speed=0.5, reaction_time=reaction)
        )
        core.on_target(target("uav1", 10.0, 0.0), 0.0)
        core.on_peer(peer)
        core.step(0.0, me)
        assert core.mode == expected, reaction
    # diverging peers at the same distance: no emergency however far ahead it looks
    away = Pose(stamp=0.0, uav="uav2", x=0.65, y=0.0, heading=0.0, speed=0.5)
    core = OnboardCore("uav1", OnboardParams(r_a=1.0, r_s=0.5, speed=0.5, reaction_time=0.2))
    core.on_target(target("uav1", 10.0, 0.0), 0.0)
    core.on_peer(away)
    core.step(0.0, Pose(stamp=0.0, uav="uav1", x=0.0, y=0.0, heading=math.pi, speed=0.5))
    assert core.mode == "transit"
