"""Emergency collision avoidance, eqs 18-22.

If the separation ||r12|| <= r_s (eq 18) both UAVs head straight away from
each other (eqs 19-20) towards a target point r_a ahead (eqs 21-22). Each
onboard process computes its own half from its peers' poses: no planner is
needed.

Departures from the printed equations:
- eqs 19-20 are written with arctan of a ratio, which loses the quadrant (it
  would send both UAVs the same way half the time); atan2 is meant and used.
- With more than one peer inside the band, the escape direction is the sum of
  the unit vectors pointing away from each such peer (for one peer this is
  exactly eq 19).
- If two positions coincide the direction is undefined; the tie is broken by
  id: the UAV with the smaller id escapes east (+y), the other west, so the
  two never pick the same direction.

Positions [m] NED, headings [rad].
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Final

# math's functions bound once, as patrol.geometry binds hypot (why: there)
_hypot: Final = math.hypot
_atan2: Final = math.atan2

_EPS: Final = 1e-9  # [m] positions closer than this are treated as coincident


def escape_heading(
    own_id: str, own_xy: tuple[float, float], peers: Iterable[tuple[str, float, float]]
) -> float:
    """Heading [rad] straight away from the peers (id, x, y) (eqs 19-20 with atan2)."""
    ax = ay = 0.0
    for pid, px, py in peers:
        dx, dy = own_xy[0] - px, own_xy[1] - py  # away from this peer
        d = _hypot(dx, dy)
        if d < _EPS:
            # coincident: deterministic tie-break by id (module docstring)
            dx, dy, d = (0.0, 1.0, 1.0) if own_id < pid else (0.0, -1.0, 1.0)
        ax += dx / d
        ay += dy / d
    if _hypot(ax, ay) < _EPS:
        # Symmetric surround (peers cancel out): escape east; rare and deterministic.
        return math.pi / 2.0
    return _atan2(ay, ax)


def escape_target(own_xy: tuple[float, float], heading: float, r_a: float) -> tuple[float, float]:
    """Eqs 21-22: the point r_a ahead along the escape heading."""
    return (own_xy[0] + r_a * math.cos(heading), own_xy[1] + r_a * math.sin(heading))


def trigger_separation(
    own: tuple[float, float, float, float],
    peer: tuple[float, float, float, float],
    horizon: float,
) -> float:
    """The separation [m] that eq 18 is tested on: the smallest one over [0, horizon] [s].

    ``own`` and ``peer`` are (x, y, heading, speed) poses; both are assumed to
    keep their velocity. ``horizon`` = 0 gives the present separation (the
    paper's test).
    """
    dx, dy = peer[0] - own[0], peer[1] - own[1]
    if horizon <= 0.0:
        return _hypot(dx, dy)
    wx = peer[3] * math.cos(peer[2]) - own[3] * math.cos(own[2])
    wy = peer[3] * math.sin(peer[2]) - own[3] * math.sin(own[2])
    return closest_separation(dx, dy, wx, wy, horizon)


def closest_separation(dx: float, dy: float, wx: float, wy: float, horizon: float) -> float:
    """The smallest |d + w t| [m] over t in [0, horizon] [s]: a pair d [m] apart (peer -
    own) with relative velocity w [m/s] (peer - own), both held (trigger_separation)."""
    ww = wx * wx + wy * wy
    if ww < 1e-12:
        t = 0.0
    else:
        t = -(dx * wx + dy * wy) / ww
        t = t if t < horizon else horizon  # min(horizon, t)
        t = t if t > 0.0 else 0.0  # max(0.0, t)
    return _hypot(dx + wx * t, dy + wy * t)
