"""The emergency escape search (onboard.escape): maximin over candidate commands."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard import escape
from onboard.avoidance import escape_heading
from onboard.core import OnboardCore, OnboardParams
from patrol.geometry import next_heading
from patrol.wire import Pose
from sim.unicycle import State, step
from tests.strategies import angle

near = st.floats(min_value=-1.5, max_value=1.5, allow_nan=False)
vel = st.floats(min_value=-0.5, max_value=0.5, allow_nan=False)
peer = st.tuples(near, near, vel, vel)
turn = st.one_of(st.none(), st.floats(min_value=0.5, max_value=6.0))


@settings(max_examples=300)
@given(angle, st.floats(min_value=0.0, max_value=0.5), st.lists(peer, min_size=1, max_size=6),
       turn, angle)  # fmt: skip
def test_escape_never_predicts_less_separation_than_holding_course(
    psi: float, v: float, peers: list, turn_rate: float | None, away: float
) -> None:
    arr = np.array(peers, dtype=np.float64)
    _, _, best, hold = escape.choose((0.0, 0.0, psi, v), arr, 0.5, away, turn_rate, 0.1, 1.5)
    assert best >= hold
    # and the score of holding course is what holding course predicts
    again = escape.predicted_min_separation(
        (0.0, 0.0, psi), np.array([psi]), np.array([v]), arr, turn_rate, 0.1, 15
    )
    assert again[0] == hold


@settings(max_examples=100)
@given(angle, st.lists(peer, min_size=1, max_size=4), turn, angle)
def test_prediction_is_what_the_unicycle_flies(
    psi: float, peers: list, turn_rate: float | None, away: float
) -> None:
    arr = np.array(peers, dtype=np.float64)
    heading, speed, best, _ = escape.choose(
        (0.0, 0.0, psi, 0.5), arr, 0.5, away, turn_rate, 0.1, 1.5
    )
    s = State(0.0, 0.0, psi, 0.5)
    seps = []
    for k in range(1, 16):
        s = step(s, heading, speed, 0.1, turn_rate)  # sim.unicycle, as the sim flies it
        seps.append(
            min(
                math.hypot(s.x - (p[0] + p[2] * 0.1 * k), s.y - (p[1] + p[3] * 0.1 * k))
                for p in peers
            )
        )
    assert min(seps) == pytest.approx(best, abs=1e-9)


def test_caught_between_two_peers_it_escapes_sideways_not_into_either() -> None:
    # peers north and south, both closing: the sum of unit vectors is zero (eqs 19-20
    # would pick a default); the search flies east or west
    peers = np.array([[0.45, 0.0, -0.5, 0.0], [-0.45, 0.0, 0.5, 0.0]])
    heading, speed, best, hold = escape.choose((0.0, 0.0, 0.0, 0.5), peers, 0.5, 0.0, 3.0, 0.1, 1.5)
    assert abs(math.sin(heading)) > 0.9 and speed > 0.0
    assert best > hold


def test_onboard_emergency_beats_the_sum_of_unit_vectors_with_two_peers() -> None:
    p = OnboardParams(r_a=1.0, r_s=0.5, speed=0.5, escape_search=True, turn_rate=3.0)
    core = OnboardCore("uav1", p)
    me = Pose(stamp=0.0, uav="uav1", x=0.0, y=0.0, heading=0.0, speed=0.5)
    peers = [
        Pose(stamp=0.0, uav="uav2", x=0.45, y=0.1, heading=math.pi, speed=0.5),
        Pose(stamp=0.0, uav="uav3", x=-0.45, y=0.0, heading=0.0, speed=0.5),
    ]
    for q in peers:
        core.on_peer(q)
    cmd, _ = core.step(0.0, me)
    assert core.mode == "emergency"
    arr = np.array([[q.x, q.y, q.speed * math.cos(q.heading), q.speed * math.sin(q.heading)]
                    for q in peers])  # fmt: skip
    old = escape_heading("uav1", (0.0, 0.0), [(q.uav, q.x, q.y) for q in peers])
    pred = escape.predicted_min_separation(
        (0.0, 0.0, 0.0), np.array([cmd.heading, old, 0.0]), np.array([cmd.speed, 0.5, 0.5]),
        arr, 3.0, 0.1, 15,
    )  # fmt: skip
    assert pred[0] >= pred[1] and pred[0] >= pred[2]


far = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
# the vehicles' limits, and none at all (0 rad/s)
any_turn = st.one_of(turn, st.sampled_from([0.0, 3.0]))


def plain_scores(
    own: tuple[float, float, float],
    heads: np.ndarray,
    speeds: np.ndarray,
    arr: np.ndarray,
    turn_rate: float | None,
    dt: float,
    steps: int,
    radii: np.ndarray | None,
) -> np.ndarray:
    """The readable form of escape.predicted_min_separation: every command's heading at
    every sample by the sim's own rule (patrol.geometry.next_heading over the time to the
    sample, one scalar at a time), flown (eqs 1-3), against every peer at every sample,
    the C x P x K distances and their minimum per command."""
    x0, y0, psi = own
    k = np.arange(1, steps + 1, dtype=np.float64)
    t = k * dt
    ang = np.array([[next_heading(psi, float(h), turn_rate, float(tk)) for tk in t] for h in heads])
    xs = x0 + np.cumsum(speeds[:, None] * dt * np.cos(ang), axis=1)
    ys = y0 + np.cumsum(speeds[:, None] * dt * np.sin(ang), axis=1)
    t = k * dt
    dx = xs[:, None, :] - (arr[:, 0:1] + arr[:, 2:3] * t)[None]
    dy = ys[:, None, :] - (arr[:, 1:2] + arr[:, 3:4] * t)[None]
    if radii is not None:
        return (np.sqrt(dx * dx + dy * dy) - radii[None, :, None]).reshape(len(heads), -1).min(1)
    return np.sqrt((dx * dx + dy * dy).reshape(len(heads), -1).min(axis=1))


@settings(max_examples=400)
@given(angle, st.floats(min_value=0.0, max_value=0.5), st.lists(st.tuples(far, far, vel, vel),
       min_size=0, max_size=30), any_turn, angle, st.booleans(),
       st.sampled_from([(0.1, 15), (0.1, 1), (0.05, 30)]), st.sampled_from([24, 7, 1]))  # fmt: skip
def test_scores_equal_the_plain_c_by_p_by_k_computation(
    psi: float,
    v: float,
    peers: list,
    turn_rate: float | None,
    away: float,
    silent: bool,
    dt_steps: tuple[float, int],
    n_headings: int,
) -> None:
    """The fast form (the turn table and its index, x and y side by side, the peers
    repeated into the commands' layout, from 24 peers those that cannot be the nearest
    dropped) gives bit for bit the scores of the readable one, silent radii too: its
    headings are patrol.geometry.next_heading's."""
    arr = np.array(peers, dtype=np.float64).reshape(-1, 4)
    radii = np.abs(arr[:, 0] * 0.3) if silent else None  # some radius per peer [m]
    dt, steps = dt_steps
    heads, speeds = escape.candidates(psi, v, 0.5, away, n_headings)
    own = (0.3, -0.2, psi)
    got = escape.predicted_min_separation(own, heads, speeds, arr, turn_rate, dt, steps, radii)
    if arr.shape[0] == 0:
        assert np.all(np.isinf(got))
        return
    want = plain_scores(own, heads, speeds, arr, turn_rate, dt, steps, radii)
    assert np.array_equal(got, want)
    # and choose picks the first of the largest of those scores
    h, s, best, hold = escape.choose(
        (*own, v), arr, 0.5, away, turn_rate, dt, dt * steps, n_headings, radii
    )
    i = int(np.argmax(want))
    assert (h, s, best, hold) == (heads[i], speeds[i], want[i], want[0])


@settings(max_examples=300)
@given(st.lists(st.one_of(angle, st.sampled_from([0.0, math.pi, 0.3, -0.3, 0.9])), min_size=1,
       max_size=60), st.one_of(st.floats(min_value=0.0, max_value=40.0), st.just(3.0)),
       st.sampled_from([(0.1, 15), (0.1, 1), (0.05, 30)]))  # fmt: skip
def test_turn_index_by_searchsorted_is_the_comparisons(
    errs: list, turn_rate: float, dt_steps: tuple[float, int]
) -> None:
    """The turn table's index from one searchsorted into the cached pattern is the one the
    comparisons give (done where |err| <= turn_rate dt k, else right for err > 0), exact
    ties with the turn limits and NaN included."""
    dt, steps = dt_steps
    lim = turn_rate * dt * np.arange(1, steps + 1, dtype=np.float64)
    err = np.concatenate((errs, lim[:3], -lim[:3], [math.nan]))  # ties with the limits
    s = escape._samples(turn_rate, dt, steps, err.shape[0])
    assert s.sorted
    fast = np.maximum(s.pattern.take(s.bounds.searchsorted(err), axis=1), s.final_i)
    assert np.array_equal(fast, escape._turn_index_plain(err, s))


def test_candidates_are_the_documented_commands() -> None:
    heads, speeds = escape.candidates(0.3, 0.2, 0.5, -1.0, 4)
    ring = -1.0 + (2.0 * math.pi / 4) * np.arange(4)
    assert np.array_equal(heads, np.concatenate(([0.3, 0.3], ring, ring)))
    assert np.array_equal(speeds, [0.2, 0.0, 0.5, 0.5, 0.5, 0.5, 0.25, 0.25, 0.25, 0.25])
    # the memoised ring arrays are not handed out to be changed
    heads[2] = speeds[2] = 99.0
    again, speeds2 = escape.candidates(0.3, 0.2, 0.5, -1.0, 4)
    assert again[2] == ring[0] and speeds2[2] == 0.5
