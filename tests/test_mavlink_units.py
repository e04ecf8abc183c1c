"""The MAVLink link's pure parts and the simulated autopilot's semantics, with no network."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from onboard import mavlink_link as ml
from patrol import wire
from patrol.errors import UserError
from sim import mavlink_vehicle as mv
from sim.unicycle import State

FRAME = ml.Frame(origin_n=0.2, origin_e=5.8, altitude=1.0)


def cmd(heading: float, speed: float) -> wire.Command:
    return wire.Command(stamp=1.0, uav="uav1", heading=heading, speed=speed)


def test_type_masks_are_the_documented_ones() -> None:
    m = mavlink2
    pv = m.POSITION_TARGET_TYPEMASK_AX_IGNORE | m.POSITION_TARGET_TYPEMASK_AY_IGNORE
    pv |= m.POSITION_TARGET_TYPEMASK_AZ_IGNORE | m.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    vel = pv | m.POSITION_TARGET_TYPEMASK_X_IGNORE | m.POSITION_TARGET_TYPEMASK_Y_IGNORE
    vel |= m.POSITION_TARGET_TYPEMASK_Z_IGNORE
    assert (ml.MASK_POSITION_VELOCITY, ml.MASK_VELOCITY) == (pv, vel) == (2496, 2503)


def test_transit_is_position_one_period_ahead_with_velocity_feed_forward() -> None:
    sp = ml.setpoint(cmd(math.pi / 2, 0.5), "transit", (1.0, 2.0), (9.0, 9.0), FRAME, 0.1)
    assert sp.type_mask == ml.MASK_POSITION_VELOCITY
    assert (sp.vx, sp.vy, sp.vz) == pytest.approx((0.0, 0.5, 0.0), abs=1e-12)
    assert (sp.x, sp.y, sp.z) == pytest.approx((1.0, 2.05, -1.0))  # z holds the altitude
    assert sp.yaw == pytest.approx(math.pi / 2)


def test_escape_is_velocity_only_and_hover_is_velocity_zero_at_the_latched_point() -> None:
    sp = ml.setpoint(cmd(math.pi, 0.5), "emergency", (1.0, 2.0), (9.0, 9.0), FRAME, 0.1)
    assert sp.type_mask == ml.MASK_VELOCITY
    assert (sp.vx, sp.vy) == pytest.approx((-0.5, 0.0), abs=1e-12)
    sp = ml.setpoint(cmd(0.3, 0.0), "hold", (1.0, 2.0), (0.9, 2.1), FRAME, 0.1)
    assert sp.type_mask == ml.MASK_POSITION_VELOCITY
    assert (sp.x, sp.y, sp.z, sp.vx, sp.vy, sp.vz) == (0.9, 2.1, -1.0, 0.0, 0.0, 0.0)


def test_frame_round_trip_and_origin_parsing() -> None:
    assert FRAME.to_project(*FRAME.to_local(3.0, 4.0)) == pytest.approx((3.0, 4.0))
    assert FRAME.to_project(0.0, 0.0) == (0.2, 5.8)
    assert ml.parse_origin("1.5,-2") == (1.5, -2.0)
    for bad in ("1", "a,b", "1,2,3", "nan,0", "1e9,0"):
        with pytest.raises(UserError, match="--origin"):
            ml.parse_origin(bad)


def test_team_clock_extrapolates_at_its_speedup_and_never_goes_back() -> None:
    c = ml.TeamClock()
    assert c.now(5.0) is None
    c.on_tick(wire.Clock(stamp=10.0, speedup=4.0), 100.0)
    assert c.now(100.5) == pytest.approx(12.0)
    c.on_tick(wire.Clock(stamp=11.9, speedup=4.0), 100.5)  # a tick behind the extrapolation
    assert c.now(100.5) == pytest.approx(12.0)
    # the onboard's ClockFollower took a new timeline (a restarted sim): the stamps follow it
    c.on_tick(wire.Clock(stamp=1.0, speedup=4.0), 101.0, rebase=True)
    assert c.now(101.0) == pytest.approx(1.0)
    assert c.now(101.5) == pytest.approx(3.0)


class _Sp:
    """A decoded SET_POSITION_TARGET_LOCAL_NED's fields (what on_setpoint reads)."""

    def __init__(self, sp: ml.Setpoint) -> None:
        self.coordinate_frame = ml.MAV_FRAME_LOCAL_NED
        self.type_mask, self.x, self.y, self.z = sp.type_mask, sp.x, sp.y, sp.z
        self.vx, self.vy, self.vz = sp.vx, sp.vy, sp.vz


def flying(now: float = 0.0) -> mv.Autopilot:
    """An autopilot taken through GUIDED, arming and take-off to 1 m, as the link does."""
    ap = mv.Autopilot(sysid=1, speed=0.5, turn_rate=None, state=State(0.0, 0.0, 0.0, 0.0))
    p = [0.0] * 7
    assert ap.on_command(mv.MAV_CMD_NAV_TAKEOFF, [*p[:6], 1.0], now) == mv.MAV_RESULT_DENIED
    assert ap.on_command(mv.MAV_CMD_DO_SET_MODE, [1, mv.GUIDED, *p[:5]], now) == 0
    assert ap.on_command(mv.MAV_CMD_NAV_TAKEOFF, [*p[:6], 1.0], now) == mv.MAV_RESULT_DENIED
    assert ap.on_command(mv.MAV_CMD_COMPONENT_ARM_DISARM, [1, *p[:6]], now) == 0
    assert ap.on_command(mv.MAV_CMD_NAV_TAKEOFF, [*p[:6], 1.0], now) == 0
    t = now
    while ap.takeoff_alt is not None:
        t += 0.1
        ap.step(0.1, t)
    assert ap.alt == pytest.approx(1.0) and ap.armed and ap.airborne
    assert ap.on_command(mv.MAV_CMD_COMPONENT_ARM_DISARM, p, t) == mv.MAV_RESULT_FAILED  # in flight
    return ap


def test_position_velocity_setpoints_fly_the_commanded_velocity() -> None:
    ap = flying()
    t = 2.0
    for _ in range(50):
        local = (ap.state.x, ap.state.y)
        sp = ml.setpoint(cmd(math.pi / 2, 0.5), "transit", local, local, FRAME, 0.1)
        ap.on_setpoint(_Sp(sp), t)
        t += 0.1
        ap.step(0.1, t)
    assert ap.state.y == pytest.approx(2.5, abs=0.06) and abs(ap.state.x) < 1e-9
    assert ap.state.v == pytest.approx(0.5)


def test_a_setpoint_beyond_the_vehicles_speed_is_limited_to_it_and_counted() -> None:
    ap = flying()
    fast = ml.setpoint(cmd(0.0, 50.0), "emergency", (0.0, 0.0), (0.0, 0.0), FRAME, 0.1)
    ap.on_setpoint(_Sp(fast), 2.0)
    ap.step(0.1, 2.1)
    assert ap.clamps == 1 and ap.state.v == pytest.approx(0.5)  # V, not 50 m/s
    ok = ml.setpoint(cmd(0.0, 0.5), "emergency", (0.0, 0.0), (0.0, 0.0), FRAME, 0.1)
    ap.on_setpoint(_Sp(ok), 2.1)
    assert ap.clamps == 1


def test_guided_timeout_stops_the_vehicle_after_3_s_without_setpoints() -> None:
    ap = flying()
    sp = ml.setpoint(cmd(0.0, 0.5), "emergency", (0.0, 0.0), (0.0, 0.0), FRAME, 0.1)
    ap.on_setpoint(_Sp(sp), 2.0)
    t = 2.0
    while t < 2.0 + mv.GUIDED_TIMEOUT - 0.05:
        t += 0.1
        ap.step(0.1, t)
        assert ap.state.v == pytest.approx(0.5)  # velocity held until the timeout
    for _ in range(3):
        t += 0.1
        ap.step(0.1, t)
    assert ap.timeouts == 1 and ap.state.v == 0.0
    x = ap.state.x
    for _ in range(20):
        t += 0.1
        ap.step(0.1, t)
    assert ap.state.x == x  # stopped where the timeout found it


def test_setpoints_outside_guided_are_ignored_and_land_disarms() -> None:
    ap = flying()
    assert ap.on_command(mv.MAV_CMD_DO_SET_MODE, [1, mv.LOITER, 0, 0, 0, 0, 0], 2.0) == 0
    sp = ml.setpoint(cmd(0.0, 0.5), "transit", (0.0, 0.0), (0.0, 0.0), FRAME, 0.1)
    ap.on_setpoint(_Sp(sp), 2.0)
    ap.step(0.1, 2.1)
    assert ap.setpoints == 0 and ap.state.v == 0.0
    assert ap.on_command(mv.MAV_CMD_NAV_LAND, [0.0] * 7, 2.1) == 0 and ap.mode == mv.LAND
    t = 2.1
    while ap.armed and t < 10.0:
        t += 0.1
        ap.step(0.1, t)
    assert not ap.armed and ap.alt == 0.0 and t == pytest.approx(4.1, abs=0.15)


def test_armed_on_the_ground_without_take_off_disarms_after_10_s() -> None:
    ap = mv.Autopilot(sysid=1, speed=0.5, turn_rate=None, state=State(0.0, 0.0, 0.0, 0.0))
    assert ap.on_command(mv.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0], 0.0) == 0
    t = 0.0
    while ap.armed and t < 20.0:
        t += 0.1
        ap.step(0.1, t)
    assert t == pytest.approx(mv.DISARM_DELAY, abs=0.15)


def test_telemetry_streams_only_what_was_requested_at_the_requested_rate() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    ap = flying()
    assert ap.telemetry(mav, 0.0) == []
    interval = [32, 1e5, 0, 0, 0, 0, 0]
    assert ap.on_command(mv.MAV_CMD_SET_MESSAGE_INTERVAL, interval, 0.0) == 0
    assert ap.on_command(mv.MAV_CMD_SET_MESSAGE_INTERVAL, [999, 1e5, 0, 0, 0, 0, 0], 0.0) == 4
    sent = [m for k in range(10) for m in ap.telemetry(mav, k * 0.05)]
    assert [m.get_type() for m in sent] == ["LOCAL_POSITION_NED"] * 5
    assert sent[0].z == pytest.approx(-1.0)


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--origin", "north"], "--origin: 'north' is not N,E"),
        (["--altitude", "0"], "--altitude: 0.0 is not in [0.2, 100] m"),
        (["--device", "/dev/no-such-autopilot"], "cannot open the vehicle link"),
    ],
)
def test_bad_mavlink_option_is_one_line_and_exit_2(args: list[str], says: str) -> None:
    argv = ["--uav", "uav1", "--link", "mavlink", "--listen", "tcp/127.0.0.1:0", *args]
    res = subprocess.run(
        [sys.executable, "-m", "onboard", *argv], capture_output=True, text=True, timeout=60
    )
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and says in lines[0] and "Traceback" not in res.stderr, res.stderr
