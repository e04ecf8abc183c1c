"""Reciprocal velocity filter (ORCA) on the commanded heading and speed, for N peers.

Theory of operation
-------------------
Optimal Reciprocal Collision Avoidance (van den Berg, Guy, Lin, Manocha, "Reciprocal
n-body collision avoidance", ISRR 2009; the RVO2 library, ``src/Agent.cc``, ported
here): for every peer j within reach, the velocities of this UAV that would bring
the pair within ``radius`` [m] of each other inside ``horizon`` [s] (both at
constant velocity) form a truncated cone, the velocity obstacle. Its ORCA half-plane
is the set of velocities on this UAV's side of the line through ``v + u / 2``,
perpendicular to ``u``, the smallest change of the relative velocity that leaves the
cone: each UAV of the pair takes half of the change, so if both choose a velocity in
their half-planes the pair keeps ``radius`` for ``horizon``. With N peers the
half-planes are intersected: one constraint per neighbour, whatever their number,
so a manoeuvre against one peer is never a manoeuvre into another (what pairwise
leader/follower deconfliction cannot promise). The velocity nearest the preferred
one (towards the planner's target at V) inside all half-planes and the speed disc
|v| <= V is a 2-D linear program (``linear_program1/2``, randomised-incremental in
RVO2, here in id order: deterministic). When the half-planes do not intersect
inside the disc (dense traffic), ``linear_program3`` takes the velocity that
violates the worst of them least.

Departures from RVO2, for a helicopter rather than a holonomic disc:
- The vehicle is a unicycle (eqs 1-3) with a turn-rate limit and an instant speed
  change (it may hover). The velocity it flies next period is ``s * (cos, sin)`` of
  its heading after one period of turning, not the chosen velocity. ``track`` commands
  the heading of the chosen velocity and then picks the speed ``s`` on that reachable
  heading: the projection of the chosen velocity onto it, clamped to the interval of
  speeds that satisfies every half-plane (each half-plane is linear in ``s``). So
  while the heading error is large the UAV slows down or hovers instead of sweeping
  through a peer, and the velocity actually flown is inside every half-plane whenever
  any speed on the reachable heading is.
- Side preference: when the preferred velocity violates a half-plane, it is first
  turned ``bias`` to the right. Perfectly symmetric encounters (antipodal swaps, four
  UAVs converging on a point) then all circle the same way, a roundabout, instead of
  stopping in a symmetric equilibrium; deterministic, no random perturbation.
- Inside ``radius`` RVO2 asks to be out within one time step; the same here, with
  the control period.

Vectors are (x, y) tuples [m, NED] or [m/s]. A half-plane is a ``Line``: the point
(px, py) on its boundary and the unit direction (dx, dy); the permitted side is on the left
of d, det(d, v - p) >= 0 (RVO2's convention). A ``Line`` built from a peer also holds that
peer (x, y [m], vx, vy [m/s] at now, and r [m], the extra radius of a silent one): the
onboard core keeps a pool of them between steps and fills them in place, so a step builds
no Python object per peer (``orca_lines`` writes each peer's half-plane into its record).
Pure: no I/O.
"""

from __future__ import annotations

import math
from typing import Final

from patrol.geometry import Vec, beyond, next_heading

# math's functions bound once, as patrol.geometry binds hypot (why: there)
_hypot: Final = math.hypot
_atan2: Final = math.atan2

EPS: Final = 1e-5  # RVO2's RVO_EPSILON
_INF: Final = math.inf  # a Final: a constant in both builds


class Line:
    """A half-plane (module docstring) and, for one built from a peer, that peer.

    A plain class: compiled by mypyc its fields are C doubles, read and written in place.
    """

    __slots__ = ("a", "b", "dx", "dy", "px", "py", "r", "vx", "vy", "x", "y")

    def __init__(
        self,
        px: float = 0.0,
        py: float = 0.0,
        dx: float = 0.0,
        dy: float = 0.0,
        x: float = 0.0,
        y: float = 0.0,
        vx: float = 0.0,
        vy: float = 0.0,
        r: float = 0.0,
    ) -> None:
        self.px, self.py = px, py  # [m/s] a point on the boundary
        self.dx, self.dy = dx, dy  # its unit direction; permitted: the left side
        self.x, self.y = x, y  # [m] the peer's position (a peer's line)
        self.vx, self.vy = vx, vy  # [m/s] its velocity
        self.r = r  # [m] its extra radius (a silent peer's uncertainty)
        self.a = self.b = 0.0  # scratch of _least_violating_speed

    def peer(self, x: float, y: float, vx: float, vy: float, r: float) -> Line:
        """This record, set to a peer at (x, y) [m] flying (vx, vy) [m/s]; its line unset."""
        self.x, self.y, self.vx, self.vy, self.r = x, y, vx, vy, r
        return self

    def plane(self) -> tuple[float, float, float, float]:
        """(px, py, dx, dy): the half-plane as a tuple."""
        return (self.px, self.py, self.dx, self.dy)


def linear_program1(
    lines: list[Line], line_no: int, radius: float, opt: Vec, direction_opt: bool
) -> Vec | None:
    """RVO2 linearProgram1: the optimum on line ``line_no`` subject to the lines before it
    and the disc of ``radius``; None if infeasible."""
    # det(a, b) = ax by - ay bx written out; the interval [t_left, t_right] is tested only
    # when it shrinks (it starts non-empty: -dot - sq <= -dot + sq)
    ln = lines[line_no]
    px, py, dx, dy = ln.px, ln.py, ln.dx, ln.dy
    dot = px * dx + py * dy
    disc = dot * dot + radius * radius - (px * px + py * py)
    if disc < 0.0:
        return None  # the speed disc fully invalidates this line
    sq = math.sqrt(disc)
    t_left, t_right = -dot - sq, -dot + sq
    eps, neg_eps = EPS, -EPS
    for i in range(line_no):
        q = lines[i]
        ex, ey = q.dx, q.dy
        denom = dx * ey - dy * ex  # det(d, e)
        numer = ex * (py - q.py) - ey * (px - q.px)  # det(e, p - q)
        if neg_eps <= denom <= eps:  # (almost) parallel: abs(denom) <= EPS
            if numer < 0.0:
                return None
            continue
        t = numer / denom
        if denom >= 0.0:
            if t < t_right:  # min(t_right, t): line i bounds this line on the right
                t_right = t
                if t_left > t_right:
                    return None
        elif t > t_left:  # max(t_left, t)
            t_left = t
            if t_left > t_right:
                return None
    if direction_opt:
        t = t_right if opt[0] * dx + opt[1] * dy > 0.0 else t_left
    else:
        t = dx * (opt[0] - px) + dy * (opt[1] - py)
        if t < t_left:
            t = t_left
        elif t > t_right:
            t = t_right
    return (px + t * dx, py + t * dy)


def linear_program2(
    lines: list[Line], radius: float, opt: Vec, direction_opt: bool
) -> tuple[int, Vec]:
    """RVO2 linearProgram2: (index of the first line that made it infeasible, or
    len(lines); the best velocity found)."""
    if direction_opt:
        rx, ry = opt[0] * radius, opt[1] * radius
    else:
        n = _hypot(opt[0], opt[1])
        rx, ry = (opt[0] / n * radius, opt[1] / n * radius) if n > radius else opt
    for i in range(len(lines)):
        ln = lines[i]
        if ln.dx * (ln.py - ry) - ln.dy * (ln.px - rx) > 0.0:  # det(d, p - result): outside
            new = linear_program1(lines, i, radius, opt, direction_opt)
            if new is None:
                return i, (rx, ry)
            rx, ry = new
    return len(lines), (rx, ry)


def linear_program3(lines: list[Line], begin: int, radius: float, result: Vec) -> Vec:
    """RVO2 linearProgram3 (no obstacle lines): the velocity that minimises the largest
    violation of the half-planes, starting from line ``begin``."""
    distance = 0.0  # [m/s] the largest violation so far
    rx, ry = result
    for i in range(begin, len(lines)):
        ln = lines[i]
        px, py, dx, dy = ln.px, ln.py, ln.dx, ln.dy
        if dx * (py - ry) - dy * (px - rx) > distance:  # det(d, p - result)
            # violating line i less means violating none of the lines before it more:
            # optimise in the direction away from line i within the projected lines
            proj = _projected(lines, i)
            fail, new = linear_program2(proj, radius, (-dy, dx), True)
            if fail == len(proj):  # else floating-point trouble: keep the current result
                rx, ry = new
            distance = dx * (py - ry) - dy * (px - rx)
    return (rx, ry)


def _projected(lines: list[Line], i: int) -> list[Line]:
    """RVO2 linearProgram3's projected lines of line ``i``: for each line before it, the
    line on which violating both is equal (parallel lines of the same direction left out)."""
    ln = lines[i]
    px, py, dx, dy = ln.px, ln.py, ln.dx, ln.dy
    proj: list[Line] = []
    for j in range(i):
        q = lines[j]
        qx, qy, ex, ey = q.px, q.py, q.dx, q.dy
        determinant = dx * ey - dy * ex  # det(d, e)
        if -EPS <= determinant <= EPS:  # (almost) parallel
            if dx * ex + dy * ey > 0.0:
                continue  # parallel, same direction
            lx, ly = 0.5 * (px + qx), 0.5 * (py + qy)  # opposite: half-way between
        else:
            k = (ex * (py - qy) - ey * (px - qx)) / determinant  # det(e, p - q) / det(d, e)
            lx, ly = px + k * dx, py + k * dy
        ux, uy = ex - dx, ey - dy
        n = _hypot(ux, uy)
        proj.append(Line(lx, ly, ux / n, uy / n))
    return proj


def orca_lines(
    near: list[Line], own_xy: Vec, own_v: Vec, radius: float, horizon: float, dt: float
) -> list[Line]:
    """The ORCA half-plane of every peer of ``near`` (its x, y, vx, vy) for this UAV at
    ``own_xy`` flying ``own_v`` (RVO2 computeNewVelocity, its loop over the agents),
    written into each peer's own record; returns ``near``.

    ``radius`` is the separation to keep [m] (RVO2's combined radius), ``horizon`` [s],
    ``dt`` the control period [s]. Each UAV takes half of the change u: a line's point
    is own_v + u / 2.
    """
    own_x, own_y = own_xy
    for q in near:
        _orca_line(q, q.x - own_x, q.y - own_y, own_v, q.vx, q.vy, radius, horizon, dt)
    return near


def _orca_line(
    q: Line,
    rpx: float,
    rpy: float,
    own_v: Vec,
    qvx: float,
    qvy: float,
    radius: float,
    horizon: float,
    dt: float,
) -> None:
    """The reciprocal half-plane into ``q``, of a peer at ``rp`` [m] from this UAV (peer -
    own) flying (qvx, qvy) [m/s]; this UAV flies ``own_v`` (orca_lines)."""
    vx, vy = own_v
    r_sq = radius * radius
    rvx, rvy = vx - qvx, vy - qvy  # own - peer velocity [m/s]
    dist_sq = rpx * rpx + rpy * rpy
    if dist_sq <= r_sq:
        _inside_line(q, rpx, rpy, rvx, rvy, own_v, radius, dt)
        return
    inv_tau = 1.0 / horizon
    wx, wy = rvx - inv_tau * rpx, rvy - inv_tau * rpy  # from the cut-off centre
    w_sq = wx * wx + wy * wy
    dot = wx * rpx + wy * rpy
    if dot < 0.0 and dot * dot > r_sq * w_sq:
        # project on the cut-off circle
        w_len = math.sqrt(w_sq)
        ux_, uy_ = wx / w_len, wy / w_len
        k = radius * inv_tau - w_len
        q.px, q.py, q.dx, q.dy = vx + 0.5 * (k * ux_), vy + 0.5 * (k * uy_), uy_, -ux_
        return
    # project on the legs
    leg = math.sqrt(dist_sq - r_sq)
    # exactly on the axis (head-on) RVO2 takes its right leg (else branch), which in
    # NED (x north, y east: the mirror of RVO2's x-y) is the pilot's left; >= makes
    # the tie go right, the same side as the bias
    if rpx * wy - rpy * wx >= 0.0:  # det(rel_p, w) >= 0: RVO2's left leg
        dx = (rpx * leg - rpy * radius) / dist_sq
        dy = (rpx * radius + rpy * leg) / dist_sq
    else:  # right leg
        dx = -(rpx * leg + rpy * radius) / dist_sq
        dy = -(-rpx * radius + rpy * leg) / dist_sq
    k = rvx * dx + rvy * dy
    q.px, q.py, q.dx, q.dy = vx + 0.5 * (k * dx - rvx), vy + 0.5 * (k * dy - rvy), dx, dy


def _inside_line(
    q: Line, rpx: float, rpy: float, rvx: float, rvy: float, own_v: Vec, radius: float, dt: float
) -> None:
    """The ORCA half-plane, into ``q``, of a peer already within ``radius`` (relative
    position rp [m], velocity rv [m/s] as in _orca_line): out within one control period
    dt [s]."""
    inv_dt = 1.0 / dt
    wx, wy = rvx - inv_dt * rpx, rvy - inv_dt * rpy
    w_len = _hypot(wx, wy)
    if w_len < 1e-12:  # coincident and at rest relative to each other: any way out
        wx, wy, w_len = -1.0, 0.0, 1.0
    ux_, uy_ = wx / w_len, wy / w_len
    k = radius * inv_dt - w_len
    q.px, q.py, q.dx, q.dy = own_v[0] + 0.5 * (k * ux_), own_v[1] + 0.5 * (k * uy_), uy_, -ux_


def in_obstacle(v: Vec, near: list[Line], own_xy: Vec, radius: float, horizon: float) -> bool:
    """True if flying ``v`` brings this UAV (at ``own_xy``) within ``radius`` [m] of a peer
    of ``near`` (its x, y, vx, vy) within ``horizon`` [s], every peer at constant velocity:
    ``v`` is inside some peer's velocity obstacle.

    The closest approach at t = p.w / |w|^2 clamped to [0, horizon], a branch for each
    end: the same floats as the clamp for any relative velocity w whose squares do not
    overflow (|w| < 1e150 m/s; the wire bounds speeds at 100), NaN and inf too."""
    r_sq = radius * radius
    own_x, own_y = own_xy
    vx, vy = v
    for q in near:
        px, py = q.x - own_x, q.y - own_y
        wx, wy = vx - q.vx, vy - q.vy
        ww = wx * wx + wy * wy
        dot = px * wx + py * wy
        if dot > 0.0 and ww > 1e-12:  # closing: nearest at t = dot / ww, within the horizon
            t = dot / ww
            if t > horizon:
                t = horizon
            dx, dy = px - wx * t, py - wy * t
            if dx * dx + dy * dy < r_sq:
                return True
        elif (dot <= 0.0 or ww <= 1e-12) and ww < _INF and px * px + py * py < r_sq:
            # receding or at rest relative: nearest now (t = 0); a w not finite gave the
            # clamped form NaN there (w * 0), so no hit
            return True
    return False


def in_static(
    v: Vec, w: Vec, static: list[Line], own_xy: Vec, radius: float, horizon: float
) -> bool:
    """True if flying ``v`` or ``w`` [m/s] brings this UAV (at ``own_xy``) within
    ``radius`` [m] plus an obstacle's own radius r of an obstacle of ``static`` (its x, y,
    r), hovering there, within ``horizon`` [s] (``in_obstacle``, one radius each)."""
    for q in static:
        rq = q.r
        at = Line(x=q.x, y=q.y)
        if in_obstacle(v, [at], own_xy, radius + rq, horizon) or in_obstacle(
            w, [at], own_xy, radius + rq, horizon
        ):
            return True
    return False


def static_lines(
    static: list[Line], own_xy: Vec, own_v: Vec, radius: float, horizon: float, dt: float
) -> list[Line]:
    """The half-planes, into each record, of the obstacles of ``static`` (x, y, r)
    hovering there that take no part in the avoidance (silent peers), each kept ``radius``
    plus its own r away: this UAV takes the whole change u, so a line's point is own_v + u
    = 2 p - own_v where p = own_v + u / 2 is the point of the reciprocal line (orca_lines).
    Returns ``static``."""
    vx, vy = own_v
    own_x, own_y = own_xy
    for q in static:
        _orca_line(q, q.x - own_x, q.y - own_y, own_v, 0.0, 0.0, radius + q.r, horizon, dt)
        q.px, q.py = 2.0 * q.px - vx, 2.0 * q.py - vy
    return static


def satisfies(lines: list[Line], v: Vec, tol: float = 0.0) -> bool:
    """True if ``v`` is inside every half-plane (within ``tol`` [m/s])."""
    vx, vy = v
    # a loop, not all(generator): this runs every step; det(d, p - v), NaN fails too
    for ln in lines:  # noqa: SIM110
        if not ln.dx * (ln.py - vy) - ln.dy * (ln.px - vx) <= tol:
            return False
    return True


def solve(lines: list[Line], v_max: float, pref: Vec) -> Vec:
    """The velocity nearest ``pref`` inside every half-plane and |v| <= ``v_max`` (RVO2
    linearProgram2, then linearProgram3 if infeasible)."""
    fail, v = linear_program2(lines, v_max, pref, False)
    if fail < len(lines):
        v = linear_program3(lines, fail, v_max, v)
    return v


def rotate(v: Vec, angle: float) -> Vec:
    """``v`` turned by ``angle`` [rad]; + is to the right (clockwise) in NED."""
    c, s = math.cos(angle), math.sin(angle)
    return (v[0] * c - v[1] * s, v[0] * s + v[1] * c)


_RAY_SAMPLES: Final = 20  # ray_speed's samples of [0, v_max] when no speed is feasible


def ray_speed(lines: list[Line], heading: float, s_pref: float, v_max: float) -> float:
    """The speed [m/s] on ``heading`` nearest ``s_pref`` that satisfies every half-plane.

    On the ray s (cos, sin)(heading), s in [0, v_max], half-plane i reads
    s * a_i >= b_i. If no speed satisfies all of them, the speed with the smallest
    largest violation (the sampled minimum of a convex piecewise-linear function).
    """
    cx, cy = math.cos(heading), math.sin(heading)
    lo, hi = 0.0, v_max
    feasible = True
    for ln in lines:
        a = ln.dx * cy - ln.dy * cx  # det(d, c): det(d, s c - p) >= 0  <=>  s a >= det(d, p)
        b = ln.dx * ln.py - ln.dy * ln.px  # det(d, p)
        # lo = max(lo, b / a), hi = min(hi, b / a) without the calls (the same results)
        if a > 1e-12:
            q = b / a
            if q > lo:
                lo = q
        elif a < -1e-12:
            q = b / a
            if q < hi:
                hi = q
        elif b > 0.0:
            feasible = False
    if feasible and lo <= hi:
        return lo if s_pref < lo else hi if s_pref > hi else s_pref
    return _least_violating_speed(lines, cx, cy, v_max)


def _least_violating_speed(lines: list[Line], cx: float, cy: float, v_max: float) -> float:
    """ray_speed's infeasible case: of the samples s = v_max k / n (k = 0..n) the first
    whose largest violation max_i (b_i - s a_i) is smallest (by more than 1e-12)."""
    n = _RAY_SAMPLES
    for ln in lines:  # a_i and b_i into each line's scratch fields (compiled: C doubles)
        ln.a, ln.b = ln.dx * cy - ln.dy * cx, ln.dx * ln.py - ln.dy * ln.px
    first = lines[0]
    a0, b0 = first.a, first.b
    m = len(lines)
    best_s, best_v = 0.0, math.inf
    for k in range(n + 1):
        s = v_max * float(k) / float(n)
        bar = best_v - 1e-12  # a sample wins only below this
        worst = b0 - s * a0
        # a violation at or above the bar loses: the rest cannot lower the maximum
        i = 1
        while i < m and worst < bar:
            ln = lines[i]
            w = ln.b - s * ln.a
            if w > worst or w != w:  # max, and NaN as numpy's max takes it (it loses)
                worst = w
            i += 1
        if worst < bar:
            best_s, best_v = s, worst
    return best_s


def track(
    lines: list[Line],
    v: Vec,
    psi: float,
    v_max: float,
    turn_rate: float | None,
    dt: float,
    fallback_heading: float,
) -> tuple[float, float]:
    """(heading [rad], speed [m/s]) command that flies the chosen velocity ``v`` as
    closely as the unicycle can next period (module docstring).

    ``psi`` is the present heading [rad]; ``next_heading`` the one after a period.
    """
    heading = _atan2(v[1], v[0]) if beyond(v[0], v[1], 1e-9) else fallback_heading
    psi_next = next_heading(psi, heading, turn_rate, dt)
    s_pref = v[0] * math.cos(psi_next) + v[1] * math.sin(psi_next)
    s = ray_speed(lines, psi_next, s_pref if s_pref > 0.0 else 0.0, v_max)
    return heading, s
