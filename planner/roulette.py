"""Stochastic patrol, eqs 4-8: roulette selection over sector weights.

Theory of operation
-------------------
Each sector i has a weight W_i >= 0 with sum W_i = 1 (eq 8); the probability of
selecting it is P_i = W_i (eq 7). A draw w ~ U[0, 1) walks the sectors in order,
summing weights until the sum exceeds w; the last one added is selected. The
selected sector's weight W^s drops to 0 (eq 6) and is spread equally over the
N - 1 others (eq 5), so the sum stays 1 and a just-visited sector is unlikely
to be picked again soon.

Team extension (not in the paper, which patrols with one weight vector but
says nothing of who may draw what): the UAVs share one weight vector. A UAV's
own current sector and the sectors currently assigned to other UAVs are not
eligible for its draw; the draw is the roulette over the eligible sectors
with w scaled by their total weight (so eligible sector i is picked with
probability W_i / sum_eligible W). The update is still eqs 5-6 over all N
sectors. If every eligible weight is 0 (possible only with operator weights
that put everything on ineligible sectors), the draw is uniform over the
eligible sectors: w picks index floor(w * n_eligible).

Operator exclusion (planner.operator): an ``excluded`` set of sectors is never
eligible, whatever else the team rule says, and eq 5 spreads the selected
weight over the other *visitable* sectors only (N_v - 1 of them, N_v = N minus
the excluded), so the excluded weights stay 0 and the visitable ones sum to 1.
With no exclusion (the default) every function is exactly as above.

Pure: no I/O, no clock, no global RNG. The caller passes the draw w.
"""

from __future__ import annotations

import math
from collections.abc import Sequence, Set


def roulette(weights: Sequence[float], w: float, eligible: Sequence[bool] | None = None) -> int:
    """Index selected by the draw w in [0, 1) (eq 7 and the paper's summing rule).

    With ``eligible`` the walk skips ineligible sectors and w is scaled by the
    eligible total (team extension, see module docstring).
    """
    if not 0.0 <= w < 1.0:
        raise ValueError(f"draw w={w} is not in [0, 1)")
    n = len(weights)
    idx = [i for i in range(n) if eligible is None or eligible[i]]
    if not idx:
        raise ValueError("no eligible sector")
    total = math.fsum(weights[i] for i in idx)
    if total <= 0.0:
        return idx[min(int(w * len(idx)), len(idx) - 1)]
    threshold = w * total
    acc = 0.0
    last_positive = idx[0]
    for i in idx:
        if weights[i] <= 0.0:
            continue
        acc += weights[i]
        last_positive = i
        if acc > threshold:  # "until the sum exceeds w"
            return i
    # Rounding can leave acc a hair below threshold when w is close to 1.
    return last_positive


def update(
    weights: Sequence[float], selected: int, excluded: Set[int] = frozenset()
) -> list[float]:
    """Eqs 5-6: the selected weight goes to 0 and is spread equally over the N-1 others.

    With ``excluded`` (operator), over the N_v - 1 other visitable sectors only.
    """
    others = [i for i in range(len(weights)) if i != selected and i not in excluded]
    if not others:
        return list(weights)  # nothing to spread to: the only visitable sector keeps it all
    share = weights[selected] / len(others)  # eq 5: W^s / (N - 1), or / (N_v - 1)
    out = list(weights)
    for i in others:
        out[i] += share
    out[selected] = 0.0  # eq 6
    return out


def eligible_for(
    n: int, own: int | None, others: Sequence[int | None], excluded: Set[int] = frozenset()
) -> list[bool]:
    """Team rule: neither the UAV's own current sector nor another UAV's assigned one.

    If that leaves nothing (more UAVs than sectors allow), only ``own`` is excluded.
    Operator-``excluded`` sectors are never eligible; if ``own`` is the only visitable
    sector, it is the choice.
    """
    blocked = {s for s in others if s is not None} | set(excluded)
    if own is not None:
        blocked.add(own)
    mask = [i not in blocked for i in range(n)]
    if not any(mask):
        if not excluded:
            return [i != own for i in range(n)] if n > 1 else [True]
        visitable = [i not in excluded for i in range(n)]
        mask = [v and i != own for i, v in enumerate(visitable)]
        if not any(mask):
            mask = visitable
    return mask


def draw(
    weights: Sequence[float],
    w: float,
    own: int | None,
    others: Sequence[int | None],
    excluded: Set[int] = frozenset(),
) -> tuple[int, list[float]]:
    """One team draw: the selected sector and the weights after eqs 5-6."""
    sel = roulette(weights, w, eligible_for(len(weights), own, others, excluded))
    return sel, update(weights, sel, excluded)
