"""Local worker processes of the Monte Carlo harnesses (batch, team, evaluate)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from multiprocessing.pool import Pool


def spawn_pool(workers: int) -> Pool:
    """A pool of `workers` processes started with 'spawn' (not fork: a forked child shares
    its parent's state, Zenoh's included), each honouring ``PATROL_PURE=1``
    (patrol.runtime.native): spawned workers import the cores afresh."""
    import multiprocessing  # here: only a run with workers pays for it

    from patrol.runtime import native

    ctx = multiprocessing.get_context("spawn")
    return ctx.Pool(workers, initializer=native.honour_pure_env)
