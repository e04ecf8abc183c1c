"""Plane geometry the cores share: positions [m] in the local NED frame, velocities [m/s],
headings [rad] from north towards east.

Pure functions of tuples; no I/O. The onboard and planner cores, the sim, and the
harness that fast-forwards them, ask the same questions of the same code.
"""

from __future__ import annotations

import math
from typing import Final

# compiled by mypyc, ``math.hypot(...)`` looks the name up on the module at every call (no
# native hypot): bound once, a Final is a C static; the same function, the same floats
_hypot: Final = math.hypot

Vec = tuple[float, float]
# [m] the margin of every distance a core's quiet_until tests: a pass that grazes a
# threshold must not be called quiet by a rounding error
QUIET_MARGIN: Final = 1e-6
# [s] how long a vehicle whose pose stream stopped may fly on before its own failsafe
# hovers it: the longest of the sim's command timeout (1 s), the onboard's own hold when
# the planner falls silent (target_timeout, 1.5 s) and ArduPilot's guided-mode command
# timeout (GUID_TIMEOUT, 3 s). A silent vehicle's uncertainty radius (silent_radius) is
# capped at the fastest vehicle's speed times this; a larger cap blocks more of a small
# region for nothing.
SILENT_FLIGHT: Final = 3.0


def first_within(d: Vec, w: Vec, radius: float) -> float:
    """First time t >= 0 [s] at which |d + w t| <= radius (0 if already; inf if never)."""
    c = d[0] * d[0] + d[1] * d[1] - radius * radius
    if c <= 0.0:
        return 0.0
    a = w[0] * w[0] + w[1] * w[1]
    b = d[0] * w[0] + d[1] * w[1]
    if a <= 0.0 or b >= 0.0:
        return math.inf  # not closing
    disc = b * b - a * c
    if disc < 0.0:
        return math.inf  # passes wide
    return (-b - math.sqrt(disc)) / a


def silent_radius(age: float, speed: float, cap: float) -> float:
    """Uncertainty radius [m] of a vehicle whose last pose is `age` [s] old (a silent peer):
    how far it can have flown at `speed` [m/s] (the fastest vehicle's), at most `cap` [m]
    (its failsafe hovers it by then: SILENT_FLIGHT)."""
    return min(speed * max(age, 0.0), cap)


# relative margin on a squared length [m^2] against a squared bound: x*x + y*y and
# hypot(x, y)**2 differ by a few ulps (~1e-16 relative), so beyond it they agree which
# side of the bound the vector is on (math.hypot, which mypyc cannot compile to a C call
# and which costs as much as the rest of a peer's visit, is asked only inside it)
NEAR: Final = 1e-9


def beyond(dx: float, dy: float, bound: float) -> bool:
    """``math.hypot(dx, dy) > bound`` [m], the same answer, mostly without the hypot."""
    # a bound far below any length in use would square to a subnormal, whose rounding
    # is coarser than the margin: then the hypot
    if bound > 1e-150:
        d2, b2 = dx * dx + dy * dy, bound * bound
        if d2 > b2 * (1.0 + NEAR):
            return True
        if d2 < b2 * (1.0 - NEAR):
            return False
    return _hypot(dx, dy) > bound


_PI: Final = math.pi  # a Final: a constant in both builds, no module attribute read
_TWO_PI: Final = 2.0 * math.pi
_FOUR_PI: Final = 2.0 * _TWO_PI


def wrap(angle: float) -> float:
    """Angle [rad] wrapped to (-pi, pi]."""
    x = angle + _PI
    # the usual case first, in two tests (cheaper than the chained form in pure Python)
    if x > 0.0 and x < _TWO_PI:
        return x - _PI  # what the rest makes of it: a = x > 0
    two_pi = _TWO_PI
    # fmod(x, 2 pi), which is exact: for |x| < 4 pi it is x or x -+ 2 pi, and those
    # differences are exact too (Sterbenz), so the same float without the call (mypyc
    # has no native fmod; this runs several times a step)
    if 0.0 <= x < two_pi or -two_pi < x < 0.0:
        a = x
    elif two_pi <= x < _FOUR_PI:
        a = x - two_pi
    elif -_FOUR_PI < x <= -two_pi:
        a = x + two_pi
    else:
        a = math.fmod(x, two_pi)
    if a <= 0.0:
        a += two_pi
    return a - _PI


def next_heading(psi: float, command: float, turn_rate: float | None, dt: float) -> float:
    """The unicycle's heading [rad], wrapped, dt [s] after ``psi`` [rad] under the
    commanded heading (eq 3): turned towards it the short way, |u| <= ``turn_rate``
    [rad/s]; with no limit (``None``, the paper's assumption) the command itself."""
    if turn_rate is None:
        return wrap(command)
    err = wrap(command - psi)
    lim = turn_rate * dt
    # u = clamp(err / dt, +-turn_rate): max(-lim, min(lim, err)) without the two calls
    # (the same float, a NaN error too: it becomes lim)
    turn = err if err < lim else lim
    return wrap(psi + (turn if turn > -lim else -lim))
