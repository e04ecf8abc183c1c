"""The distributed system: real sim, planner, onboard and recorder processes over loopback Zenoh."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

from patrol import wire
from patrol.log import contract, reader
from patrol.log.recover import read_complete
from tests.procs import (
    DEADLINE,
    Proc,
    bus,
    dropped_in_summary,
    free_port,
    hub,
    node_args,
    sim_args,
    wait_for,
)

GRID = """
[region.grid]
rows = 3
cols = 3
cell = 2.0
exclude = [[1, 1]]
"""

# Perpendicular legs through the same point at the same time, then patrol: the
# planner deconflicts (conflict start and release), then assigns sectors.
CROSSING = (
    """
name = "crossing-test"
seed = 7
duration = 30.0
"""
    + GRID
    + """
[[vehicles]]
id = "uav1"
start = [0.2, 3.0]
speed = 0.5

[[vehicles]]
id = "uav2"
start = [3.0, 0.2]
heading = 1.5707963267948966
speed = 0.5

[scripted]
uav1 = [[5.8, 3.0]]
uav2 = [[3.0, 5.8]]
"""
)

# Nearly head-on along x = 3 with no deconfliction (mode "emergency"): only the
# onboard emergency layer keeps them apart. A long target_timeout keeps both
# flying their last target when the planner is gone.
HEADON = (
    """
name = "headon-test"
seed = 3
duration = 120.0
mode = "emergency"
target_timeout = 1000.0
"""
    + GRID
    + """
[[vehicles]]
id = "uav1"
start = [3.0, 0.2]
heading = 1.5707963267948966
speed = 0.5

[[vehicles]]
id = "uav2"
start = [3.1, 5.8]
heading = -1.5707963267948966
speed = 0.5

[scripted]
uav1 = [[3.0, 5.8]]
uav2 = [[3.1, 0.2]]
"""
)


def _scenario(tmp: Path, text: str, name: str) -> str:
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return str(path)


def _up(tmp: Path, port: int, scenario: str, log: Path, *extra: str) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "patrol.cli", "up", "--scenario", scenario, "--log", str(log)]
    cmd += ["--hub", hub(port), "--no-status", *extra]
    return subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=open(tmp / "up.stdout", "wb"),
        stderr=open(tmp / "up.stderr", "wb"),
    )


def _log_checks(path: Path) -> reader.Log:
    """What every log must pass, in-process or distributed."""
    assert contract.check(path) == []
    log = reader.read(path)
    topics = {r.topic for r in log.records}
    for t in (wire.ASSIGNMENT_KEY, wire.CONFLICT_KEY):
        assert t in topics
    for u in ("uav1", "uav2"):
        assert wire.pose_key(u) in topics
    sc = reader.read(path).scenario_json
    r_s = float(__import__("json").loads(sc)["r_s"])
    latest: dict[float, dict[str, wire.Pose]] = {}
    for r in reader.iter_topic(log, f"{wire.PREFIX}/uav/"):
        if isinstance(r.msg, wire.Pose):
            latest.setdefault(r.msg.stamp, {})[r.msg.uav] = r.msg
    seps = [
        math.hypot(p["uav1"].x - p["uav2"].x, p["uav1"].y - p["uav2"].y)
        for p in latest.values()
        if len(p) == 2
    ]
    assert len(seps) > 100
    assert min(seps) > r_s
    return log


def test_patrol_up_log_passes_the_same_checks_as_simulate(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path, CROSSING, "crossing")
    sim_log = tmp_path / "inproc.mcap"
    rc = subprocess.run(
        [
            sys.executable,
            "-m",
            "patrol.cli",
            "simulate",
            "--scenario",
            scenario,
            "--log",
            str(sim_log),
        ],
        capture_output=True,
        timeout=DEADLINE,
    ).returncode
    assert rc == 0
    _log_checks(sim_log)

    log_path = tmp_path / "up.mcap"
    up = _up(tmp_path, free_port(), scenario, log_path, "--speedup", "10")
    assert up.wait(DEADLINE * 2) == 0, (tmp_path / "up.stderr").read_text()
    log = _log_checks(log_path)
    topics = {r.topic for r in log.records}
    for u in ("uav1", "uav2"):
        for key in (wire.state_key(u), wire.command_key(u), wire.status_key(u), wire.target_key(u)):
            assert key in topics
    conflicts = [r.msg for r in log.records if isinstance(r.msg, wire.Conflict)]
    assert any(c.event == "start" for c in conflicts)
    assert any(isinstance(r.msg, wire.Assignment) for r in log.records)
    # the run covered the whole duration, and the summary says so
    clock = [r.msg.stamp for r in log.records if r.topic == wire.CLOCK_KEY]
    assert max(clock) >= 29.8
    out = (tmp_path / "up.stdout").read_text()
    assert "min separation" in out and "log:" in out


def _bad_payloads(key: str) -> list[bytes]:
    kind = wire.type_of_key(key)
    assert kind is not None
    uav = wire.uav_of_key(key) or "uav1"
    fields = {
        wire.Pose: '"uav":"%s","x":%s,"y":1.0,"heading":0.0,"speed":0.5',
        wire.Command: '"uav":"%s","heading":%s,"speed":0.5',
        wire.Target: '"uav":"%s","target":[%s,1.0]',
        wire.Clock: '"speedup":1.0,"x%s":%s',
    }[kind]
    good = ("{" + '"stamp":1.0,' + fields + "}") if kind is not wire.Clock else None
    out = [b"{not json", b"[]", b"\xff\xfe"]
    if good is not None:
        out += [
            (good % (uav, "NaN")).encode(),  # NaN: not JSON
            (good % (uav, "1e999")).encode(),  # decodes to inf: out of bounds
            ("{" + (fields % (uav, "1.0")) + "}").encode(),  # missing stamp
            (good % ("uav2" if uav == "uav1" else "uav1", "1.0")).encode(),  # uav != key
        ]
    else:
        out += [b'{"stamp": NaN}', b'{"stamp": 1e999}', b'{"speedup": 1.0}', b'{"stamp": -1}']
    return out


def test_malformed_messages_are_dropped_counted_and_harmless(tmp_path: Path) -> None:
    port = free_port()
    scenario = _scenario(tmp_path, CROSSING.replace("duration = 30.0", "duration = 90.0"), "c")
    log_path = tmp_path / "up.mcap"
    up = _up(tmp_path, port, scenario, log_path, "--speedup", "10")
    # every key a process subscribes to, plus UAVs that are not in the scenario
    keys = [wire.CLOCK_KEY]
    for u in ("uav1", "uav2"):
        keys += [wire.state_key(u), wire.command_key(u), wire.pose_key(u), wire.target_key(u)]
    ghost = {
        wire.pose_key("ghost"): wire.Pose(stamp=1.0, uav="ghost", x=1, y=1, heading=0, speed=0),
        wire.command_key("ghost"): wire.Command(stamp=1.0, uav="ghost", heading=0, speed=0),
        wire.target_key("ghost"): wire.Target(stamp=1.0, uav="ghost", target=(1, 1)),
    }
    # (process, key) pairs whose rejection must show on stderr
    per_key = {
        "sim": [wire.command_key("uav1"), wire.command_key("uav2"), wire.command_key("ghost")],
        "planner": [wire.CLOCK_KEY, wire.pose_key("uav1"), wire.pose_key("ghost")],
        "onboard uav1": [wire.state_key("uav1"), wire.pose_key("uav2"), wire.target_key("uav1")],
        "onboard uav2": [wire.state_key("uav2"), wire.pose_key("uav1"), wire.pose_key("ghost")],
    }
    err_path = tmp_path / "up.stderr"

    def reported(proc: str, key: str) -> bool:
        return (
            re.search(rf"^{proc}: dropped {re.escape(key)}: ", err_path.read_text(), re.M)
            is not None
        )

    sent = 0
    try:
        with bus(port) as b:
            b.until(lambda: b.t >= 2.0, "the clock to run")
            # The recorder must get every message put here. In the peer mesh a sample goes
            # over a direct link only (a peer does not forward another's), and put_matched's
            # match may be the sim's alone while gossip has not yet linked this session to
            # the recorder: wait until the recorder's own subscription (patrol/**) matches
            # a key that no other process subscribes to (nothing is put on it).
            probe = b.session.declare_publisher(f"{wire.PREFIX}/test/probe")
            wait_for(lambda: probe.matching_status.matching, "a direct link to the recorder")
            probe.undeclare()
            for key in keys:
                for payload in _bad_payloads(key):
                    b.put_matched(key, payload)
                    sent += 1
            for key, msg in ghost.items():
                b.put_matched(key, wire.encode(msg))
                sent += 1
            # a leader that is not in the scenario, on the planner's own event key
            bad = wire.Conflict(stamp=1.0, leader="ghost", follower="uav1", intersection=(1, 1))
            b.put_matched(wire.CONFLICT_KEY, wire.encode(bad))
            sent += 1
            # State and clock are rings of one (the newest wins): a bad sample can be
            # overwritten by the next good one before the process reads it, and is then
            # never seen. Re-send until each process has reported one (deadline polling).
            for proc, pkeys in per_key.items():
                for key in pkeys:
                    payload = ghost[key] if key in ghost else _bad_payloads(key)[0]
                    if isinstance(payload, msgspec.Struct):
                        payload = wire.encode(payload)

                    def seen(proc: str = proc, key: str = key, payload: bytes = payload) -> bool:
                        nonlocal sent
                        if reported(proc, key):
                            return True
                        b.put_matched(key, payload)
                        sent += 1
                        return False

                    wait_for(seen, f"{proc} to report a bad message on {key}", DEADLINE)
            assert b.t < 89.0, "the run ended before the injection finished"
        rc = up.wait(DEADLINE * 2)
    finally:
        if up.poll() is None:
            up.kill()
    err = err_path.read_text()
    assert rc == 0, err
    assert "Traceback" not in err

    # the recorder subscribes to everything: it rejected every bad message
    assert dropped_in_summary(err, "recorder") == sent
    for proc in per_key:
        assert dropped_in_summary(err, proc) > 0
    assert "unknown UAV 'ghost'" in err
    assert "malformed JSON" in err
    # the run went on unharmed: full duration, a clean log, separation kept
    log = _log_checks(log_path)
    assert max(r.msg.stamp for r in log.records if r.topic == wire.CLOCK_KEY) >= 89.8
    assert log.bad == 0


def test_planner_killed_emergency_keeps_separation_and_restart_resumes(tmp_path: Path) -> None:
    port = free_port()
    scenario = _scenario(tmp_path, HEADON, "headon")
    waits = ["--wait", "onboard/uav1", "--wait", "onboard/uav2", "--wait", "planner/planner"]
    procs = [
        Proc(tmp_path, "sim", "sim", *sim_args(port, scenario, "--speedup", "2", *waits)),
        Proc(tmp_path, "onboard uav1", "onboard", *node_args(port, scenario, "--uav", "uav1")),
        Proc(tmp_path, "onboard uav2", "onboard", *node_args(port, scenario, "--uav", "uav2")),
    ]
    planner = Proc(tmp_path, "planner", "planner", *node_args(port, scenario))
    try:
        with bus(port) as b:
            b.until(
                lambda: {t.uav for t in b.targets} == {"uav1", "uav2"} and b.t > 0.5,
                "targets for both UAVs",
            )
            assert b.sep() > 2.0, "they must still be converging when the planner dies"
            planner.kill()
            b.until(lambda: "planner/planner" not in b.alive, "the planner's token to go")
            t_kill = b.t
            # Each onboard decides on its own from the poses it has heard: usually both
            # escape, but one may start first and, escaping, keep the other out of r_s.
            b.until(
                lambda: any(s.mode == "emergency" and s.stamp > t_kill for s in b.statuses),
                "an onboard in emergency",
            )
            # both passed each other (uav1 now north of uav2) with the planner still dead
            b.until(
                lambda: b.latest["uav1"].y > b.latest["uav2"].y + 1.0,
                "the UAVs to pass each other",
            )
            assert not [e for e in b.events if getattr(e, "stamp", 0.0) > t_kill]
            assert b.min_sep > 0.3  # d_collision of the scenario
            # restart: the patrol resumes with fresh assignments
            planner = Proc(tmp_path, "planner2", "planner", *node_args(port, scenario))
            b.until(lambda: "planner/planner" in b.alive, "the new planner's token")
            t_restart = b.t
            b.until(
                lambda: (
                    {a.uav for a in b.assignments() if a.stamp >= t_restart} == {"uav1", "uav2"}
                ),
                "assignments from the restarted planner",
            )
            assert b.min_sep > 0.3
    finally:
        codes = {p.name: p.stop() for p in [*procs, planner]}
    assert codes == {"sim": 0, "onboard uav1": 0, "onboard uav2": 0, "planner2": 0}


def test_recorder_sigkill_leaves_a_readable_first_second(tmp_path: Path) -> None:
    port = free_port()
    scenario = _scenario(tmp_path, CROSSING, "crossing")
    log_path = tmp_path / "killed.mcap"
    procs = [
        Proc(tmp_path, "sim", "sim", *sim_args(port, scenario, "--wait", "recorder/recorder")),
        Proc(
            tmp_path,
            "recorder",
            "recorder",
            *node_args(port, scenario, "--log", str(log_path)),
        ),
    ]
    try:

        def flushed_a_second() -> bool:
            clocks = [t for k, t, _ in read_complete(log_path) if k == wire.CLOCK_KEY]
            return bool(clocks) and max(clocks) >= 1.0

        wait_for(lambda: log_path.exists() and flushed_a_second(), "a flushed second of log")
        procs[1].kill()
    finally:
        for p in procs:
            p.stop()
    records = list(read_complete(log_path))
    clocks = sorted(
        wire.decode(k, data).stamp  # type: ignore[attr-defined]
        for k, _t, data in records
        if k == wire.CLOCK_KEY
    )
    # the first second is complete: every clock tick 0.0, 0.1, ..., 1.0
    assert [round(c, 1) for c in clocks[:11]] == [round(0.1 * i, 1) for i in range(11)]
    for k, t, data in records:
        kind = wire.type_of_key(k)
        if kind is not None:
            assert wire.decode(k, data).stamp == pytest.approx(t)  # type: ignore[attr-defined]


def _children(pid: int) -> dict[str, int]:
    """Child pids of `pid` by module name (Linux /proc)."""
    out: dict[str, int] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        for c in (task / "children").read_text().split():
            argv = Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0")
            if b"-m" in argv:
                out[argv[argv.index(b"-m") + 1].decode()] = int(c)
    return out


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_patrol_up_exits_non_zero_when_a_process_dies(tmp_path: Path) -> None:
    import os
    import signal

    port = free_port()
    scenario = _scenario(tmp_path, CROSSING.replace("duration = 30.0", "duration = 600.0"), "c")
    up = _up(tmp_path, port, scenario, tmp_path / "up.mcap", "--speedup", "2")
    try:
        with bus(port) as b:
            b.until(lambda: b.t >= 1.0, "the clock to run")
        planner = _children(up.pid)["planner"]
        os.kill(planner, signal.SIGKILL)
        rc = up.wait(DEADLINE)
    finally:
        if up.poll() is None:
            up.kill()
    assert rc == 1
    err = (tmp_path / "up.stderr").read_text()
    assert "patrol up: process died: planner" in err
    # the others were stopped cleanly and the log was finalised
    assert "process died: recorder" not in err and "process died: sim" not in err
    log = reader.read(tmp_path / "up.mcap")  # finalised: the seeking reader opens it
    assert max(r.msg.stamp for r in log.records if r.topic == wire.CLOCK_KEY) >= 1.0


THREE = """
name = "three-test"
seed = 7
duration = 40.0

[region.grid]
rows = 4
cols = 4
cell = 2.0
exclude = [[0, 0]]
""" + "".join(
    f"""
[[vehicles]]
id = "{u}"
start = [{x}, {y}]
speed = 0.5
turn_rate = 3.0
"""
    for u, x, y in (("uav1", 0.5, 7.5), ("uav2", 7.5, 0.5), ("uav3", 7.5, 7.5))
)


def test_patrol_up_runs_three_uavs(tmp_path: Path) -> None:
    """Nothing assumes two UAVs: three onboards, one planner, the same log contract."""
    scenario = _scenario(tmp_path, THREE, "three")
    log_path = tmp_path / "three.mcap"
    up = _up(tmp_path, free_port(), scenario, log_path, "--speedup", "10")
    assert up.wait(DEADLINE * 2) == 0, (tmp_path / "up.stderr").read_text()
    assert contract.check(log_path) == []
    log = reader.read(log_path)
    assert {r.msg.uav for r in log.records if isinstance(r.msg, wire.Assignment)} == {
        "uav1",
        "uav2",
        "uav3",
    }
    err = (tmp_path / "up.stderr").read_text()
    assert "onboard uav3: stopped" in err


def test_uav_leaving_and_rejoining_is_followed_through_liveliness(tmp_path: Path) -> None:
    port = free_port()
    scenario = "paper"
    waits = ["--wait", "onboard/uav1", "--wait", "onboard/uav2", "--wait", "planner/planner"]
    sim = Proc(tmp_path, "sim", "sim", *sim_args(port, scenario, "--speedup", "5", *waits))
    planner = Proc(tmp_path, "planner", "planner", *node_args(port, scenario))
    uav1 = Proc(tmp_path, "onboard uav1", "onboard", *node_args(port, scenario, "--uav", "uav1"))
    uav2 = Proc(tmp_path, "onboard uav2", "onboard", *node_args(port, scenario, "--uav", "uav2"))
    try:
        with bus(port) as b:
            b.until(lambda: {a.uav for a in b.assignments()} == {"uav1", "uav2"}, "assignments")
            b.until(lambda: b.latest["uav2"].speed > 0.0, "uav2 to fly")
            uav2.kill()
            b.until(lambda: "onboard/uav2" not in b.alive, "uav2's token to go")
            wait_for(lambda: "uav2 left" in planner.stderr(), "the planner to hear uav2 left")
            assert "silent, sector kept" in planner.stderr()
            t_left = b.t
            # uav2 may still fly (its failsafe hovers it): it is never forgotten. Its pose
            # comes on on the vehicle's own telemetry, so uav1 neither holds for a stale
            # peer nor forgets it: it patrols on round it (onboard.core, silent peers)
            b.until(
                lambda: any(
                    s.uav == "uav1" and s.stamp > t_left + 5.0 and s.mode == "transit"
                    for s in b.statuses
                ),
                "uav1 to patrol on",
            )
            stale = [s for s in b.statuses if s.uav == "uav1" and "stale" in s.reason]
            assert not [s for s in stale if s.stamp > t_left]
            # the planner keeps uav2's plan: a hold where it is, never a new waypoint
            late = [t for t in b.targets if t.uav == "uav2" and t.stamp > t_left + 0.5]
            assert late and all(t.mode == "hold" for t in late), late[-3:]
            # the sim's failsafe: a vehicle without fresh commands hovers
            b.until(lambda: b.latest["uav2"].speed == 0.0, "uav2 to hover")
            wait_for(lambda: "uav2: no command since" in sim.stderr(), "the sim's failsafe line")
            uav2 = Proc(tmp_path, "uav2b", "onboard", *node_args(port, scenario, "--uav", "uav2"))
            b.until(lambda: "onboard/uav2" in b.alive, "uav2's new token")
            t_back = b.t
            wait_for(
                lambda: "uav2 heard again" in planner.stderr(), "the planner to hear uav2 again"
            )
            b.until(
                lambda: any(
                    t.uav == "uav2" and t.stamp > t_back and t.mode != "hold" for t in b.targets
                ),
                "targets for uav2 again",
            )
    finally:
        codes = {p.name: p.stop() for p in (sim, planner, uav1, uav2)}
    assert codes == {"sim": 0, "planner": 0, "onboard uav1": 0, "uav2b": 0}
