"""Deconfliction geometry, eqs 23-31, as pure functions of positions [m, NED].

Theory of operation
-------------------
When a UAV is given a new waypoint, each UAV's path is extended by r_a at
both ends (the phantom position and phantom waypoint, eqs 23-26) and the two
phantom segments are intersected (eqs 27-28). The UAV nearer the intersection
leads (eq 29); the follower flies to the tangent point on the aft side of the
leader's r_a circle (eqs 30-31) until the conflict is past: the follower has
crossed the leader's path, or the leader has passed the intersection.

Two rule sets are kept side by side (planner.params.Deconfliction; the planner's
conflict bookkeeping is planner.conflicts):

``PAPER`` (mode ``paper``): the equations as printed, with only the two typos fixed (below).
  Its open cases stay open: parallel or head-on paths have no intersection,
  so no conflict is declared although the UAVs meet; inside r_a eq 31 has no
  value (arccos of a number > 1), counted as undefined geometry, and the
  follower falls back to its waypoint; a conflict whose leader never passes
  the intersection (it lies beyond the leader's waypoint) is never released.

``HARDENED`` (mode ``default``): this project's hardened version.
  - Conflict test: the closest point of approach (CPA) of the two UAVs flying
    straight to their waypoints at their speeds is below r_a. This catches
    head-on and parallel paths, and ignores intersections that the two UAVs
    cross far apart in time. The intersection point is the phantom-path
    intersection when one exists, else the midpoint of the UAVs at the CPA.
  - Leader tie (equal distances within 1e-6 m): the smaller id leads.
  - Inside r_a, phi_t is clamped to 0 (arccos(1)): the target is the point of
    the r_a circle on the leader-follower line, i.e. straight away.
  - Aft side ambiguous (head-on): keep right, the follower passes the leader
    on its own right, as aircraft do.
  - A velocity-obstacle check on the follower: if flying at the tangent point
    would bring the follower within r_a of the leader (relative motion inside
    the collision cone within a horizon), the heading is turned to the
    nearest edge of the cone, preferring the follower's right.
  - Release also when the leader reaches its waypoint or after a timeout, and
    only once straight flight to both waypoints keeps r_a (CPA test).
  - Hovering leader (it reached its last waypoint and holds): eq 30's "aft"
    side is undefined without a leader velocity, and neither release test of
    the paper can fire (no path to cross, no motion past the intersection),
    so a follower whose straight path passes within r_a of the hovering UAV
    would park on the tangent point until the timeout and be detected again at
    once. Instead the follower takes the eq 30/31 tangent point on the side of
    its own goal (``detour_point``), which walks it round the r_a circle, and
    the conflict is released as soon as its straight path to the goal clears
    r_a (CPA).

Typos corrected in both rule sets (the code says so where it happens):
  - eq 27 as printed subtracts [p_1]_1 in the slope; the line through p_2
    and p_wp2 is meant, so [p_2]_1 is used.
  - eq 28 rotates back from UAV 1's frame but omits the translation by r_1.
"""

from __future__ import annotations

import math
from typing import Final, NamedTuple

from patrol.geometry import Vec

# math's functions bound once, as patrol.geometry binds hypot (why: there)
_hypot: Final = math.hypot
_atan2: Final = math.atan2

_EPS = 1e-9


def _sub(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1])


def _norm(a: Vec) -> float:
    return _hypot(a[0], a[1])


def _dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1]


def _cross(a: Vec, b: Vec) -> float:
    return a[0] * b[1] - a[1] * b[0]


def phantom(r: Vec, wp: Vec, r_a: float) -> tuple[Vec, Vec] | None:
    """Eqs 23-26: (phantom position, phantom waypoint); None if r == wp (undefined)."""
    d = _norm(_sub(wp, r))
    if d < _EPS:
        return None
    k = r_a / d
    p = (r[0] + k * (r[0] - wp[0]), r[1] + k * (r[1] - wp[1]))  # eq 23/24
    p_wp = (wp[0] + k * (wp[0] - r[0]), wp[1] + k * (wp[1] - r[1]))  # eq 25/26
    return p, p_wp


def intersect(r1: Vec, wp1: Vec, r2: Vec, wp2: Vec, r_a: float) -> Vec | None:
    """Eqs 27-28: intersection of the phantom paths, or None (parallel, disjoint, undefined).

    Worked in UAV 1's frame: origin r_1, x axis towards wp_1 (R_1 rotates
    inertial vectors into it).
    """
    ph1, ph2 = phantom(r1, wp1, r_a), phantom(r2, wp2, r_a)
    if ph1 is None or ph2 is None:
        return None
    p1, pwp1 = ph1
    p2, pwp2 = ph2
    d1 = _sub(wp1, r1)
    n1 = _norm(d1)
    c, s = d1[0] / n1, d1[1] / n1

    def to1(q: Vec) -> Vec:  # [q]_1 = R_1 (q - r_1)
        dx, dy = q[0] - r1[0], q[1] - r1[1]
        return (c * dx + s * dy, -s * dx + c * dy)

    a, b = to1(p2), to1(pwp2)
    if abs(b[1] - a[1]) < _EPS:
        return None  # parallel (or collinear) paths: eq 27 divides by zero
    if a[1] * b[1] > 0.0:
        return None  # path 2 does not cross path 1's line within its phantom segment
    # eq 27, corrected: the printed slope uses [p_1]_1; the line through p_2, p_wp2 is meant.
    x_int = a[0] - (b[0] - a[0]) / (b[1] - a[1]) * a[1]
    lo, hi = to1(p1)[0], to1(pwp1)[0]
    if not lo - _EPS <= x_int <= hi + _EPS:
        return None  # outside path 1's phantom segment
    # eq 28 plus the translation back to the inertial origin that the paper omits.
    return (r1[0] + c * x_int, r1[1] + s * x_int)


class Approach(NamedTuple):
    t: float  # [s] time of closest approach, within [0, horizon]
    sep: float  # [m] separation then
    p1: Vec  # positions then
    p2: Vec


def velocity_to(r: Vec, wp: Vec, speed: float) -> Vec:
    d = _sub(wp, r)
    n = _norm(d)
    if n < _EPS:
        return (0.0, 0.0)
    return (speed * d[0] / n, speed * d[1] / n)


def closest_approach(r1: Vec, v1: Vec, r2: Vec, v2: Vec, horizon: float) -> Approach:
    """CPA of two constant-velocity motions over t in [0, horizon] [s]."""
    dr = _sub(r2, r1)
    dv = _sub(v2, v1)
    vv = _dot(dv, dv)
    t = 0.0 if vv < _EPS else max(0.0, min(horizon, -_dot(dr, dv) / vv))
    p1 = (r1[0] + v1[0] * t, r1[1] + v1[1] * t)
    p2 = (r2[0] + v2[0] * t, r2[1] + v2[1] * t)
    return Approach(t, _norm(_sub(p2, p1)), p1, p2)


def straight_cpa(
    r1: Vec, wp1: Vec, s1: float, r2: Vec, wp2: Vec, s2: float, r_a: float
) -> Approach:
    """CPA of both UAVs flying straight to their waypoints at speeds s1, s2 [m/s].

    The horizon is the first arrival plus the time to fly r_a (the phantom
    extension, eqs 23-26, in time): after that the arriving UAV has a new
    waypoint and the planner checks again.

    Hot path (HARDENED checks every pair every step, planner.conflicts.monitor): this is
    ``closest_approach(r1, velocity_to(r1, wp1, s1), r2, velocity_to(r2, wp2, s2), horizon)``
    with horizon = min(t1, t2) + r_a / max(s1, s2, eps), written out operation for
    operation; tests/test_deconfliction.py checks it is bit-identical on random inputs.
    """
    d1x, d1y = wp1[0] - r1[0], wp1[1] - r1[1]
    d2x, d2y = wp2[0] - r2[0], wp2[1] - r2[1]
    n1, n2 = _hypot(d1x, d1y), _hypot(d2x, d2y)
    t1 = n1 / s1 if s1 > 0 else 0.0
    t2 = n2 / s2 if s2 > 0 else 0.0
    # max(s1, s2, _EPS), min(t1, t2) and the clamp of t below as conditionals (the builtins
    # cost more than the arithmetic here); they pick the same values
    vmax = s2 if s2 > s1 else s1
    if vmax < _EPS:
        vmax = _EPS
    horizon = (t2 if t2 < t1 else t1) + r_a / vmax
    # velocity_to
    v1x, v1y = (0.0, 0.0) if n1 < _EPS else (s1 * d1x / n1, s1 * d1y / n1)
    v2x, v2y = (0.0, 0.0) if n2 < _EPS else (s2 * d2x / n2, s2 * d2y / n2)
    # closest_approach
    drx, dry = r2[0] - r1[0], r2[1] - r1[1]
    dvx, dvy = v2x - v1x, v2y - v1y
    vv = dvx * dvx + dvy * dvy
    t = 0.0
    if vv >= _EPS:
        t = -(drx * dvx + dry * dvy) / vv
        if not t < horizon:
            t = horizon
        if not t > 0.0:
            t = 0.0
    p1 = (r1[0] + v1x * t, r1[1] + v1y * t)
    p2 = (r2[0] + v2x * t, r2[1] + v2y * t)
    return Approach(t, _hypot(p2[0] - p1[0], p2[1] - p1[1]), p1, p2)


def choose_leader(
    ids: tuple[str, str], r: tuple[Vec, Vec], r_int: Vec, tie_tol: float = 0.0
) -> tuple[str, str]:
    """Eq 29: (leader, follower), the leader being nearer the intersection.

    Within ``tie_tol`` [m] the smaller id leads (deterministic tie-break).
    """
    d0, d1 = _norm(_sub(r[0], r_int)), _norm(_sub(r[1], r_int))
    tie = abs(d0 - d1) <= tie_tol
    lead = (0 if ids[0] < ids[1] else 1) if tie else (0 if d0 < d1 else 1)
    return ids[lead], ids[1 - lead]


def tangent_phi_t(sep: float, r_a: float, clamp: bool) -> float | None:
    """Eq 31: phi_t = arccos(r_a / ||r12||); None when undefined (sep < r_a) and not clamped."""
    ratio = r_a / sep if sep > _EPS else math.inf
    if ratio > 1.0:
        if not clamp:
            return None
        ratio = 1.0  # default: clamp, target on the leader-follower line (straight away)
    return math.acos(ratio)


def tangent_point(
    r_l: Vec, wp_l: Vec, r_f: Vec, r_a: float, clamp: bool, keep_right: bool
) -> Vec | None:
    """Eq 30: the tangent point on the aft side of the leader's r_a circle, or None if undefined.

    The sign of phi_t puts the point on the side of the leader opposite its
    waypoint (aft). When both signs are equally aft (head-on), ``keep_right``
    picks the point on the follower's right of the follower->leader line;
    otherwise the + sign, as eq 30 is printed.
    """
    rel = _sub(r_f, r_l)
    sep = _norm(rel)
    phi_t = tangent_phi_t(sep, r_a, clamp)
    if phi_t is None:
        return None
    phi_fl = _atan2(rel[1], rel[0]) if sep > _EPS else 0.0
    fwd = _sub(wp_l, r_l)
    cands = []
    for sign in (1.0, -1.0):
        ang = phi_fl + sign * phi_t
        pt = (r_l[0] + r_a * math.cos(ang), r_l[1] + r_a * math.sin(ang))
        cands.append((_dot(_sub(pt, r_l), fwd), sign, pt))
    (a0, _, pt0), (a1, _, pt1) = cands
    scale = r_a * max(_norm(fwd), _EPS)
    if abs(a0 - a1) <= 1e-9 * scale:  # equally aft: head-on or leader at its waypoint
        if not keep_right:
            return pt0
        # follower's right of its line of sight to the leader: right = (-sin, cos) of that bearing
        los = (-rel[0], -rel[1])
        right0 = _cross(los, _sub(pt0, r_f)) > 0.0
        return pt0 if right0 else pt1
    return pt0 if a0 < a1 else pt1


def detour_point(r_l: Vec, r_f: Vec, goal_f: Vec, r_a: float) -> Vec:
    """Default mode, hovering leader: eq 30's tangent point on the side of the follower's goal.

    A hovering leader has no aft side, so of the two tangent points
    (phi_FL +- phi_t, eq 31 clamped inside r_a) the follower takes the one on
    the side of the follower->leader line where its own goal lies; tracking it
    every step walks the follower round the leader's r_a circle until its
    straight path to the goal is clear. Goal dead behind the leader: keep right.
    """
    rel = _sub(r_f, r_l)
    sep = _norm(rel)
    phi_t = tangent_phi_t(sep, r_a, clamp=True)
    assert phi_t is not None
    phi_fl = _atan2(rel[1], rel[0]) if sep > _EPS else 0.0
    los = (-rel[0], -rel[1])  # follower -> leader
    side = _cross(los, _sub(goal_f, r_f))
    best: Vec | None = None
    for sign in (1.0, -1.0):
        ang = phi_fl + sign * phi_t
        pt = (r_l[0] + r_a * math.cos(ang), r_l[1] + r_a * math.sin(ang))
        on_right = _cross(los, _sub(pt, r_f)) > 0.0
        if (side > 0.0 and on_right) or (side < 0.0 and not on_right):
            return pt
        if side == 0.0 and on_right:
            best = pt
    return (
        best
        if best is not None
        else (r_l[0] + r_a * math.cos(phi_fl), r_l[1] + r_a * math.sin(phi_fl))
    )


def crossed_path(r_l0: Vec, wp_l: Vec, r_f0: Vec, r_f: Vec) -> bool:
    """Release test 1: the follower is now on the other side of the leader's path line."""
    d = _sub(wp_l, r_l0)
    return _cross(d, _sub(r_f0, r_l0)) * _cross(d, _sub(r_f, r_l0)) < 0.0


def passed_point(r_l: Vec, heading_dir: Vec, r_int: Vec) -> bool:
    """Release test 2: the leader has passed the intersection along its path direction."""
    return _dot(_sub(r_l, r_int), heading_dir) > 0.0


def safe_heading(
    r_f: Vec, speed_f: float, desired: float, r_l: Vec, v_l: Vec, radius: float, horizon: float
) -> float:
    """Velocity-obstacle filter (default mode): the heading nearest ``desired`` [rad]
    whose relative motion stays outside the leader's circle of ``radius`` [m] for
    ``horizon`` [s]. Ties go to the follower's right. Inside the circle: straight away.
    """
    rel = _sub(r_l, r_f)  # follower -> leader
    d = _norm(rel)
    if d <= radius:
        return _atan2(-rel[1], -rel[0])

    def unsafe(psi: float) -> bool:
        vr = (speed_f * math.cos(psi) - v_l[0], speed_f * math.sin(psi) - v_l[1])
        # relative motion of the leader seen from the follower is -vr; CPA of follower wrt leader
        return closest_approach((0.0, 0.0), vr, rel, (0.0, 0.0), horizon).sep < radius - 1e-9

    if not unsafe(desired):
        return desired
    # Cone edges: directions e from the follower tangent to the circle.
    half = math.asin(min(1.0, radius / d))
    bearing = _atan2(rel[1], rel[0])
    cands: list[float] = []
    for edge in (bearing + half, bearing - half):
        e = (math.cos(edge), math.sin(edge))
        # speed_f * u = s e + v_l with |u| = 1: s^2 + 2 s (e.v_l) + |v_l|^2 - speed_f^2 = 0
        b = _dot(e, v_l)
        disc = b * b - _dot(v_l, v_l) + speed_f * speed_f
        if disc < 0.0:
            continue
        for s in (-b + math.sqrt(disc), -b - math.sqrt(disc)):
            if s >= 0.0:
                u = (s * e[0] + v_l[0], s * e[1] + v_l[1])
                if _norm(u) > _EPS:
                    cands.append(_atan2(u[1], u[0]))
    if not cands:
        return _atan2(v_l[1], v_l[0]) if _norm(v_l) > _EPS else _atan2(-rel[1], -rel[0])

    def cost(psi: float) -> tuple[float, int]:
        diff = abs(_atan2(math.sin(psi - desired), math.cos(psi - desired)))
        # right of the line of sight: cross(los, u) > 0 in NED (x north, y east)
        right = _cross(rel, (math.cos(psi), math.sin(psi))) > 0.0
        return (round(diff, 9), 0 if right else 1)

    return min(cands, key=cost)
