"""Emergency escape for several peers at once: a search over (heading, speed) commands.

Theory of operation
-------------------
Eq 18 starts the emergency (a known peer within r_s). Eqs 19-20 then fly straight
away from *one* peer; summing the unit vectors away from several peers can point
into a third, or cancel out. Instead, every candidate command is flown forward
over a short ``horizon`` [s] with the vehicle's own kinematics (eqs 1-3 with the
turn-rate limit, exactly as sim.unicycle.step integrates them, one control period
at a time, the command held), against every known peer moving at its last known
velocity, and the command whose smallest predicted separation from *all* peers is
largest is chosen (maximin).

Candidates, in this order (the first of equal scores wins, so the choice is
deterministic):
0. hold the present course (heading and speed): the reference of the property
   "the escape never predicts less separation than holding course";
1. hover in place (speed 0): a helicopter may stop;
2. ``n_headings`` headings evenly spaced from the straight-away-and-right heading
   (eqs 19-20 turned by the escape bias), each at V and V/2.

The samples are at the ends of the control periods 1..K (K dt = horizon): the
present separation is the same for every command, so it would tie them all.

Positions [m, NED], headings [rad], speeds [m/s]. Pure: numpy only, no I/O.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

Arr = npt.NDArray[np.float64]


def candidates(
    heading: float, speed: float, v: float, away: float, n_headings: int
) -> tuple[Arr, Arr]:
    """(headings, speeds) of the candidate commands, in the module docstring's order."""
    ring = away + (2.0 * math.pi / n_headings) * np.arange(n_headings)
    heads = np.concatenate(([heading, heading], ring, ring))
    speeds = np.concatenate(([speed, 0.0], np.full(n_headings, v), np.full(n_headings, 0.5 * v)))
    return heads, speeds


def predicted_min_separation(
    own: tuple[float, float, float],
    headings: Arr,
    speeds: Arr,
    peers: Arr,
    turn_rate: float | None,
    dt: float,
    steps: int,
    radii: Arr | None = None,
) -> Arr:
    """Smallest separation [m] from any peer over control periods 1..steps, per command.

    ``own`` = (x, y, heading); ``headings``, ``speeds`` the C commands, each held;
    ``peers`` a (P, 4) array of x, y, vx, vy at the present time. Returns shape (C,);
    +inf with no peers. ``radii`` (P,): each peer's separation counted less its radius
    [m] (a silent peer's uncertainty, onboard.core); None = 0 for all.
    """
    x0, y0, psi0 = own
    c = headings.shape[0]
    if peers.shape[0] == 0:
        return np.full(c, np.inf)
    if peers.shape[0] > 2:
        peers, radii = _contenders(x0, y0, speeds, peers, dt, steps, radii)
    # wrapped to (-pi, pi] as sim.unicycle.wrap does (the sign at exactly pi matters)
    err = math.pi - np.remainder(math.pi - (headings - psi0), 2.0 * math.pi)
    k = np.arange(1, steps + 1, dtype=np.float64)
    if turn_rate is None:
        cos_psi = np.repeat(np.cos(headings)[:, None], steps, axis=1)
        sin_psi = np.repeat(np.sin(headings)[:, None], steps, axis=1)
    else:
        # psi[c, k] = psi0 + sign(err_c) min(|err_c|, turn_rate dt k) takes few values: the
        # final heading of each command once its turn is done, else psi0 +- turn_rate dt k.
        # cos and sin of those (C + 2K angles instead of C K), each the same float as
        # computed in place, so the same values
        abs_err, sign = np.abs(err), np.sign(err)
        lim_k = turn_rate * dt * k
        done = abs_err[:, None] <= lim_k[None, :]  # min(|err|, lim k) = |err|
        final = psi0 + sign * abs_err
        right, left = psi0 + lim_k, psi0 + -1.0 * lim_k  # sign +1 and -1 while turning
        turning_cos = np.where(sign[:, None] > 0.0, np.cos(right)[None, :], np.cos(left)[None, :])
        turning_sin = np.where(sign[:, None] > 0.0, np.sin(right)[None, :], np.sin(left)[None, :])
        cos_psi = np.where(done, np.cos(final)[:, None], turning_cos)
        sin_psi = np.where(done, np.sin(final)[:, None], turning_sin)
    step = speeds[:, None] * dt
    xs = x0 + np.cumsum(step * cos_psi, axis=1)  # (C, K)
    ys = y0 + np.cumsum(step * sin_psi, axis=1)
    t = k * dt
    px = peers[:, 0:1] + peers[:, 2:3] * t[None, :]  # (P, K)
    py = peers[:, 1:2] + peers[:, 3:4] * t[None, :]
    dx = xs[:, None, :] - px[None, :, :]  # (C, P, K)
    dy = ys[:, None, :] - py[None, :, :]
    dx *= dx  # d2 = dx * dx + dy * dy, in place
    dy *= dy
    dx += dy
    if radii is not None:  # silent peers: the nearest point each may be at
        return (np.sqrt(dx) - radii[None, :, None]).reshape(c, -1).min(axis=1)
    return np.sqrt(dx.reshape(c, -1).min(axis=1))


def _contenders(
    x0: float, y0: float, speeds: Arr, peers: Arr, dt: float, steps: int, radii: Arr | None
) -> tuple[Arr, Arr | None]:
    """The peers (and their radii) that can be the nearest at some sample for some
    command (exact pruning).

    Every command's score is at most the first sample's distance to any peer q less its
    radius, itself at most |q0 - own| + (s_max + |v_q|) dt - r_q; peer p's distance less
    its radius is at least |p0 - own| - (s_max + |v_p|) steps dt - r_p over the whole
    horizon. A peer whose lower bound exceeds the smallest upper bound is never the
    minimum, so dropping it changes no score. The margin covers rounding.
    """
    dist = np.hypot(peers[:, 0] - x0, peers[:, 1] - y0)
    reach = float(speeds.max()) + np.hypot(peers[:, 2], peers[:, 3])
    r = radii if radii is not None else 0.0
    upper = float((dist + reach * dt - r).min())
    keep = dist - reach * (steps * dt) - r <= upper + 1e-9 * (abs(upper) + 1.0)
    if bool(keep.all()):
        return peers, radii
    return peers[keep], (radii[keep] if radii is not None else None)


def choose(
    own: tuple[float, float, float, float],
    peers: Arr,
    v: float,
    away: float,
    turn_rate: float | None,
    dt: float,
    horizon: float,
    n_headings: int = 24,
    radii: Arr | None = None,
) -> tuple[float, float, float, float]:
    """(heading, speed, its predicted min separation, holding course's) of the escape.

    ``own`` = (x, y, heading, speed); ``away`` [rad] the first ring heading (straight
    away and right); ``v`` = V [m/s]; ``radii`` as in predicted_min_separation.
    """
    heads, speeds = candidates(own[2], own[3], v, away, n_headings)
    steps = max(1, round(horizon / dt))
    score = predicted_min_separation(own[:3], heads, speeds, peers, turn_rate, dt, steps, radii)
    i = int(np.argmax(score))  # first of equal scores: deterministic
    return float(heads[i]), float(speeds[i]), float(score[i]), float(score[0])
