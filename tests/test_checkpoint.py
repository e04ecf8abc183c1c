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


def _state_file(tmp_path: Path, run: str = "r") -> tuple[Path, dict[str, Any]]:
    """A valid checkpoint of the paper scenario's planner for run `run`, and its JSON."""
    sc = scen.load("paper")
    core = PlannerCore(["uav1", "uav2"], params_from(sc, sc.mode), sc.seed)
    for u in ("uav1", "uav2"):
        v = next(x for x in sc.vehicles if x.id == u)
        core.step(
            0.0,
            {u: wire.Pose(stamp=0.0, uav=u, x=v.start[0], y=v.start[1], heading=0.0, speed=0.0)},
        )
    h = checkpoint.scenario_hash(scen.to_json(sc))
    path = tmp_path / "planner.json"
    checkpoint.save(path, checkpoint.snapshot(core, 1.0, h, run))
    return path, json.loads(path.read_bytes())


BAD_CHECKPOINTS: dict[str, tuple[Any, str]] = {
    # the probes: each restored, then crashed the planner mid-flight or drew nothing
    "weights 1e308": (lambda d: d.update(weights=[1e308] * 8), "weights"),
    "every sector excluded": (lambda d: d.update(excluded=list(range(8))), "visitable"),
    "no sectors": (lambda d: d.update(sectors=[], weights=[], initial_weights=[]), "0 sectors"),
    "2 weights for 8 sectors": (lambda d: d.update(weights=[0.5, 0.5]), "2 weights for 8"),
    "negative weights": (lambda d: d.update(weights=[-0.25, 0.5, 0.75, 0, 0, 0, 0, 0]), "weights"),
    "a sector that does not exist": (lambda d: d["plans"][0].update(sector=99), "sector 99"),
    "an unknown UAV": (lambda d: d["plans"][0].update(uav="ghost"), "'ghost'"),
    "rng x": (lambda d: d.update(rng='"x"'), "rng"),
}


@pytest.mark.parametrize("case", sorted(BAD_CHECKPOINTS))
def test_a_checkpoint_the_scenario_cannot_have_is_refused_at_start(
    tmp_path: Path, case: str
) -> None:
    from planner.node import Planner

    path, doc = _state_file(tmp_path)
    change, why = BAD_CHECKPOINTS[case]
    change(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(checkpoint.CheckpointError) as info:
        Planner(scen.load("paper"), "r", path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{path}: not a checkpoint") and why in msg, msg


def test_a_bad_checkpoint_or_an_unwritable_state_is_one_line_at_start(tmp_path: Path) -> None:
    """As processes: exit status 2 and one line, before the planner joins (a traceback at
    start for "rng": "x"; a traceback at the first save for a folder that is not there)."""
    path, doc = _state_file(tmp_path)
    doc["rng"] = '"x"'
    path.write_text(json.dumps(doc))
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    cases = [
        (path, "rng: not a Generator's state"),
        (tmp_path / "missing" / "p.json", "cannot write the checkpoint: No such file"),
        (blocked / "p.json", "Not a directory"),
    ]
    connect = ["--connect", hub(free_port())]
    for state, why in cases:
        r = subprocess.run(
            [sys.executable, "-m", "planner", "--state", str(state), "--run", "r", *connect],
            capture_output=True,
            text=True,
            timeout=DEADLINE,
        )
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert lines[0].startswith("planner: error: ") and why in lines[0], lines


def test_a_save_that_fails_mid_flight_refuses_changes_and_the_patrol_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A full disk at a save mid-flight was a traceback, and the UAVs held for the rest of
    the run. Now it is one line; the patrol goes on; an operator change is refused (not
    durable, so not done: the core is as before) until a save succeeds again."""
    from patrol.wire.operator import Exclude, GetStatus
    from planner import operator_node
    from planner.node import Planner

    path, _doc = _state_file(tmp_path)
    path.unlink()
    planner = Planner(scen.load("paper"), "r", path)
    core = planner.core
    full = [True]
    real_save = checkpoint.save

    def save(p: Path, cp: checkpoint.Checkpoint) -> None:
        if full[0]:
            raise OSError(28, "No space left on device")
        real_save(p, cp)

    monkeypatch.setattr(checkpoint, "save", save)
    asked = [
        (wire.encode(Exclude(sector=3, operator="t", stamp=1.0)), None),
        (wire.encode(GetStatus(operator="t", stamp=1.0)), None),
    ]
    events, out = operator_node.answer(core, asked, 5.0, planner.commit, lambda: 5.5)
    assert [e.reply.accepted for e in events] == [False, True]
    assert "not saved, so not done" in events[0].reply.reason
    assert core.excluded_sectors() == [] and out == []
    assert all(e.stamp == 5.5 for e in events)  # stamped when published
    full[0] = False
    events, _out = operator_node.answer(core, asked[:1], 6.0, planner.commit, lambda: 6.0)
    assert events[0].reply.accepted and core.excluded_sectors() == [3]
    assert checkpoint.load(path) is not None and checkpoint.load(path).excluded == [3]  # type: ignore[union-attr]


def test_a_full_disk_under_the_state_mid_flight_is_one_line_and_the_patrol_goes_on(
    tmp_path: Path,
) -> None:
    """The same with real processes and a real full disk (a 64 KB tmpfs, filled mid-run)."""
    import os
    import shutil

    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root and mount for a small tmpfs (tests/test_record_integrity.py)")
    disk = tmp_path / "disk"
    disk.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)], check=True)
    port = free_port()
    waits = ["--wait", "onboard/uav1", "--wait", "onboard/uav2", "--wait", "planner/planner"]
    run = ["--run", "r1"]
    sim_extra = ["--speedup", "5", "--duration", "100000", *run, *waits]
    procs = [
        Proc(tmp_path, "sim", "sim", *sim_args(port, "paper", *sim_extra)),
        Proc(tmp_path, "uav1", "onboard", *node_args(port, "paper", "--uav", "uav1", *run)),
        Proc(tmp_path, "uav2", "onboard", *node_args(port, "paper", "--uav", "uav2", *run)),
    ]
    state = disk / "planner.json"
    planner = Proc(
        tmp_path, "planner", "planner", *node_args(port, "paper", "--state", str(state), *run)
    )
    try:
        with bus(port) as b:
            b.until(lambda: len(b.assignments()) >= 2, "the first draws")
            with open(disk / "filler", "wb", buffering=0) as f:  # fill the disk
                try:
                    while True:
                        f.write(b"x" * 1024)
                except OSError:
                    pass
            cmd = [sys.executable, "-m", "patrol.cli", "op", "exclude", "3", "--connect", hub(port)]
            cmd += ["--timeout", "30", "--json", "--operator", "tester"]
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=DEADLINE)
            doc = json.loads(r.stdout.splitlines()[-1])
            assert not doc["accepted"] and "not saved, so not done" in doc["reason"], doc
            assert doc["state"]["excluded"] == []
            n = len(b.assignments())
            b.until(lambda: len(b.assignments()) > n + 2, "draws after the save failed")
            (disk / "filler").unlink()
            doc = _op(port, "exclude", "3")
            assert doc["state"]["excluded"] == [3]
    finally:
        codes = {p.name: p.stop() for p in [*procs, planner]}
        subprocess.run(["umount", str(disk)], check=False)
    err = planner.stderr()
    assert codes["planner"] == 0 and "Traceback" not in err, err
    assert "cannot save the checkpoint" in err and "saved the checkpoint" in err, err
