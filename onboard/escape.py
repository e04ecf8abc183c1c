"""Emergency escape for several peers at once: a search over (heading, speed) commands.

Theory of operation
-------------------
Eq 18 starts the emergency (a known peer within r_s). Eqs 19-20 then fly straight
away from *one* peer; summing the unit vectors away from several peers can point
into a third, or cancel out. Instead, every candidate command is flown forward
over a short ``horizon`` [s] with the vehicle's own kinematics (eqs 1-3; the
heading by the sim's own rule, patrol.geometry.next_heading, the command held),
against every known peer moving at its last known velocity, and the command whose
smallest predicted separation from *all* peers is largest is chosen (maximin).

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
samples), so the work is laid out for few calls: the ring offsets, speeds, sample
times, turn limits and turn-index patterns are made once per (V, turn rate, dt, K);
the cos and sin of the C + 2K distinct headings of the trajectories in one call each,
indexed by one searchsorted per call; x and y side by side on a leading axis of 2;
the peers repeated into the commands' (sample, command) layout, so that every operand
of the (peer, sample, command) pass is contiguous. Every element gets the IEEE
operations of the plain C x P x K computation in the same order (tests/test_escape.py
pins it bit for bit); the minimum, the only reduction, is exact in any order.

Positions [m, NED], headings [rad], speeds [m/s]. Pure: numpy only, no I/O.
"""

from __future__ import annotations

import functools
import math
from typing import Final, NamedTuple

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
    """The arrays that depend only on (turn rate, dt, K, C), made once."""

    t: Arr  # (K,) sample times k dt [s]
    lim: Arr  # (K, 1) turn limits turn_rate dt k [rad] (0 with no limit)
    lim_both: Arr  # (2K,) [lim, -1.0 lim]
    # the turn table is [final headings (C), right (K), left (K)]: the index of each
    # (sample, command) is that of pattern's column searchsorted(bounds, err), or the
    # command's own final heading where the column says -1 (module docstring, Speed)
    bounds: Arr  # (2K + 1,) [below -lim_K, ..., below -lim_1, lim_1, ..., lim_K, +inf]
    pattern: IntArr  # (K, 2K + 2)
    final_i: IntArr  # (1, C)
    sorted: bool  # bounds ascending (a turn rate >= 0): else _turn_index_plain
    right_i: IntArr  # (K, 1) for _turn_index_plain
    left_i: IntArr  # (K, 1)


@functools.lru_cache(maxsize=16)
def _samples(turn_rate: float | None, dt: float, steps: int, c: int) -> _Samples:
    """The _Samples of (turn rate, dt, K, C), made once (the same every control period)."""
    k = np.arange(1, steps + 1, dtype=np.float64)
    t = k * dt
    # the turn limit at time t: patrol.geometry.next_heading(psi, command, turn_rate, t)
    lim = (turn_rate if turn_rate is not None else 0.0) * t
    # err < 0 turns at sample k iff lim_k < -err iff below(-lim_k) >= err, below(y) the
    # float next below y; err > 0 iff lim_k < err. So the count of bounds below err is
    # K - (left turns) for err < 0, K + (right turns) for err >= 0, 2K + 1 for NaN
    bounds = np.concatenate((np.nextafter(-lim[::-1], -np.inf), lim, [np.inf]))
    ks = np.arange(steps)[:, None]
    code = np.arange(2 * steps + 2)[None, :]
    right, left = c + ks, c + steps + ks
    pattern = np.where(
        code < steps,
        np.where(ks < steps - code, left, -1),
        np.where(ks < code - steps, right, -1),
    )
    pattern[:, -1] = right[:, 0]  # NaN: min(lim, err) is lim, a right turn (next_heading)
    out = _Samples(
        t=t,
        lim=lim[:, None],
        lim_both=np.concatenate((lim, -1.0 * lim)),
        bounds=bounds,
        pattern=pattern,
        final_i=np.arange(c)[None, :],
        sorted=bool((bounds[1:] >= bounds[:-1]).all()),
        right_i=right,
        left_i=left,
    )
    for a in out:
        if isinstance(a, np.ndarray):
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
    pt = peers.T.copy()  # (4, P): x, y, vx, vy, rows contiguous
    at = pt[2:, :, None] * s.t  # (2, P, K): the peers at the samples, p0 + v t
    at += pt[:2, :, None]
    if peers.shape[0] >= _PRUNE_FROM:
        at, radii = _contenders(own[:2], float(speeds.max()), at, s.t, radii)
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
    (2, K, C) (eqs 1-3, the heading by patrol.geometry.next_heading, the command held)."""
    own_x, own_y, own_psi = own
    c, steps = headings.shape[0], s.t.shape[0]
    if turn_rate is None:
        trig = np.empty((2, c))
        psi = _wrap(headings, np.empty(c))  # next_heading with no limit: the command, wrapped
        np.cos(psi, out=trig[0])
        np.sin(psi, out=trig[1])
        trig *= speeds * dt  # the step of each period, speed dt (cos, sin) (eqs 1-2)
        xy = np.broadcast_to(trig[:, None, :], (2, steps, c)).cumsum(axis=1)
    else:
        # psi[c, k] = next_heading(own_psi, heading_c, turn_rate, t_k) (patrol.geometry)
        # = wrap(own_psi + clamp(err_c, +-turn_rate t_k)) takes few values: the final
        # heading of each command once its turn is done, wrap(own_psi + err_c), else
        # wrap(own_psi +- turn_rate t_k). cos and sin of those C + 2K angles (instead of
        # C K), each the same float as next_heading's: a table [final (C), right (K),
        # left (K)] and an index into it
        turn = np.empty(c + 2 * steps)
        err = turn[:c]
        # wrapped to (-pi, pi] (the sign at exactly pi matters)
        _wrap(np.subtract(headings, own_psi, out=err), err)
        if s.sorted:
            idx = np.maximum(s.pattern.take(s.bounds.searchsorted(err), axis=1), s.final_i)
        else:
            idx = _turn_index_plain(err, s)
        turn[c:] = s.lim_both
        # final own_psi + err; turning own_psi + lim, own_psi + -1.0 lim; wrapped
        _wrap(np.add(own_psi, turn, out=turn), turn)
        table = np.empty((2, c + 2 * steps))
        np.cos(turn, out=table[0])
        np.sin(turn, out=table[1])
        xy = table.take(idx, axis=1)  # (2, K, C), C-contiguous: cos psi, sin psi
        xy *= speeds * dt  # the step of each period, speed dt (cos, sin) (eqs 1-2)
        xy.cumsum(axis=1, out=xy)
    xy += np.array((own_x, own_y))[:, None, None]  # own_x + cumsum, own_y + cumsum
    return xy


def _turn_index_plain(err: Arr, s: _Samples) -> IntArr:
    """The turn table's index (K, C) from the comparisons themselves: done where
    |err| <= lim_k (the final heading), else err < 0 turns left, else (NaN too) right."""
    turning = np.where(err < 0.0, s.left_i, s.right_i)
    return np.where(np.abs(err) <= s.lim, s.final_i, turning)


def _wrap(angle: Arr, out: Arr) -> Arr:
    """patrol.geometry.wrap of every element [rad], into ``out``: the same IEEE
    operations, so the same floats."""
    np.add(angle, math.pi, out=out)
    np.fmod(out, 2.0 * math.pi, out=out)
    np.add(out, 2.0 * math.pi, out=out, where=out <= 0.0)
    np.subtract(out, math.pi, out=out)
    return out


# from this many peers on, those that cannot be the nearest are dropped first: with
# fewer, the pruning's own numpy calls cost more than the pass it shortens
_PRUNE_FROM: Final = 24


def _contenders(
    own_xy: tuple[float, float], s_max: float, at: Arr, t: Arr, radii: Arr | None
) -> tuple[Arr, Arr | None]:
    """The peers (``at``: their positions at the samples, (2, P, K); and their radii)
    that can be the nearest at some sample for some command (exact pruning).

    At sample k (time t_k) every command is within s_max t_k of its start o = ``own_xy``
    (``s_max`` the fastest command's speed [m/s]). So every command's score is at most
    U = min over q of |q(t_1) - o| - r_q + s_max t_1, and peer p's distance less its
    radius at sample k is at least |p(t_k) - o| - r_p - s_max t_k. A peer whose bound
    exceeds U at every sample is never a command's minimum: dropping it changes no
    score. The margin covers rounding.
    """
    own_x, own_y = own_xy
    dist = np.hypot(at[0] - own_x, at[1] - own_y)  # (P, K)
    if radii is not None:
        dist -= radii[:, None]
    upper = float(dist[:, 0].min()) + s_max * float(t[0])
    dist -= s_max * t
    keep = dist.min(axis=1) <= upper + 1e-9 * (1.0 + abs(upper) + abs(own_x) + abs(own_y))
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
