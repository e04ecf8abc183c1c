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

Speed (the onboard step runs this every control period of an emergency): numpy's
cost here is per call, not per element (C = 50 commands, P <= 15 peers, K = 15
samples), so the work is laid out for few calls: the sample times and turn limits
are made once per (turn rate, dt, K); the cos and sin of the C + 2K distinct
headings of the trajectories in one call each; both coordinates of every array
side by side on a leading axis of 2; the (sample, peer, command) pass with the
commands innermost. Every element gets the IEEE operations of the plain
C x P x K computation in the same order (tests/test_escape.py pins it bit for bit);
the minimum, the only reduction, is exact in any order.

Positions [m, NED], headings [rad], speeds [m/s]. Pure: numpy only, no I/O.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

Arr = npt.NDArray[np.float64]
IntArr = npt.NDArray[np.intp]


@functools.lru_cache(maxsize=16)
def _ring(n_headings: int) -> Arr:
    """The two rings' offsets [rad] from the first ring heading, twice (2 n,)."""
    off = (2.0 * math.pi / n_headings) * np.arange(n_headings)
    out = np.concatenate((off, off))
    out.flags.writeable = False  # shared by every call (a memo, not state)
    return out


@functools.lru_cache(maxsize=16)
def _ring_speeds(v: float, n_headings: int) -> Arr:
    """The candidates' speeds [m/s] but the first (hold course's own): 0, then V, V/2."""
    out = np.concatenate(([0.0, 0.0], np.full(n_headings, v), np.full(n_headings, 0.5 * v)))
    out.flags.writeable = False
    return out


def candidates(
    heading: float, speed: float, v: float, away: float, n_headings: int
) -> tuple[Arr, Arr]:
    """(headings, speeds) of the candidate commands, in the module docstring's order."""
    heads = np.empty(2 + 2 * n_headings)
    heads[0] = heads[1] = heading
    np.add(away, _ring(n_headings), out=heads[2:])  # away + (2 pi / n) i, for both rings
    speeds = _ring_speeds(v, n_headings).copy()
    speeds[0] = speed
    return heads, speeds


class _Samples(NamedTuple):
    """The arrays that depend only on (turn rate, dt, K, C)."""

    t: Arr  # (K,) sample times k dt [s]
    lim: Arr  # (K, 1) turn limits turn_rate dt k [rad] (0 with no limit)
    lim_both: Arr  # (2K,) [lim, -1.0 lim]
    # indices into the turn table [final headings (C), right (K), left (K)]
    final_i: IntArr  # (1, C)
    right_i: IntArr  # (K, 1)
    left_i: IntArr  # (K, 1)


@functools.lru_cache(maxsize=16)
def _samples(turn_rate: float | None, dt: float, steps: int, c: int) -> _Samples:
    """The _Samples of (turn rate, dt, K, C), made once (the same every control period)."""
    k = np.arange(1, steps + 1, dtype=np.float64)
    t = k * dt
    lim = (turn_rate if turn_rate is not None else 0.0) * dt * k
    ks = np.arange(steps)[:, None]
    out = _Samples(
        t=t,
        lim=lim[:, None],
        lim_both=np.concatenate((lim, -1.0 * lim)),
        final_i=np.arange(c)[None, :],
        right_i=c + ks,
        left_i=c + steps + ks,
    )
    for a in out:
        a.flags.writeable = False  # shared by every call (a memo, not state)
    return out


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
    c = headings.shape[0]
    if peers.shape[0] == 0:
        return np.full(c, np.inf)
    s = _samples(turn_rate, dt, steps, c)
    pt = peers.T  # (4, P): x, y, vx, vy
    at = pt[2:, :, None] * s.t  # (2, P, K): the peers at the samples, p0 + v t
    at += pt[:2, :, None]
    if peers.shape[0] >= _PRUNE_FROM:
        at, radii = _contenders(own[0], own[1], float(speeds.max()), at, s.t, radii)
    xy = _trajectories(own, headings, speeds, turn_rate, dt, s).reshape(2, 1, -1)
    # the peers in the (K, C) layout of xy, (2, P, K C): every operand of the pass below
    # contiguous (numpy's loops with a stride-0 operand are several times slower)
    d = at.repeat(c, axis=2)
    np.subtract(xy, d, out=d)  # dx, dy
    d *= d
    d2 = np.add(d[0], d[1], out=d[0])  # dx * dx + dy * dy
    if radii is not None:  # silent peers: the nearest point each may be at
        np.sqrt(d2, out=d2)
        d2 -= radii[:, None]
        return d2.min(axis=0).reshape(-1, c).min(axis=0)
    return np.sqrt(d2.min(axis=0).reshape(-1, c).min(axis=0))


def _trajectories(
    own: tuple[float, float, float],
    headings: Arr,
    speeds: Arr,
    turn_rate: float | None,
    dt: float,
    s: _Samples,
) -> Arr:
    """Own positions [m] at the ends of periods 1..K per command, x and y on axis 0:
    (2, K, C) (sim.unicycle.step, eqs 1-3, the command held)."""
    x0, y0, psi0 = own
    c, steps = headings.shape[0], s.t.shape[0]
    if turn_rate is None:
        trig = np.empty((2, c))
        np.cos(headings, out=trig[0])
        np.sin(headings, out=trig[1])
        trig *= speeds * dt  # the step of each period, speed dt (cos, sin) (eqs 1-2)
        xy = np.broadcast_to(trig[:, None, :], (2, steps, c)).cumsum(axis=1)
    else:
        # wrapped to (-pi, pi] as sim.unicycle.wrap does (the sign at exactly pi matters)
        err = headings - psi0
        np.subtract(math.pi, err, out=err)
        np.remainder(err, 2.0 * math.pi, out=err)
        np.subtract(math.pi, err, out=err)
        # psi[c, k] = psi0 + sign(err_c) min(|err_c|, turn_rate dt k) takes few values: the
        # final heading of each command once its turn is done, else psi0 +- turn_rate dt k.
        # cos and sin of those C + 2K angles (instead of C K), each the same float as
        # computed in place: a table [final (C), right (K), left (K)] and an index into it
        abs_err, sign = np.abs(err), np.sign(err)
        turn = np.empty(c + 2 * steps)
        np.multiply(sign, abs_err, out=turn[:c])
        turn[c:] = s.lim_both
        np.add(psi0, turn, out=turn)  # final psi0 + sign |err|; turning psi0 + (+-lim)
        table = np.empty((2, c + 2 * steps))
        np.cos(turn, out=table[0])
        np.sin(turn, out=table[1])
        # done (K, C): min(|err|, lim k) = |err|; sign +1 turns right, else left
        idx = np.where(abs_err <= s.lim, s.final_i, np.where(sign > 0.0, s.right_i, s.left_i))
        xy = table.take(idx, axis=1)  # (2, K, C), C-contiguous: cos psi, sin psi
        xy *= speeds * dt  # the step of each period, speed dt (cos, sin) (eqs 1-2)
        xy.cumsum(axis=1, out=xy)
    xy += np.array((x0, y0))[:, None, None]  # x0 + cumsum, y0 + cumsum
    return xy


# from this many peers on, those that cannot be the nearest are dropped first
_PRUNE_FROM = 3


def _contenders(
    x0: float, y0: float, s_max: float, at: Arr, t: Arr, radii: Arr | None
) -> tuple[Arr, Arr | None]:
    """The peers (``at``: their positions at the samples, (2, P, K); and their radii)
    that can be the nearest at some sample for some command (exact pruning).

    At sample k (time t_k) every command is within s_max t_k of its start o = (x0, y0)
    (``s_max`` the fastest command's speed [m/s]). So every command's score is at most
    U = min over q of |q(t_1) - o| - r_q + s_max t_1, and peer p's distance less its
    radius at sample k is at least |p(t_k) - o| - r_p - s_max t_k. A peer whose bound
    exceeds U at every sample is never a command's minimum: dropping it changes no
    score. The margin covers rounding.
    """
    dist = np.hypot(at[0] - x0, at[1] - y0)  # (P, K)
    if radii is not None:
        dist -= radii[:, None]
    upper = float(dist[:, 0].min()) + s_max * float(t[0])
    dist -= s_max * t
    keep = dist.min(axis=1) <= upper + 1e-9 * (1.0 + abs(upper) + abs(x0) + abs(y0))
    if keep.all():
        return at, radii
    return at[:, keep], (radii[keep] if radii is not None else None)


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
    i = int(score.argmax())  # first of equal scores: deterministic
    return float(heads[i]), float(speeds[i]), float(score[i]), float(score[0])
