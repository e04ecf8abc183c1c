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

Pure: no I/O, no clock, no global RNG. The caller passes the draw w.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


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


def update(weights: Sequence[float], selected: int) -> list[float]:
    """Eqs 5-6: the selected weight goes to 0 and is spread equally over the N-1 others."""
    n = len(weights)
    if n == 1:
        return [1.0]  # nothing to spread to; the single sector keeps the whole weight
    w_s = weights[selected]
    share = w_s / (n - 1)  # eq 5
    out = [w + share for w in weights]
    out[selected] = 0.0  # eq 6
    return out


def eligible_for(n: int, own: int | None, others: Sequence[int | None]) -> list[bool]:
    """Team rule: neither the UAV's own current sector nor another UAV's assigned one.

    If that leaves nothing (more UAVs than sectors allow), only ``own`` is excluded.
    """
    blocked = {s for s in others if s is not None}
    if own is not None:
        blocked.add(own)
    mask = [i not in blocked for i in range(n)]
    if not any(mask):
        mask = [i != own for i in range(n)] if n > 1 else [True]
    return mask


def draw(
    weights: Sequence[float], w: float, own: int | None, others: Sequence[int | None]
) -> tuple[int, list[float]]:
    """One team draw: the selected sector and the weights after eqs 5-6."""
    sel = roulette(weights, w, eligible_for(len(weights), own, others))
    return sel, update(weights, sel)
