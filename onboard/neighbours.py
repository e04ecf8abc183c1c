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
# From this many UAVs the view's distances are one numpy pass; below it a plain loop over
# the pairs. Compiled (patrol.runtime.native), the loop costs less than numpy's calls up to
# about 32 UAVs; in pure Python numpy costs less from the smallest team that has a view
NUMPY_FROM: Final = 32 if not __file__.endswith(".py") else 2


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
    """The table of ``poses`` (one per UAV), row i the i-th: as ``put`` writes them, but a
    column at a time (the simulator builds one for the team every tick)."""
    table = PeerTable()
    table.ids = [q.uav for q in poses]
    table.rows = {u: i for i, u in enumerate(table.ids)}
    table.x = [q.x for q in poses]
    table.y = [q.y for q in poses]
    table.heading = [q.heading for q in poses]
    table.speed = [q.speed for q in poses]
    table.vx = [q.speed * math.cos(q.heading) for q in poses]
    table.vy = [q.speed * math.sin(q.heading) for q in poses]
    table.stamp = [q.stamp for q in poses]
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
    # below NUMPY_FROM UAVs, where the pairs are visited in a plain loop instead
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

    def _pairs(self, bound: float) -> list[tuple[int, int]]:
        """The pairs (i < j) whose squared distance, as numpy's d2 has it (the same float
        operations), is below ``bound`` [m^2], in row-major order."""
        return [(a, b) for a, row in enumerate(self._rows(bound)) for b in row if b > a]


def team_view(
    ids: Sequence[str], index: Mapping[str, int], poses: Mapping[str, Pose], stamp: float
) -> TeamView:
    """The view of ``poses`` (one per id in ``ids``, sorted, each stamped ``stamp``);
    ``index`` maps each id to its position in ``ids``."""
    ps = [poses[u] for u in ids]
    table = table_of(ps)
    d2 = None
    if len(ps) >= NUMPY_FROM:
        x = np.array(table.x)
        y = np.array(table.y)
        dx = x[:, None] - x[None, :]
        dy = y[:, None] - y[None, :]
        d2 = dx * dx + dy * dy
        np.fill_diagonal(d2, np.inf)
    return TeamView(
        ids=tuple(ids),
        index=index,
        poses=poses,
        table=table,
        by_row=ps,
        stamp=stamp,
        speed_max=max(table.speed),
        d2=d2,
    )
