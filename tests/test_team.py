"""Teams of 3 to 16: no loss of separation, no deadlock, under the velocity filter.

Small versions; the 600 s runs over several seeds, the long swaps and the team Monte
Carlo are in benchmarks/team_safety.py and ``patrol batch --team N``.
"""

from __future__ import annotations

import math
from typing import Any

import msgspec
import pytest

from patrol.harness import team
from patrol.harness.inprocess import InProcess, Perturb, simulate
from patrol.wire import scenario

PAPER = scenario.load("paper")


def _swap_run(enc: team.TeamEncounter) -> InProcess:
    sc = team.team_scenario(PAPER, enc, "default", seed=1, turn_rate=3.0)
    return InProcess(sc, "default", after_script="hold")


@pytest.mark.parametrize("n", [4, 6, 8, 12])
def test_antipodal_swap_every_uav_arrives_and_keeps_r_s(n: int) -> None:
    enc = team.swap(n, PAPER.r_a)
    r = team.fly(PAPER, enc, "default", Perturb(), seed=1, turn_rate=3.0)
    assert not r.stuck, f"swap of {n}: not every UAV at its goal (deadlock)"
    assert r.min_sep > PAPER.r_s, r.min_sep
    assert r.emergencies == 0


def test_four_converging_off_centre_resolve() -> None:
    enc = team.swap(4, PAPER.r_a, rotation=0.3, turn=math.radians(25.0))
    r = team.fly(PAPER, enc, "default", Perturb(), seed=1, turn_rate=3.0)
    assert not r.stuck and r.min_sep > PAPER.r_s


def test_symmetric_swap_is_deterministic_and_keeps_its_symmetry() -> None:
    # a side preference, not random jitter: two runs are identical, and the four UAVs of a
    # symmetric swap stay symmetric (each the previous one turned by 90 deg) all the way
    a, b = _swap_run(team.swap(4, PAPER.r_a)), _swap_run(team.swap(4, PAPER.r_a))
    for _ in range(80):
        a.tick()
        b.tick()
        assert a.sim.states == b.sim.states
        s = [a.sim.states[f"uav{i}"] for i in range(1, 5)]
        for i in range(4):
            p, q = s[i], s[(i + 1) % 4]
            # q is p turned 90 deg anticlockwise in the (x, y) plane
            assert q.x == pytest.approx(-p.y, abs=1e-6) and q.y == pytest.approx(p.x, abs=1e-6)


@pytest.mark.parametrize(("n", "grid"), [(3, 4), (4, 4), (6, 5), (8, 5), (12, 6), (16, 6)])
def test_team_patrol_keeps_r_s(n: int, grid: int) -> None:
    sc = scenario.load(f"team{16 if n > 8 else 8 if n > 4 else 4}")
    sc = msgspec.structs.replace(
        sc,
        vehicles=sc.vehicles[:n],
        region=scenario.Region(grid=scenario.Grid(rows=grid, cols=grid, cell=2.0)),
        duration=60.0 if n > 8 else 120.0,
    )
    for seed in (1, 2):
        st = simulate(msgspec.structs.replace(sc, seed=seed))
        assert st.min_sep > sc.r_s, (n, seed, st.min_sep)


@pytest.mark.parametrize(
    "perturb",
    [Perturb(latency=0.2), Perturb(pose_noise=0.02), Perturb(drop=0.3)],
    ids=["latency-200ms", "noise-2cm", "drop-30%"],
)
def test_team_of_eight_keeps_r_s_under_perturbations(perturb: Perturb) -> None:
    sc = msgspec.structs.replace(scenario.load("team8"), duration=90.0)
    st = simulate(sc, perturb=perturb)
    assert st.min_sep > sc.r_s, st.min_sep


def test_swap_under_latency_arrives() -> None:
    r = team.fly(PAPER, team.swap(6, PAPER.r_a), "default", Perturb(latency=0.2), 1, 3.0)
    assert not r.stuck and r.min_sep > PAPER.r_s


def test_scenario_needs_one_more_sector_than_vehicles() -> None:
    veh = [scenario.Vehicle(id=f"u{i}", start=(2.0 * i, 0.0)) for i in range(3)]
    sc = scenario.Scenario(
        region=scenario.Region(grid=scenario.Grid(rows=1, cols=3, cell=2.0)), vehicles=veh
    )
    with pytest.raises(scenario.ScenarioError, match=r"3 visitable sectors for 3 vehicles"):
        scenario.validate(sc)
    ok = msgspec.structs.replace(
        sc, region=scenario.Region(grid=scenario.Grid(rows=1, cols=4, cell=2.0))
    )
    assert scenario.validate(ok) is ok


def test_batch_team_cli_json_and_bad_option(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from patrol.cli import main

    assert main(["batch", "--team", "3", "--encounters", "3", "--workers", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for config in ("none", "emergency", "default"):
        assert {"deadlock_rate", "min_sep", "los", "los_rate_upper95"} <= doc[config].keys()
    assert doc["default"]["los"] == 0 and doc["default"]["deadlock_rate"] == 0.0
    assert doc["settings"]["team"] == 3 and set(doc["by_kind"]) == {"swap", "converge", "random"}
    assert main(["batch", "--team", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--team" in err[0]


def _hear(core: Any, now: float, target: tuple[float, float], peers: list[Any]) -> None:
    """uav1's core hears its target and the peers' poses, each stamped ``now`` [s]."""
    from patrol.wire import Target

    core.on_target(Target(stamp=now, uav="uav1", target=target, sector=0), now)
    for q in peers:
        core.on_peer(msgspec.structs.replace(q, stamp=now))


def test_a_uav_held_by_its_peers_says_so_and_detours_right() -> None:
    """The deadlock rule (onboard.core, Held): a UAV whose filter changes every command for
    HELD_AFTER with no progress towards its target is held, its status says so, and its
    preferred velocity turns HELD_BIAS right; progress or a free path ends it."""
    from onboard.core import HELD_AFTER, OnboardCore, params_from
    from patrol.wire import Pose
    from sim.unicycle import State, step

    sc = team.team_scenario(PAPER, team.swap(4, PAPER.r_a), "default", seed=1, turn_rate=3.0)
    core = OnboardCore("uav1", params_from(sc, "uav1", "default"))
    # the target 4 m north inside a ring of 12 hovering peers, 1.2 m round it: unreachable
    wall = [
        Pose(stamp=0.0, uav=f"uav{j}", x=4.0 + 1.2 * math.cos(j * math.pi / 6),
             y=1.2 * math.sin(j * math.pi / 6), heading=0.0, speed=0.0)
        for j in range(2, 14)
    ]  # fmt: skip
    s = State(0.0, 0.0, 0.0, 0.0)
    reasons = []
    for k in range(round((HELD_AFTER + 30.0) / sc.dt)):
        now = k * sc.dt
        _hear(core, now, (4.0, 0.0), wall)
        cmd, status = core.step(now, Pose(stamp=now, uav="uav1", x=s.x, y=s.y, heading=s.psi,
                                          speed=s.v))  # fmt: skip
        if status is not None:
            reasons.append(status.reason)
        s = step(s, cmd.heading, cmd.speed, sc.dt, 3.0)
        assert min(math.hypot(s.x - q.x, s.y - q.y) for q in wall) > PAPER.r_s
    assert any(r.startswith("held by peers") for r in reasons), reasons
    assert core.held


def test_a_held_uav_squeezed_on_its_right_detours_left() -> None:
    """A UAV pinned between two hovering peers on its right (the 100-UAV swap's ring of
    arrived UAVs: one squeezed between two of them) finds its right detour blocked: held,
    it takes the left one (onboard.core, OnboardCore._detour) instead of hovering there."""
    from onboard.core import HELD_AFTER, OnboardCore, params_from
    from patrol.wire import Pose

    sc = team.team_scenario(PAPER, team.swap(4, PAPER.r_a), "default", seed=1, turn_rate=3.0)
    core = OnboardCore("uav1", params_from(sc, "uav1", "default"))
    # its target 5 m north; the peers north-east and south-east, 0.8 m off (the filter's
    # radius): free to the west only, the left of north in NED
    pins = [
        Pose(stamp=0.0, uav="uav2", x=0.55, y=0.58, heading=0.0, speed=0.0),
        Pose(stamp=0.0, uav="uav3", x=-0.55, y=0.58, heading=0.0, speed=0.0),
    ]
    cmds, reasons = [], []
    for k in range(round((HELD_AFTER + 3.0) / sc.dt)):
        now = k * sc.dt
        _hear(core, now, (5.0, 0.0), pins)
        own = Pose(stamp=now, uav="uav1", x=0.0, y=0.0, heading=-math.pi / 2, speed=0.0)
        cmd, status = core.step(now, own)
        cmds.append((cmd, core.held))
        if status is not None and core.held:
            reasons.append(status.reason)
    before = [c for c, held in cmds if not held]
    after = [c for c, held in cmds if held]
    assert before and after, "held within the run"
    assert before[-1].speed < 0.3  # slowed by the pins before (its right detour: a crawl)
    assert after[-1].speed > 0.25 and abs(after[-1].heading + math.pi / 2) < 0.3  # west
    assert reasons and reasons[-1].endswith("detour left"), reasons  # the status says so
