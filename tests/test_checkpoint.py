"""The planner's state survives SIGKILL and a restart (planner.checkpoint, planner/node.py)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from patrol import wire
from patrol.harness.inprocess import InProcess
from patrol.wire import scenario as scen
from planner import checkpoint
from planner.core import PlannerCore, params_from
from tests.procs import DEADLINE, Proc, bus, free_port, hub, node_args, sim_args


def _drive(core: PlannerCore, poses_at: list[dict[str, wire.Pose]], t0: float) -> list[bytes]:
    """The decisions (draws, conflicts) of `core` over these poses; targets are left out: a
    restored planner re-sends every target at once (the onboards need them), by design."""
    out = []
    for i, poses in enumerate(poses_at):
        msgs = core.step(t0 + 0.1 * i, poses)
        out += [wire.encode(m) for m in msgs if not isinstance(m, wire.Target)]
    return out


def _arrivals(core: PlannerCore, t0: float, n: int) -> list[bytes]:
    """The decisions of `core` over n steps at which every UAV is at its own waypoint."""
    out = []
    for i in range(n):
        now = t0 + 0.1 * i
        poses = {}
        for u, plan in sorted(core.plans.items()):
            x, y = plan.waypoint if plan.waypoint is not None else core.positions[u]
            poses[u] = wire.Pose(stamp=now, uav=u, x=x, y=y, heading=0.0, speed=0.0)
        msgs = core.step(now, poses)
        out += [wire.encode(m) for m in msgs if not isinstance(m, wire.Target)]
    return out


@pytest.mark.parametrize("strategy", ["paper", "tempo", "reactive", "cyclic"])
def test_a_restored_core_decides_exactly_as_the_original(tmp_path: Path, strategy: str) -> None:
    """Run the paper scenario in process, checkpoint the planner mid-patrol, restore it into
    a fresh core: given the same poses, both make the same draws with the same weights. A
    strategy other than the paper's draws from its own state too (planner.strategies: last
    visits, sightings, visit counts), which the checkpoint keeps."""
    sc = scen.override(scen.load("paper"), strategy=strategy)
    sim = InProcess(sc)
    poses_log: list[dict[str, wire.Pose]] = []
    for _ in range(400):
        poses_log.append(dict(sim.sim.poses(sim.now)))
        sim.tick()
    core = sim.planner
    if core.strategy.name == "paper":  # draws happened
        assert core.weights != list(sc.initial_weights())
    else:  # (the weights are the operator's shares; the strategy counts the arrivals)
        assert sum(core.strategy.visits) > 0
    path = tmp_path / "planner.json"
    checkpoint.save(path, checkpoint.snapshot(core, sim.now, "h", ""))
    cp = checkpoint.load(path)
    assert cp is not None
    fresh = PlannerCore([], params_from(sc, sc.mode), seed=12345)  # another seed on purpose
    checkpoint.restore(fresh, cp)
    assert fresh.weights == core.weights  # exactly, not approximately
    assert checkpoint.fingerprint(fresh) == checkpoint.fingerprint(core)
    # the future: replay the last poses backwards so that UAVs arrive and draws happen
    future = list(reversed(poses_log[-300:]))
    a = _drive(core, future, sim.now)
    b = _drive(fresh, future, sim.now)
    # then every UAV at its waypoint, step after step: an arrival and a draw each time
    t1 = sim.now + 0.1 * len(future)
    a += _arrivals(core, t1, 20)
    b += _arrivals(fresh, t1, 20)
    assert a == b
    assert sum(b'"weights_after"' in m for m in a) >= 20


def test_save_is_atomic_and_a_torn_file_is_a_one_line_error(tmp_path: Path) -> None:
    sc = scen.load("paper")
    core = PlannerCore(["uav1", "uav2"], params_from(sc, sc.mode), sc.seed)
    path = tmp_path / "p.json"
    checkpoint.save(path, checkpoint.snapshot(core, 0.0, "h", ""))
    assert [p.name for p in tmp_path.iterdir()] == ["p.json"]  # no temporary left behind
    path.write_bytes(path.read_bytes()[:50])  # what a non-atomic writer could leave
    with pytest.raises(checkpoint.CheckpointError, match="not a planner checkpoint"):
        checkpoint.load(path)


def _op(port: int, *args: str) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "patrol.cli", "op", *args, "--connect", hub(port)]
    cmd += ["--timeout", "30", "--json", "--operator", "tester"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=DEADLINE)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.splitlines()[-1])
    assert doc["accepted"], doc
    return doc  # type: ignore[no-any-return]


def test_planner_sigkill_and_restart_keeps_weights_and_operator_changes(tmp_path: Path) -> None:
    port = free_port()
    scenario = "paper"
    state = tmp_path / "planner.json"
    waits = ["--wait", "onboard/uav1", "--wait", "onboard/uav2", "--wait", "planner/planner"]
    run = ["--run", "r1"]
    # a run that outlasts the test on a loaded machine: the scenario's 120 s are 24 s of wall
    # at 5x, and once the clock stopped no planner stepped (nor, then, answered: planner/node.py)
    sim_extra = ["--speedup", "5", "--duration", "100000", *run, *waits]
    procs = [
        Proc(tmp_path, "sim", "sim", *sim_args(port, scenario, *sim_extra)),
        Proc(tmp_path, "uav1", "onboard", *node_args(port, scenario, "--uav", "uav1", *run)),
        Proc(tmp_path, "uav2", "onboard", *node_args(port, scenario, "--uav", "uav2", *run)),
    ]
    args = node_args(port, scenario, "--state", str(state), *run)
    planner = Proc(tmp_path, "planner", "planner", *args)
    try:
        with bus(port) as b:
            b.until(lambda: len(b.assignments()) >= 4, "four assignments (mid-patrol)")
            _op(port, "exclude", "2")
            _op(port, "pause", "uav1")
            before = _op(port, "pause", "uav2")["state"]
            assert before["excluded"] == [2]
            planner.kill()  # SIGKILL: no finally, no flush
            b.until(lambda: "planner/planner" not in b.alive, "the planner's token to go")
            planner = Proc(tmp_path, "planner2", "planner", *args)
            b.until(lambda: "planner/planner" in b.alive, "the restarted planner")
            after = _op(port, "status")["state"]
            assert after["weights"] == before["weights"]  # exactly: floats via JSON round trip
            assert after["excluded"] == [2]
            assert {u["uav"]: u["mode"] for u in after["uavs"]} == {
                "uav1": "paused",
                "uav2": "paused",
            }
            assert "restored" in planner.stderr()
            # the patrol goes on from there: the next draw starts from the same weights
            n = len(b.assignments())
            _op(port, "resume", "uav1")
            b.until(lambda: len(b.assignments()) > n, "a draw after the restart")
            nxt = b.assignments()[n]
            assert nxt.weights_before == before["weights"]
            assert nxt.weights_after[2] == 0.0 and nxt.sector != 2
            assert math.fsum(nxt.weights_after) == pytest.approx(1.0, abs=1e-9)
    finally:
        codes = {p.name: p.stop() for p in [*procs, planner]}
    assert codes == {"sim": 0, "uav1": 0, "uav2": 0, "planner2": 0}


def test_checkpoint_of_another_scenario_is_refused(tmp_path: Path) -> None:
    sc = scen.load("paper")
    core = PlannerCore([], params_from(sc, sc.mode), sc.seed)
    state = tmp_path / "p.json"
    checkpoint.save(state, checkpoint.snapshot(core, 0.0, "not-this-scenario", ""))
    r = subprocess.run(
        [sys.executable, "-m", "planner", "--state", str(state), "--connect", hub(free_port())],
        capture_output=True,
        text=True,
        timeout=DEADLINE,
    )
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"planner: error: {state}: checkpoint of another scenario; remove it"
    ]
