"""The in-process simulator: determinism, the log contract, and the paper's Fig 5 encounter."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import msgspec

from patrol.harness.inprocess import simulate
from patrol.log import contract, reader
from patrol.log.writer import LogWriter
from patrol.wire import Assignment, Conflict, Status, scenario


def run_to_log(tmp_path: Path, sc: scenario.Scenario, name: str = "run.mcap") -> reader.Log:
    path = tmp_path / name
    with LogWriter(path, scenario.to_json(sc)) as log:
        simulate(sc, log=log)
    assert contract.check(path) == []
    return reader.read(path)


def test_log_contract_and_patrol_coverage(tmp_path: Path) -> None:
    sc = msgspec.structs.replace(scenario.load("paper"), duration=120.0)
    log = run_to_log(tmp_path, sc)
    assigns = [r.msg for r in log.records if isinstance(r.msg, Assignment)]
    assert len(assigns) > 10
    visited = {a.sector for a in assigns}
    assert visited == set(range(len(sc.sectors())))  # every sector visited in 2 minutes
    for a, b in itertools.pairwise(assigns):
        assert b.weights_before == a.weights_after  # one shared weight vector


def test_same_seed_same_decisions_other_seed_other_decisions(tmp_path: Path) -> None:
    sc = msgspec.structs.replace(scenario.load("paper"), duration=60.0)

    def decisions(s: scenario.Scenario, name: str) -> list[tuple[float, str, int, float]]:
        log = run_to_log(tmp_path, s, name)
        return [
            (r.log_time, r.msg.uav, r.msg.sector, r.msg.draw)
            for r in log.records
            if isinstance(r.msg, Assignment)
        ]

    a = decisions(sc, "a.mcap")
    assert a == decisions(sc, "b.mcap")
    assert a != decisions(msgspec.structs.replace(sc, seed=sc.seed + 1), "c.mcap")


def test_fig5_scripted_conflict_follower_yields_without_emergency(tmp_path: Path) -> None:
    # Fig 5: the follower has a conflict after its first waypoint and yields to the leader.
    base = scenario.load("paper")
    sc = msgspec.structs.replace(
        base,
        scripted={"uav1": [(1.0, 1.0), (5.0, 5.0)], "uav2": [(5.0, 1.0), (1.0, 5.0)]},
        vehicles=[
            msgspec.structs.replace(base.vehicles[0], start=(0.2, 0.2)),
            msgspec.structs.replace(base.vehicles[1], start=(5.8, 0.2)),
        ],
        duration=40.0,
    )
    log = run_to_log(tmp_path, sc)
    conflicts = [r.msg for r in log.records if isinstance(r.msg, Conflict)]
    assert any(c.event == "start" for c in conflicts)
    assert any(c.event == "release" for c in conflicts)
    modes = {(r.msg.uav, r.msg.mode) for r in log.records if isinstance(r.msg, Status)}
    assert any(m == "yield" for _, m in modes)
    assert all(m != "emergency" for _, m in modes)
    poses: dict[str, list[tuple[float, float]]] = {"uav1": [], "uav2": []}
    for r in log.records:
        if r.topic.endswith("/pose"):
            poses[r.msg.uav].append((r.msg.x, r.msg.y))  # type: ignore[attr-defined]
    sep = min(math.dist(a, b) for a, b in zip(poses["uav1"], poses["uav2"], strict=True))
    assert sep > sc.r_s  # Fig 5b: the separation stays above the safe radius


def test_default_patrol_keeps_separation_over_several_seeds() -> None:
    for seed in range(5):
        sc = msgspec.structs.replace(scenario.load("paper"), seed=seed, duration=300.0)
        st = simulate(sc)
        assert st.min_sep > sc.r_s, (seed, st.min_sep)


def test_perturbations_reach_every_channel() -> None:
    from patrol.harness.inprocess import InProcess, Perturb

    sc = scenario.load("paper")
    # everything between processes lost: no planner input, no target, no peer pose
    run = InProcess(sc, perturb=Perturb(drop=1.0))
    for _ in range(20):
        run.tick()
    assert all(ob.target is None and not ob.peers for ob in run.onboard.values())
    assert all(p.waypoint is None for p in run.planner.plans.values())
    assert all(s.v == 0.0 for s in run.sim.states.values())  # hovering: no target (hold)
    # latency: the first target arrives `latency` after the planner sent it
    run = InProcess(sc, perturb=Perturb(latency=0.5))
    arrivals = []
    for _ in range(20):
        run.tick()
        arrivals.append(run.onboard["uav1"].target is not None)
    first = arrivals.index(True)
    assert first >= 5  # 0.5 s at 10 Hz (poses to the planner and targets back are both late)


def test_emergency_layer_alone_does_not_chatter_head_on() -> None:
    # Exactly head-on with no deconfliction: straight-away escapes (eqs 19-20, paper
    # mode) ping-pong; the default's right-hand escape bias lets the UAVs slide past.
    base = scenario.load("paper")
    sc = msgspec.structs.replace(
        base,
        scripted={"uav1": [(5.8, 3.0)], "uav2": [(0.2, 3.0)]},
        vehicles=[
            msgspec.structs.replace(base.vehicles[0], start=(0.2, 3.0), heading=0.0),
            msgspec.structs.replace(base.vehicles[1], start=(5.8, 3.0), heading=math.pi),
        ],
        duration=60.0,
    )
    from patrol.harness.inprocess import InProcess

    def fly(mode: str) -> tuple[bool, int, float]:
        run = InProcess(sc, mode, after_script="hold")  # hover at the goal
        arrived = run.run_to_rest(limit=60.0)
        st = run.finish()
        return arrived, st.emergencies, st.min_sep

    arrived, n_biased, sep = fly("emergency")
    assert arrived and sep > sc.r_s and n_biased <= 10
    arrived, n_straight, _ = fly("paper")
    assert n_straight > 3 * n_biased


def test_two_new_waypoints_in_one_step_give_one_conflict(tmp_path: Path) -> None:
    # Both UAVs get their first waypoint at t = 0 on crossing paths: one conflict starts,
    # none is released at once.
    base = scenario.load("paper")
    sc = msgspec.structs.replace(
        base,
        scripted={"uav1": [(5.8, 3.0)], "uav2": [(3.0, 5.8)]},
        vehicles=[
            msgspec.structs.replace(base.vehicles[0], start=(0.2, 3.0), heading=0.0),
            msgspec.structs.replace(base.vehicles[1], start=(3.0, 0.2), heading=math.pi / 2),
        ],
        duration=1.0,
    )
    path = tmp_path / "t0.mcap"
    with LogWriter(path, scenario.to_json(sc)) as writer:
        simulate(sc, log=writer)
    log = reader.read(path)
    events = [(r.msg.event, r.log_time) for r in log.records if isinstance(r.msg, Conflict)]
    assert events == [("start", 0.0)]
