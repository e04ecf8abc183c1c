"""How the next sector is drawn: the paper's rule (eqs 4-8) and the alternatives it is compared to.

Theory of operation
-------------------
The planner calls one strategy object at every draw (``SectorStrategy.choose``): it
hands over a ``Turn`` (the uniform w drawn from the planner's seeded Generator, the
UAV's own sector and position, the other UAVs' sectors, the operator's exclusions,
the shared weights and the operator's long-run shares) and gets a ``Choice`` back:
the sector, the shared weights after the draw and the distribution the draw was made
from (recorded in the Assignment, so ``patrol report`` can measure the entropy an
intruder faces). ``STRATEGIES`` maps every name of ``NAMES`` to its class.

- ``paper`` (``PaperStrategy``): eqs 4-8 through planner.roulette.draw, the planner's
  default. The draw walks the weights (eq 7), the selected weight goes to 0 (eq 6)
  and is spread over the others (eq 5); the weights are the distribution, so none is
  recorded (``Choice.probabilities`` is None). No state but the weights.

Every other strategy (``Strategy``) is a pure function of one draw's inputs
(``Draw``: the uniform w, the UAV's own sector and position, the team-rule
eligibility mask, the operator's long-run shares, the time each sector was last
visited or will be seen) and of the region's fixed ``Geometry``; it returns the
sector and its distribution and leaves the shared weights as they are. A
stochastic one selects by inverse CDF: the first sector (in sector order) at which
the cumulative probability exceeds w.

- ``uniform``: i.i.d. over the eligible sectors in proportion to the shares.
- ``cyclic``: a fixed shortest tour (Held-Karp up to 10 sectors, else nearest
  neighbour + 2-opt); each UAV moves to the next eligible sector along it, the
  first draw of the UAV ranked r of U starting r/U of the way round (the UAVs split
  the tour). Zero entropy: the coverage optimum.
- ``reactive``: conscientious reactive (Machado et al. 2002): the eligible sector
  with the oldest last visit; ties to the nearest, then the lowest index. Zero entropy.
- ``maxent``: the Markov chain with maximum entropy rate per unit travel time
  among those whose stationary distribution is the shares and that never stay
  (George, Jafarpour and Bullo, IEEE TAC 2019, with travel times as in Duan and
  Bullo's survey, Annu. Rev. Control 2021). Its flow F_ij = pi_i P_ij has the form
  a_i K_ij b_j with K_ij = exp(-beta d_ij) off the diagonal (the maximiser of
  entropy minus beta x mean hop length under the marginals pi: Sinkhorn scaling);
  beta is the one that maximises entropy rate / mean travel time. The team rule
  restricts the row of the UAV's own sector to the eligible sectors (renormalised).
- ``tempo`` (this project's): the maxent row reweighted by how overdue each
  eligible sector will be on arrival: P_k ~ P_own,k (1 + z_k)^alpha, z_k =
  (arrival time - last seen) / (the sector's mean revisit period under the shares).
  "Last seen" includes the sectors the team's straight paths will pass within the
  detection radius of (predicted at each draw), so a sector a UAV flies over is
  not sent another UAV at once. It keeps maxent's short hops (more visits per
  second than the paper's rule, which ignores distance) and replaces the paper's
  zero weight after a visit, which gives a watching intruder a safe window, with
  a smooth preference for overdue sectors.

All strategies honour the team rule and the operator's exclusions through the
eligibility mask (planner.roulette.eligible_for). The shares are the operator's
weights (long-run visit shares), restricted to the visitable sectors.

Pure: no I/O, no clock, no global RNG; numpy only for the chain.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Collection, Sequence, Set
from dataclasses import dataclass, field
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt

from patrol.geometry import Vec
from planner import roulette

# math's functions bound once, as patrol.geometry binds hypot (why: there)
_hypot: Final = math.hypot

FloatArray = npt.NDArray[np.float64]

TEMPO_ALPHA = 2.0  # exponent of the overdue factor (tempo)
TEMPO_GAMMA = 4.0  # exponent of the share keeper (tempo)


@dataclass(frozen=True, slots=True)
class Draw:
    """One draw's inputs. Times [s], positions [m]."""

    w: float  # uniform in [0, 1)
    now: float
    own: int | None  # the UAV's current (just reached) sector
    position: Vec | None  # the UAV's position, None if unknown
    speed: float  # V [m/s]
    eligible: Sequence[bool]  # team rule and exclusions (planner.roulette.eligible_for)
    share: Sequence[float]  # operator's long-run shares, visitable sectors only, sum 1
    last_visit: Sequence[float]  # [s] last arrival at each sector (0 before any)
    last_seen: Sequence[float]  # [s] last (or predicted) time within rho of each sector
    visits: Sequence[int] = ()  # arrivals at each sector since the shares were last set
    rank: int = 0  # the UAV's index in the team (id order)
    team: int = 1  # team size


@dataclass(slots=True)
class Geometry:
    """The fixed region: waypoints [m], their distances [m], and caches of tours and chains."""

    sectors: tuple[Vec, ...]
    dist: FloatArray = field(init=False)
    _tours: dict[frozenset[int], list[int]] = field(default_factory=dict)
    _chains: dict[tuple[float, ...], FloatArray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        p = np.asarray(self.sectors, dtype=float).reshape(-1, 2)
        self.dist = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])

    def tour(self, visitable: frozenset[int]) -> list[int]:
        if visitable not in self._tours:
            self._tours[visitable] = shortest_tour(self.dist, sorted(visitable))
        return self._tours[visitable]

    def chain(self, share: Sequence[float]) -> FloatArray:
        key = tuple(share)
        if key not in self._chains:
            self._chains[key] = maxent_chain(self.dist, share)
        return self._chains[key]


# --- selection ------------------------------------------------------------------


def pick(probs: Sequence[float], w: float) -> int:
    """Inverse CDF in sector order: the first sector whose cumulative probability exceeds w."""
    acc = 0.0
    last = -1
    for i, p in enumerate(probs):
        if p <= 0.0:
            continue
        acc += p
        last = i
        if acc > w:
            return i
    if last < 0:
        raise ValueError("no sector has positive probability")
    return last  # rounding: acc a hair below w close to 1


def _normalised(x: Sequence[float]) -> list[float]:
    total = math.fsum(x)
    return [v / total for v in x]


def _on_eligible(share: Sequence[float], eligible: Sequence[bool]) -> list[float]:
    """The shares restricted to the eligible sectors (uniform over them if all are 0)."""
    w = [s if e else 0.0 for s, e in zip(share, eligible, strict=True)]
    if math.fsum(w) > 0.0:
        return _normalised(w)
    return _normalised([1.0 if e else 0.0 for e in eligible])


def _one_hot(n: int, k: int) -> list[float]:
    return [1.0 if i == k else 0.0 for i in range(n)]


# --- the strategies --------------------------------------------------------------


def uniform(d: Draw, geo: Geometry) -> tuple[int, list[float]]:
    probs = _on_eligible(d.share, d.eligible)
    return pick(probs, d.w), probs


def cyclic(d: Draw, geo: Geometry) -> tuple[int, list[float]]:
    n = len(d.eligible)
    tour = geo.tour(frozenset(i for i in range(n) if d.share[i] > 0.0 or d.eligible[i]))
    if d.own is not None and d.own in tour:
        start = tour.index(d.own) + 1
    else:  # first draw: the UAV ranked r of U starts r/U of the way round the tour
        start = round(d.rank * len(tour) / max(1, d.team))
    for j in range(len(tour)):
        k = tour[(start + j) % len(tour)]
        if d.eligible[k]:
            return k, _one_hot(n, k)
    k = next(i for i in range(n) if d.eligible[i])
    return k, _one_hot(n, k)


def reactive(d: Draw, geo: Geometry) -> tuple[int, list[float]]:
    n = len(d.eligible)

    def travel(k: int) -> float:
        if d.position is None:
            return 0.0
        return _hypot(geo.sectors[k][0] - d.position[0], geo.sectors[k][1] - d.position[1])

    best = min((k for k in range(n) if d.eligible[k]), key=lambda k: (d.last_visit[k], travel(k)))
    return best, _one_hot(n, best)


def maxent_row(d: Draw, geo: Geometry) -> list[float]:
    """The maxent chain's row of the UAV's own sector, on the eligible sectors."""
    if d.own is None or d.share[d.own] <= 0.0:
        return _on_eligible(d.share, d.eligible)
    row = geo.chain(d.share)[d.own]
    return _on_eligible(row.tolist(), d.eligible)


def maxent(d: Draw, geo: Geometry) -> tuple[int, list[float]]:
    probs = maxent_row(d, geo)
    return pick(probs, d.w), probs


def tempo(d: Draw, geo: Geometry, alpha: float | None = None) -> tuple[int, list[float]]:
    """maxent's row times (1 + z_k)^alpha: z_k = overdue time on arrival / mean revisit period."""
    alpha = TEMPO_ALPHA if alpha is None else alpha
    base = maxent_row(d, geo)
    n = len(base)
    period = revisit_periods(geo, d.share, d.speed, d.team)
    keep = share_keeper(d.share, d.visits)
    scores = []
    for k in range(n):
        if base[k] <= 0.0:
            scores.append(0.0)
            continue
        arrive = d.now + _travel(geo, d.position, k) / d.speed if d.speed > 0 else d.now
        overdue = max(0.0, arrive - d.last_seen[k])
        scores.append(base[k] * (1.0 + overdue / period[k]) ** alpha * keep[k])
    probs = _normalised(scores)
    return pick(probs, d.w), probs


def share_keeper(
    share: Sequence[float], visits: Sequence[int], gamma: float | None = None
) -> list[float]:
    """(expected / observed visits)^gamma per sector: >1 for a sector behind its share.

    Observed with a prior of 2 visits per sector spread as the shares (so the first
    visits do not swing it). The team rule and the overdue factor bend the visit
    shares away from the operator's; this feedback pulls them back (a stochastic
    approximation: the deviation shrinks as visits accumulate).
    """
    gamma = TEMPO_GAMMA if gamma is None else gamma
    n = len(share)
    if len(visits) != n or gamma == 0.0:
        return [1.0] * n
    prior = 2.0 * n
    total = sum(visits) + prior
    return [
        ((s * total) / (v + prior * s)) ** gamma if s > 0.0 else 0.0
        for s, v in zip(share, visits, strict=True)
    ]


def _travel(geo: Geometry, position: Vec | None, k: int) -> float:
    if position is None:
        return 0.0
    return _hypot(geo.sectors[k][0] - position[0], geo.sectors[k][1] - position[1])


def revisit_periods(geo: Geometry, share: Sequence[float], speed: float, team: int) -> list[float]:
    """Mean time between visits of each sector [s] if the team flew the maxent chain.

    Mean hop time under the chain's stationary flow, divided by the team size, over the share.
    """
    chain = geo.chain(share)
    pi = np.asarray(share, dtype=float)
    hop = float((pi[:, None] * chain * geo.dist).sum()) / max(speed, 1e-9)  # [s]
    rate = max(1, team) / max(hop, 1e-9)  # visits per second, whole team
    return [1.0 / (s * rate) if s > 0.0 else math.inf for s in share]


# --- the chain and the tour --------------------------------------------------------


def _sinkhorn(
    kernel: FloatArray, pi: FloatArray, b: FloatArray, iters: int = 5000
) -> tuple[FloatArray, FloatArray]:
    """The flow F = diag(a) K diag(b) with row and column sums pi, from a first guess of b;
    returns F and b (the next beta's warm start)."""
    for _ in range(iters):
        a = pi / (kernel @ b)
        b = pi / (kernel.T @ a)
        if np.abs(a * (kernel @ b) - pi).max() < 1e-13:  # row sums (columns are exact)
            break
    return a[:, None] * kernel * b[None, :], b


def entropy_rate(flow: FloatArray, pi: FloatArray) -> float:
    """Entropy rate [bits per hop] of the chain P_ij = F_ij / pi_i."""
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.where(flow > 0, flow / pi[:, None], 1.0)
        return float(-(flow * np.log2(p)).sum())


def maxent_chain(dist: FloatArray, share: Sequence[float]) -> FloatArray:
    """Transition matrix (n x n) with stationary distribution ``share``, no self-loops,
    maximising entropy rate per unit travel distance (see module docstring).

    Rows of sectors with zero share are zero. Deterministic (a fixed grid of beta).
    """
    n = len(share)
    idx = [i for i in range(n) if share[i] > 0.0]
    out = np.zeros((n, n))
    if len(idx) < 2:
        for i in idx:
            out[i, i] = 1.0
        return out
    pi = np.asarray([share[i] for i in idx], dtype=float)
    pi = pi / pi.sum()
    d = dist[np.ix_(idx, idx)]
    off = ~np.eye(len(idx), dtype=bool)
    scale = float(d[off].mean())
    best: tuple[float, FloatArray] | None = None
    b = np.ones(len(idx))
    for beta in np.linspace(0.0, 6.0, 121) / scale:
        kernel = np.where(off, np.exp(-beta * d), 0.0)
        flow, b = _sinkhorn(kernel, pi, b)
        ratio = entropy_rate(flow, pi) / float((flow * d).sum())
        if best is None or ratio > best[0]:
            best = (ratio, flow)
    assert best is not None
    chain = best[1] / pi[:, None]
    chain /= chain.sum(axis=1, keepdims=True)
    out[np.ix_(idx, idx)] = chain
    return out


def tour_length(dist: FloatArray, tour: Sequence[int]) -> float:
    return float(sum(dist[tour[i], tour[(i + 1) % len(tour)]] for i in range(len(tour))))


def shortest_tour(dist: FloatArray, nodes: Sequence[int]) -> list[int]:
    """A closed tour through ``nodes``: exact (Held-Karp) up to 10 nodes, else NN + 2-opt.

    Starts at the lowest node; deterministic.
    """
    nodes = list(nodes)
    if len(nodes) <= 3:
        return nodes
    if len(nodes) <= 10:
        return _held_karp(dist, nodes)
    tour = [nodes[0]]
    rest = set(nodes[1:])
    while rest:
        nxt = min(rest, key=lambda j: (dist[tour[-1], j], j))
        tour.append(nxt)
        rest.discard(nxt)
    improved = True
    while improved:
        improved = False
        for i, j in itertools.combinations(range(1, len(tour)), 2):
            a, b = tour[i - 1], tour[i]
            c, e = tour[j], tour[(j + 1) % len(tour)]
            if dist[a, c] + dist[b, e] < dist[a, b] + dist[c, e] - 1e-12:
                tour[i : j + 1] = tour[i : j + 1][::-1]
                improved = True
    return tour


def _held_karp(dist: FloatArray, nodes: list[int]) -> list[int]:
    m = len(nodes)
    d = dist[np.ix_(nodes, nodes)]
    cost: dict[tuple[int, int], tuple[float, int]] = {}
    for j in range(1, m):
        cost[(1 << j, j)] = (float(d[0, j]), 0)
    for size in range(2, m):
        for subset in itertools.combinations(range(1, m), size):
            bits = sum(1 << j for j in subset)
            for j in subset:
                prev = bits & ~(1 << j)
                cost[(bits, j)] = min(
                    (cost[(prev, k)][0] + float(d[k, j]), k) for k in subset if k != j
                )
    full = sum(1 << j for j in range(1, m))
    _, last = min((cost[(full, j)][0] + float(d[j, 0]), j) for j in range(1, m))
    order = []
    bits = full
    while last != 0:
        order.append(last)
        bits, last = bits & ~(1 << last), cost[(bits, last)][1]
    return [nodes[0]] + [nodes[j] for j in reversed(order)]


# the distributions of the strategies other than the paper's: (sector, distribution)
Rule = Callable[[Draw, Geometry], tuple[int, list[float]]]
RULES: dict[str, Rule] = {
    "uniform": uniform,
    "cyclic": cyclic,
    "reactive": reactive,
    "maxent": maxent,
    "tempo": tempo,
}


# --- the strategy objects the planner calls ------------------------------------------


class Turn(NamedTuple):
    """One draw's inputs from the planner. Times [s], positions [m]."""

    w: float  # uniform in [0, 1), one Generator draw
    now: float
    uav: str
    own: int | None  # the UAV's current (just reached) sector
    others: Sequence[int | None]  # the other UAVs' sectors (the team rule)
    excluded: Set[int]  # the operator's
    weights: list[float]  # the shared weights before the draw (eqs 4-8), a copy
    share: Sequence[float]  # the operator's long-run shares
    position: Vec | None  # the UAV's position, None if unknown
    speed: float  # V [m/s]
    team: Collection[str]  # every planned UAV (the rank is the UAV's place in id order)


class Choice(NamedTuple):
    sector: int
    weights: list[float]  # the shared weights after the draw
    probabilities: list[float] | None  # the draw's distribution; None: the weights (eq 7)


@dataclass(frozen=True, slots=True)
class StrategyMemory:
    """A ``Strategy``'s state (its geometry follows from the sector list)."""

    name: str
    last_visit: tuple[float, ...]
    last_seen: tuple[float, ...]
    visits: tuple[int, ...]
    share_key: tuple[float, ...]  # the shares its visit counts were started for


class SectorStrategy:
    """What the planner calls at a draw (planner.core), the same for every strategy."""

    name: str = ""

    def choose(self, t: Turn) -> Choice:
        raise NotImplementedError

    def rebase(self, now: float) -> None:
        """Time went back to ``now`` [s]: no saved time may lie after it."""

    def for_region(self, sectors: Sequence[Vec]) -> SectorStrategy:
        """The strategy for a new sector list (the operator's region)."""
        return self

    def memory(self) -> StrategyMemory | None:
        """The state a restarted planner needs (None: none but the weights)."""
        return None

    def restored(self, memory: StrategyMemory | None, sectors: Sequence[Vec]) -> SectorStrategy:
        """This strategy with ``memory`` (of the same strategy) for ``sectors``, or itself."""
        return self


class PaperStrategy(SectorStrategy):
    """The paper's rule, eqs 4-8 (planner.roulette): the shared weights are the state, so
    the sector list and rho (the other strategies' geometry) play no part."""

    def __init__(self, name: str, sectors: Sequence[Vec], rho: float) -> None:
        self.name = name

    def choose(self, t: Turn) -> Choice:
        # eq 7 over the eligible sectors (team rule), then eqs 5-6
        sel, after = roulette.draw(t.weights, t.w, t.own, t.others, t.excluded)
        return Choice(sel, after, None)


class Strategy(SectorStrategy):
    """A strategy of ``RULES`` with the little state it needs: last visits and sightings."""

    def __init__(self, name: str, sectors: Sequence[Vec], rho: float) -> None:
        if name not in RULES:
            raise ValueError(f"strategy {name!r}: not one of {', '.join(NAMES)}")
        self.name = name
        self.fn = RULES[name]
        self.geo = Geometry(tuple(sectors))
        self.rho = rho
        n = len(sectors)
        self.last_visit = [0.0] * n
        self.last_seen = [0.0] * n
        self.visits = [0] * n  # arrivals since the shares were last set (tempo's share keeper)
        self._share: tuple[float, ...] = ()

    def choose(self, t: Turn) -> Choice:
        """The shared weights stay the operator's; the draw's distribution is recorded."""
        ids = sorted(t.team)
        sel, probs = self.draw(
            t.w, t.now, t.own, t.others, t.excluded, t.share,
            t.position, t.speed, ids.index(t.uav), len(ids),
        )  # fmt: skip
        return Choice(sel, t.weights, probs)

    def rebase(self, now: float) -> None:
        self.last_visit = [min(t, now) for t in self.last_visit]
        self.last_seen = [min(t, now) for t in self.last_seen]

    def for_region(self, sectors: Sequence[Vec]) -> SectorStrategy:
        return Strategy(self.name, sectors, self.rho)

    def memory(self) -> StrategyMemory | None:
        return StrategyMemory(
            name=self.name,
            last_visit=tuple(self.last_visit),
            last_seen=tuple(self.last_seen),
            visits=tuple(self.visits),
            share_key=self._share,
        )

    def restored(self, memory: StrategyMemory | None, sectors: Sequence[Vec]) -> SectorStrategy:
        if memory is None or memory.name != self.name:
            return self
        st = Strategy(self.name, sectors, self.rho)
        st.last_visit = list(memory.last_visit)
        st.last_seen = list(memory.last_seen)
        st.visits = list(memory.visits)
        st._share = tuple(memory.share_key)
        return st

    def draw(
        self,
        w: float,
        now: float,
        own: int | None,
        others: Sequence[int | None],
        excluded: Set[int],
        share: Sequence[float],
        position: Vec | None,
        speed: float,
        rank: int,
        team: int,
    ) -> tuple[int, list[float]]:
        """The sector for a UAV that has just reached ``own`` (or has none) and the draw's
        distribution; records the visit of ``own`` and the sightings the new path predicts."""
        n = len(self.geo.sectors)
        if tuple(share) != self._share:
            self._share = tuple(share)
            self.visits = [0] * n
        if own is not None:
            self.visits[own] += 1
            self.last_visit[own] = now
            self.last_seen[own] = max(self.last_seen[own], now)
        eligible = roulette.eligible_for(n, own, others, excluded)
        visitable = [0.0 if i in excluded else s for i, s in enumerate(share)]
        if math.fsum(visitable) <= 0.0:
            visitable = [0.0 if i in excluded else 1.0 for i in range(n)]
        d = Draw(
            w=w,
            now=now,
            own=own,
            position=position,
            speed=speed,
            eligible=eligible,
            share=_normalised(visitable),
            last_visit=self.last_visit,
            last_seen=self.last_seen,
            visits=self.visits,
            rank=rank,
            team=team,
        )
        sel, probs = self.fn(d, self.geo)
        if position is not None:
            self._predict_sightings(position, sel, now, speed)
        return sel, probs

    def _predict_sightings(self, start: Vec, target: int, now: float, speed: float) -> None:
        """Sectors within rho of the straight path start -> target, at the predicted times."""
        ex, ey = self.geo.sectors[target]
        dx, dy = ex - start[0], ey - start[1]
        length = _hypot(dx, dy)
        v = speed if speed > 0.0 else math.inf
        for k, (x, y) in enumerate(self.geo.sectors):
            if length > 0.0:
                s = min(max(((x - start[0]) * dx + (y - start[1]) * dy) / length, 0.0), length)
            else:
                s = 0.0
            px, py = start[0] + dx * s / max(length, 1e-12), start[1] + dy * s / max(length, 1e-12)
            if _hypot(x - px, y - py) <= self.rho:
                self.last_seen[k] = max(self.last_seen[k], now + s / v)


# Every strategy by name (the scenario's ``strategy``, ``--strategy``): a class taking
# (name, sectors [m], rho [m]). NAMES lists them in this order.
STRATEGIES: dict[str, Callable[[str, Sequence[Vec], float], SectorStrategy]] = {
    "paper": PaperStrategy,
    **{name: Strategy for name in RULES},
}
NAMES: tuple[str, ...] = tuple(STRATEGIES)


def make(name: str, sectors: Sequence[Vec], rho: float) -> SectorStrategy:
    """The strategy called ``name`` for this sector list, detection radius ``rho`` [m]."""
    if name not in STRATEGIES:
        raise ValueError(f"strategy {name!r}: not one of {', '.join(NAMES)}")
    return STRATEGIES[name](name, sectors, rho)
