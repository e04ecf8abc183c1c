"""The whole team's poses and pairwise distances at one instant, for exact neighbour pruning.

Theory of operation
-------------------
An onboard step looks at every known peer: its separation (eq 18 and the emergency's
r_a exit), its staleness, the velocity filter's reach and the reaction-time trigger.
With N UAVs in one process (patrol.harness.inprocess) that is N (N - 1) peer visits in
Python per control period, most of them for peers too far away to matter. Where every
pose is known at once, one pass gives all squared distances (numpy's from NUMPY_FROM
UAVs, a loop over the pairs below, with the same float operations), and each
OnboardCore (``on_team``) then visits only the peers within the radius its own rules
can reach (``OnboardCore.scan_radius``); the others provably change no decision (the
argument is on ``OnboardCore.step``).

The squared distances here may differ from ``math.hypot``'s squared in the last bit,
so they only select; the core recomputes the separation of every selected peer as
before, and selects with a relative margin (``MARGIN``) far above that rounding.

The poses themselves are held as a ``PeerTable``: one row per UAV, its fields in flat
lists, with each velocity made once (the view's for every core of a tick, the onboard
core's own for the poses it hears one at a time), so the scan reads floats by row and
builds no object per peer.

Positions [m, NED], squared distances [m^2]. Pure: numpy only, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import numpy.typing as npt

from patrol.wire import Pose

# relative margin on a squared radius: numpy's x*x + y*y and hypot(x, y)**2 differ by a
# few ulps (~1e-16 relative); a peer this close to the edge is simply visited
MARGIN: Final = 1e-9
# From this many UAVs the view's distances are one numpy pass (pure Python: numpy costs
# less from the smallest team that has a view); compiled (patrol.runtime.native) never, as
# its loops cost less than numpy's calls: the pairs one by one below SWEEP_FROM UAVs, and
# from there a sweep along x (swept_rows), which skips the pairs far apart in x
NUMPY_FROM: Final = 2 if __file__.endswith(".py") else 1 << 30
SWEEP_FROM: Final = 32


class PeerTable:
    """Poses as flat columns, one row per UAV (``rows`` maps its id to its row).

    A plain class: compiled by mypyc its fields are native lists, read by index.
    """

    __slots__ = ("heading", "ids", "rows", "speed", "stamp", "vx", "vy", "x", "y")

    def __init__(self) -> None:
        self.ids: list[str] = []
        self.rows: dict[str, int] = {}
        self.x: list[float] = []  # [m]
        self.y: list[float] = []
        self.heading: list[float] = []  # [rad]
        self.speed: list[float] = []  # [m/s]
        self.vx: list[float] = []  # [m/s] speed (cos, sin)(heading)
        self.vy: list[float] = []
        self.stamp: list[float] = []  # [s]

    def put(self, pose: Pose) -> None:
        """Write ``pose`` into its UAV's row (a new row for a new UAV)."""
        h, s = pose.heading, pose.speed
        vx, vy = s * math.cos(h), s * math.sin(h)
        row = self.rows.get(pose.uav)
        if row is None:
            row = self.rows[pose.uav] = len(self.ids)
            self.ids.append(pose.uav)
            self.x.append(pose.x)
            self.y.append(pose.y)
            self.heading.append(h)
            self.speed.append(s)
            self.vx.append(vx)
            self.vy.append(vy)
            self.stamp.append(pose.stamp)
            return
        self.x[row], self.y[row], self.heading[row], self.speed[row] = pose.x, pose.y, h, s
        self.vx[row], self.vy[row], self.stamp[row] = vx, vy, pose.stamp


def table_of(poses: Sequence[Pose]) -> PeerTable:
    """The table of ``poses`` (one per UAV), row i the i-th: as ``put`` writes them, but in
    one loop (the simulator builds one for the team every tick)."""
    table = PeerTable()
    ids, x, y, heading, speed = table.ids, table.x, table.y, table.heading, table.speed
    vx, vy, stamp = table.vx, table.vy, table.stamp
    for q in poses:
        h, s = q.heading, q.speed
        ids.append(q.uav)
        x.append(q.x)
        y.append(q.y)
        heading.append(h)
        speed.append(s)
        vx.append(s * math.cos(h))
        vy.append(s * math.sin(h))
        stamp.append(q.stamp)
    table.rows = {u: i for i, u in enumerate(ids)}
    return table


@dataclass(frozen=True, slots=True)
class TeamView:
    """Every UAV's pose at ``stamp`` [s], in id order, with their squared distances."""

    ids: tuple[str, ...]  # sorted, the order OnboardCore.step visits its peers in
    index: Mapping[str, int]  # id -> its position in ids
    poses: Mapping[str, Pose]  # every id's pose, each stamped ``stamp``
    table: PeerTable  # the same poses, row i is ids[i]
    by_row: list[Pose]  # the same poses, the i-th ids[i]'s
    stamp: float  # [s]
    speed_max: float  # [m/s] the fastest pose's speed
    # (N, N): squared distance [m^2] between ids[i] and ids[j], +inf on the diagonal; None
    # below NUMPY_FROM UAVs, where the pairs are visited in a loop instead (_rows)
    d2: npt.NDArray[np.float64] | None
    _within: dict[float, list[list[int]]] = field(default_factory=dict)  # radius -> rows

    def within(self, i: int, radius: float) -> list[int]:
        """The indices other than i of the UAVs closer than ``radius`` [m] to ids[i] (or at
        the margin), in id order. One pass for every row per radius asked (the cores of
        one scenario ask the same)."""
        rows = self._within.get(radius)
        if rows is None:
            bound = radius * radius * (1.0 + MARGIN)
            if self.d2 is None:
                rows = self._rows(bound)
            else:
                hit = self.d2 < bound
                cols: list[int] = np.nonzero(hit)[1].tolist()  # row-major: id order
                ends: list[int] = np.cumsum(hit.sum(axis=1)).tolist()
                rows = [cols[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)]
            self._within[radius] = rows
        return rows[i]

    def pairs_below(self, d2_max: float) -> list[tuple[int, int]]:
        """Index pairs (i < j) whose squared distance is below ``d2_max`` (with the margin),
        in row-major order."""
        bound = d2_max * (1.0 + MARGIN)
        if self.d2 is None:
            return self._pairs(bound)
        if not self.d2.min() < bound:  # the usual case: no pair beats it (one reduction)
            return []
        hit_i, hit_j = np.nonzero(np.triu(self.d2 < bound, 1))
        return list(zip(hit_i.tolist(), hit_j.tolist(), strict=True))

    def _rows(self, bound: float) -> list[list[int]]:
        """Each UAV's row of ``within``: the others whose squared distance, as numpy's d2
        has it (the same float operations), is below ``bound`` [m^2], in id order."""
        xs, ys = self.table.x, self.table.y
        if len(xs) >= SWEEP_FROM and not any(x != x for x in xs):  # a NaN has no x order
            return swept_rows(xs, ys, bound)
        return paired_rows(xs, ys, bound)

    def _pairs(self, bound: float) -> list[tuple[int, int]]:
        """The pairs (i < j) whose squared distance, as numpy's d2 has it (the same float
        operations), is below ``bound`` [m^2], in row-major order."""
        return [(a, b) for a, row in enumerate(self._rows(bound)) for b in row if b > a]


def paired_rows(xs: list[float], ys: list[float], bound: float) -> list[list[int]]:
    """TeamView._rows pair by pair: row a holds each b whose squared distance from a, (xs[a]
    - xs[b])^2 + (ys[a] - ys[b])^2 as numpy's d2 has it, is below ``bound`` [m^2], in id
    order."""
    n = len(xs)
    rows: list[list[int]] = [[] for _ in range(n)]
    for a in range(n):
        xa, ya = xs[a], ys[a]
        row = rows[a]
        for b in range(a + 1, n):  # pair (a, b) goes to row a now, to row b before b's own
            dx, dy = xa - xs[b], ya - ys[b]
            if dx * dx + dy * dy < bound:
                row.append(b)
                rows[b].append(a)
    return rows


def swept_rows(xs: list[float], ys: list[float], bound: float) -> list[list[int]]:
    """paired_rows by a sweep: the UAVs in x order, each paired with those after it
    until one is further than the bound's root in x (then every later one is too), so
    the pairs far apart in x are never looked at; each row then sorted into id order.
    The same pairs: a pair below ``bound`` [m^2] is closer than its root in x, and the
    root is taken a margin larger than its rounding; the same floats for each pair."""
    n = len(xs)
    rows: list[list[int]] = [[] for _ in range(n)]
    order = sorted(range(n), key=xs.__getitem__)
    reach = math.sqrt(bound) * (1.0 + 1e-6)  # [m]
    for k in range(n):
        a = order[k]
        xa, ya = xs[a], ys[a]
        for m in range(k + 1, n):
            b = order[m]
            xb = xs[b]
            if xb - xa > reach:
                break
            dx, dy = xa - xb, ya - ys[b]  # its square as numpy's (the sign of dx is exact)
            if dx * dx + dy * dy < bound:
                rows[a].append(b)
                rows[b].append(a)
    for row in rows:
        row.sort()
    return rows


def team_view(
    ids: Sequence[str], index: Mapping[str, int], poses: Mapping[str, Pose], stamp: float
) -> TeamView:
    """The view of ``poses`` (one per id in ``ids``, sorted, each stamped ``stamp``);
    ``index`` maps each id to its position in ``ids``."""
    ps = [poses[u] for u in ids]
    table = table_of(ps)
    return TeamView(
        ids=tuple(ids),
        index=index,
        poses=poses,
        table=table,
        by_row=ps,
        stamp=stamp,
        speed_max=max(table.speed),
        d2=squared_distances(table) if len(ps) >= NUMPY_FROM else None,
    )


def squared_distances(table: PeerTable) -> npt.NDArray[np.float64]:
    """(N, N): the squared distance [m^2] between rows i and j of ``table``, +inf on the
    diagonal (one numpy pass)."""
    x = np.array(table.x)
    y = np.array(table.y)
    dx = x[:, None] - x[None, :]
    dy = y[:, None] - y[None, :]
    d2 = dx * dx + dy * dy
    np.fill_diagonal(d2, np.inf)
    return d2
