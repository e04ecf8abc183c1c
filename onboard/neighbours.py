"""The whole team's poses and pairwise distances at one instant, for exact neighbour pruning.

Theory of operation
-------------------
An onboard step looks at every known peer: its separation (eq 18 and the emergency's
r_a exit), its staleness, the velocity filter's reach and the reaction-time trigger.
With N UAVs in one process (patrol.harness.inprocess) that is N (N - 1) peer visits in
Python per control period, most of them for peers too far away to matter. Where every
pose is known at once, one numpy pass gives all squared distances, and each
OnboardCore (``on_team``) then visits only the peers within the radius its own rules
can reach (``OnboardCore.scan_radius``); the others provably change no decision (the
argument is on ``OnboardCore.step``).

The distances here are numpy's, which may differ from ``math.hypot`` in the last bit,
so they only select; the core recomputes the separation of every selected peer as
before, and selects with a relative margin (``MARGIN``) far above that rounding.

Positions [m, NED], squared distances [m^2]. Pure: numpy only, no I/O.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from patrol.wire import Pose

# relative margin on a squared radius: numpy's x*x + y*y and hypot(x, y)**2 differ by a
# few ulps (~1e-16 relative); a peer this close to the edge is simply visited
MARGIN = 1e-9


@dataclass(frozen=True, slots=True)
class TeamView:
    """Every UAV's pose at ``stamp`` [s], in id order, with their squared distances."""

    ids: tuple[str, ...]  # sorted, the order OnboardCore.step visits its peers in
    index: Mapping[str, int]  # id -> its position in ids
    poses: Mapping[str, Pose]  # every id's pose, each stamped ``stamp``
    stamp: float  # [s]
    speed_max: float  # [m/s] the fastest pose's speed
    # (N, N): squared distance [m^2] between ids[i] and ids[j]; +inf on the diagonal
    d2: npt.NDArray[np.float64]
    _within: dict[float, list[list[str]]] = field(default_factory=dict)  # radius -> rows

    def within(self, i: int, radius: float) -> list[str]:
        """The ids other than ids[i] closer than ``radius`` [m] to it (or at the margin),
        in id order. One numpy pass for every row per radius asked (the cores of one
        scenario ask the same)."""
        rows = self._within.get(radius)
        if rows is None:
            ids = self.ids
            rows = [[] for _ in ids]
            hit_i, hit_j = np.nonzero(self.d2 < radius * radius * (1.0 + MARGIN))
            for a, b in zip(hit_i.tolist(), hit_j.tolist(), strict=True):
                rows[a].append(ids[b])  # row-major: each row in id order
            self._within[radius] = rows
        return rows[i]

    def pairs_below(self, d2_max: float) -> list[tuple[int, int]]:
        """Index pairs (i < j) whose squared distance is below ``d2_max`` (with the margin)."""
        bound = d2_max * (1.0 + MARGIN)
        if not self.d2.min() < bound:  # the usual case: no pair beats it (one reduction)
            return []
        hit_i, hit_j = np.nonzero(np.triu(self.d2 < bound, 1))
        return list(zip(hit_i.tolist(), hit_j.tolist(), strict=True))


def team_view(
    ids: Sequence[str], index: Mapping[str, int], poses: Mapping[str, Pose], stamp: float
) -> TeamView:
    """The view of ``poses`` (one per id in ``ids``, sorted, each stamped ``stamp``);
    ``index`` maps each id to its position in ``ids``."""
    ps = [poses[u] for u in ids]
    x = np.array([p.x for p in ps])
    y = np.array([p.y for p in ps])
    dx = x[:, None] - x[None, :]
    dy = y[:, None] - y[None, :]
    d2 = dx * dx + dy * dy
    np.fill_diagonal(d2, np.inf)
    return TeamView(
        ids=tuple(ids),
        index=index,
        poses=poses,
        stamp=stamp,
        speed_max=max(p.speed for p in ps),
        d2=d2,
    )
