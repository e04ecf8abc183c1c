"""Neighbour pruning (onboard.neighbours, OnboardCore.on_team) decides exactly as hearing
every peer one by one (OnboardCore.on_peer): the same commands and statuses every period.

The in-process simulator takes the pruned path whenever it is not perturbed; the
distributed onboard and perturbed runs take the other. Here both are fed the same poses
in dense teams (velocity filter acting, emergencies, staleness) and compared.
"""

from __future__ import annotations

import dataclasses
import math

import msgspec
import numpy as np
import pytest

from onboard import neighbours
from onboard.core import OnboardCore
from onboard.core import params_from as onboard_params
from onboard.neighbours import team_view
from patrol.harness import encounters
from patrol.harness.inprocess import InProcess
from patrol.wire import Pose, Target, scenario


def _compare(run: InProcess, sc: scenario.Scenario, mode: str, seconds: float) -> dict[str, int]:
    """Fly ``run`` on the pruned path next to full cores fed peer by peer; every output equal."""
    full = {u: OnboardCore(u, onboard_params(sc, u, mode)) for u in run.ids}
    seen = {"filtered": 0, "emergency": 0}
    for _ in range(round(seconds / sc.dt)):
        now = run.now
        poses = run.sim.poses(now)
        targets = [m for m in run.planner.step(now, poses) if isinstance(m, Target)]
        view = team_view(run._sorted, run._index, poses, now)
        for t in targets:
            run.onboard[t.uav].on_target(t, now)
            full[t.uav].on_target(t, now)
        for u in run.ids:
            pruned, ref = run.onboard[u], full[u]
            pruned.on_team(view)
            for v in run.ids:
                ref.on_peer(poses[v])  # its own pose is ignored
            got, want = pruned.step(now, poses[u]), ref.step(now, poses[u])
            assert got == want, (u, now)
            run.commands[u] = got[0]
            seen["emergency"] += pruned.mode == "emergency"
        run.sim.step(run.dt, run.commands)
        run.k += 1
    for u in run.ids:
        assert run.onboard[u].filtered == full[u].filtered
        seen["filtered"] += full[u].filtered
    return seen


@pytest.mark.parametrize(
    ("name", "mode", "seconds"),
    [("team16", "default", 40.0), ("team8", "default", 60.0), ("team16", "emergency", 40.0)],
)
def test_pruned_steps_equal_full_steps(name: str, mode: str, seconds: float) -> None:
    sc = msgspec.structs.replace(scenario.load(name), mode=mode)
    seen = _compare(InProcess(sc, mode), sc, mode, seconds)  # unperturbed: the pruned path
    # the comparison covered the paths that matter: the filter (default), the escape
    assert seen["filtered" if mode == "default" else "emergency"] > 0


def test_pairwise_escapes_equal_full_steps() -> None:
    """Two UAVs with instant turns escape past r_a within the emergency's dwell: the
    escape then flies from the nearest peer, which may lie beyond the scanned radius."""
    paper = scenario.load("paper")
    emergencies = 0
    for enc in encounters.edge_cases(paper.r_a, (0.5, 0.5)):
        vehicles = [
            msgspec.structs.replace(
                veh,
                start=leg.start,
                heading=math.atan2(leg.goal[1] - leg.start[1], leg.goal[0] - leg.start[0]),
            )
            for veh, leg in zip(paper.vehicles, (enc.uav1, enc.uav2), strict=True)
        ]
        sc = msgspec.structs.replace(
            paper,
            vehicles=vehicles,
            scripted={"uav1": [enc.uav1.goal], "uav2": [enc.uav2.goal]},
            mode="emergency",
        )
        run = InProcess(sc, "emergency", after_script="hold")
        emergencies += _compare(run, sc, "emergency", 20.0)["emergency"]
    assert emergencies > 0


@pytest.mark.parametrize("mode", ["default", "paper"])
def test_a_stale_view_decides_as_stale_peers_do(mode: str) -> None:
    """Every pose 2 s old (older than peer_timeout): silent peers in default mode, stale
    ones (hold) in paper mode; the view takes the full path and decides the same."""
    sc = scenario.load("team8")
    ids = sc.vehicle_ids()
    poses = {
        u: Pose(stamp=0.0, uav=u, x=1.5 * i, y=0.3 * i, heading=0.0, speed=0.5)
        for i, u in enumerate(ids)
    }
    now = 2.0
    view = team_view(sorted(ids), {u: i for i, u in enumerate(sorted(ids))}, poses, 0.0)
    for u in ids:
        a = OnboardCore(u, onboard_params(sc, u, mode))
        b = OnboardCore(u, onboard_params(sc, u, mode))
        tgt = Target(stamp=now, uav=u, target=(5.0, 5.0), sector=0)
        a.on_target(tgt, now)
        b.on_target(tgt, now)
        a.on_team(view)
        for v in ids:
            b.on_peer(poses[v])
        own = msgspec.structs.replace(poses[u], stamp=now)
        assert a.step(now, own) == b.step(now, own)
        if mode == "paper":
            assert a.mode == "hold" and "stale" in a.reason


def test_within_is_every_peer_inside_the_radius_in_id_order() -> None:
    ids = [f"uav{i}" for i in range(1, 13)]
    srt = sorted(ids)
    poses = {
        u: Pose(
            stamp=0.0,
            uav=u,
            x=math.cos(i) * i * 0.4,
            y=math.sin(i) * i * 0.4,
            heading=0.0,
            speed=0.0,
        )
        for i, u in enumerate(ids)
    }
    view = team_view(srt, {u: i for i, u in enumerate(srt)}, poses, 0.0)
    for i, u in enumerate(srt):
        for radius in (0.5, 1.0, 2.8):
            got = [srt[j] for j in view.within(i, radius)]
            assert got == sorted(got)
            for v in srt:
                d = math.hypot(poses[u].x - poses[v].x, poses[u].y - poses[v].y)
                if v != u and d < radius:
                    assert v in got
                if v == u:
                    assert v not in got


def test_the_loops_select_as_numpy_does() -> None:
    """Pure Python takes the view's rows from numpy's matrix, compiled from a loop over the
    pairs or, from SWEEP_FROM UAVs, a sweep along x: the same rows and pairs, peers
    exactly on a radius included (a grid of 0.5 m), in a spread team and a dense one."""
    n = 40  # at least SWEEP_FROM: the view's own loop is the sweep
    assert n >= neighbours.SWEEP_FROM
    ids = sorted(f"uav{i:02d}" for i in range(n))
    rng = np.random.default_rng(3)
    for scale in (4.0, 1.0):
        xy = np.concatenate(
            [
                rng.uniform(-scale, scale, (n // 2, 2)),
                0.5 * rng.integers(-6, 6, (n - n // 2, 2)),
            ]
        )
        poses = {
            u: Pose(stamp=0.0, uav=u, x=float(x), y=float(y), heading=0.0, speed=0.0)
            for u, (x, y) in zip(ids, xy, strict=True)
        }
        view = team_view(ids, {u: i for i, u in enumerate(ids)}, poses, 0.0)
        views = [
            dataclasses.replace(view, d2=d2, _within={})
            for d2 in (neighbours.squared_distances(view.table), None)
        ]
        xs, ys = view.table.x, view.table.y
        for radius in (0.5, 1.0, 1.5, 2.8, 20.0):
            bound = radius * radius * (1.0 + neighbours.MARGIN)
            by_numpy = [views[0].within(i, radius) for i in range(n)]
            assert [views[1].within(i, radius) for i in range(n)] == by_numpy
            assert neighbours.paired_rows(xs, ys, bound) == by_numpy
            assert neighbours.swept_rows(xs, ys, bound) == by_numpy
            assert views[1].pairs_below(radius * radius) == views[0].pairs_below(radius * radius)
        assert views[0].within(0, 20.0)  # the radii selected something


def test_a_table_of_poses_is_the_table_their_puts_write() -> None:
    """table_of writes a column at a time what PeerTable.put writes a row at a time."""
    rng = np.random.default_rng(5)
    poses = [
        Pose(
            stamp=float(t), uav=f"uav{i}", x=float(x), y=float(y), heading=float(h), speed=float(s)
        )
        for i, (t, x, y, h, s) in enumerate(rng.uniform(-4, 4, (9, 5)))
    ]
    by_put = neighbours.PeerTable()
    for pose in poses:
        by_put.put(pose)
    table = neighbours.table_of(poses)
    for col in ("ids", "rows", "x", "y", "heading", "speed", "vx", "vy", "stamp"):
        assert getattr(table, col) == getattr(by_put, col), col
