"""The issue's bad inputs: every scenario and command line gets one line and a non-zero exit,
within seconds; a huge sector index never reaches a log, and a log with one does not kill
the report; a command beyond the vehicle's limits is clamped."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from patrol import wire
from patrol.log.writer import NS, LogWriter
from patrol.wire import scenario as scen
from sim.core import SimCore

BASE = """
name = "bad"
{extra}
[region.grid]
rows = 3
cols = 3
cell = 2.0
{origin}
exclude = [[1, 1]]

[[vehicles]]
id = "uav1"
start = [{x1}, {y1}]

[[vehicles]]
id = "uav2"
start = [5.8, 5.8]
"""


def _scenario(tmp: Path, name: str, **kw: str) -> str:
    fields = {"extra": "", "origin": "", "x1": "0.2", "y1": "0.2", **kw}
    path = tmp / f"{name}.toml"
    path.write_text(BASE.format(**fields))
    return str(path)


def _many(tmp: Path, n: int) -> str:
    side = 1
    while side * side < n:
        side += 1
    lines = ['name = "many"', "[region.grid]", f"rows = {side}", f"cols = {side}", "cell = 2.0"]
    for k in range(n):
        r, c = divmod(k, side)
        lines += ["[[vehicles]]", f'id = "u{k}"', f"start = [{2 * r + 1.0}, {2 * c + 1.0}]"]
    path = tmp / f"many{n}.toml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def _patrol(*args: str) -> tuple[int, list[str], float]:
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "patrol.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )
    return r.returncode, r.stderr.strip().splitlines(), time.monotonic() - t0


SCENARIOS = {
    "coincident starts": ({"x1": "5.8", "y1": "5.8"}, "start at the same point"),
    "starts within r_s": ({"x1": "5.5", "y1": "5.8"}, "within r_s"),
    "control_rate 0.001": ({"extra": "control_rate = 0.001"}, "control_rate"),
    "sectors beyond the wire": ({"origin": "origin = [99999.0, 0.0]"}, "beyond the wire"),
}


@pytest.mark.parametrize("case", sorted(SCENARIOS))
@pytest.mark.parametrize("command", ["simulate", "up"])
def test_bad_scenarios_are_one_line_and_exit_2(tmp_path: Path, case: str, command: str) -> None:
    fields, what = SCENARIOS[case]
    path = _scenario(tmp_path, case.replace(" ", "_"), **fields)
    rc, err, wall = _patrol(command, "--scenario", path, "--log", str(tmp_path / "x.mcap"))
    assert rc == 2 and len(err) == 1 and what in err[0], err
    assert wall < 30.0


@pytest.mark.parametrize("command", ["simulate", "up"])
def test_more_vehicles_than_the_machine_can_fly_is_an_error_naming_the_limit(
    tmp_path: Path, command: str
) -> None:
    path = _many(tmp_path, 1000)
    rc, err, wall = _patrol(command, "--scenario", path, "--log", str(tmp_path / "x.mcap"))
    assert rc == 2 and len(err) == 1 and "at most" in err[0], err
    assert wall < 30.0


def test_a_machine_limit_for_patrol_up_is_given_in_vehicles() -> None:
    from patrol.harness import capacity

    assert capacity.check_realtime(2, 10.0, 10.0) is None  # what the tests fly
    why = capacity.check_realtime(1000, 10.0, 5.0)
    assert why is not None and "runs at most" in why


COMMANDS = [
    ("simulate", "--duration", "inf"),
    ("simulate", "--duration", "1e308"),
    ("up", "--duration", "nan"),
    ("up", "--start-timeout", "-1"),
    ("up", "--start-timeout", "nan"),
    ("replay", "{log}", "--connect", "junk"),
    ("replay", "{log}", "--listen", "tcp/1.2.3.4:7447"),
    ("replay", "{log}", "--wait", "nan"),
    ("op", "status", "--connect", "junk"),
]


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> str:
    path = tmp_path_factory.mktemp("log") / "small.mcap"
    rc, err, _ = _patrol("simulate", "--duration", "5", "--log", str(path))
    assert rc == 0, err
    return str(path)


@pytest.mark.parametrize("argv", COMMANDS, ids=" ".join)
def test_bad_command_lines_are_one_line_and_exit_2(argv: tuple[str, ...], small_log: str) -> None:
    rc, err, wall = _patrol(*(a.format(log=small_log) for a in argv))
    assert rc == 2 and len(err) == 1 and err[0].startswith("patrol: error: "), err
    assert "Traceback" not in "\n".join(err)
    assert wall < 30.0


def test_a_huge_sector_index_is_rejected_on_the_wire() -> None:
    huge = "1" + "0" * 30
    for key, body in (
        (wire.target_key("uav1"), '{"stamp":1.0,"uav":"uav1","target":[1,1],"sector":%s}'),
        (
            wire.ASSIGNMENT_KEY,
            '{"stamp":1.0,"uav":"uav1","sector":%s,"waypoint":[1,1],"draw":0.5,'
            '"weights_before":[1.0],"weights_after":[1.0]}',
        ),
    ):
        with pytest.raises(wire.DecodeError, match="sector"):
            wire.decode(key, (body % huge).encode())


def test_report_survives_a_log_with_huge_sector_indices(tmp_path: Path) -> None:
    """The issue: `patrol report` died with OverflowError / MemoryError on such a log (one
    written before the wire's bound, or by another writer)."""
    sc = scen.load("paper")
    path = tmp_path / "huge.mcap"
    with LogWriter(path, scen.to_json(sc), scene=False) as log:
        for k in range(50):
            t = 0.1 * k
            for v in sc.vehicles:
                pose = wire.Pose(
                    stamp=t, uav=v.id, x=v.start[0], y=v.start[1], heading=0.0, speed=0.0
                )
                log.write(wire.pose_key(v.id), pose)
        huge = b'{"stamp":1.0,"uav":"uav1","target":[1,1],"sector":' + b"1" + b"0" * 30 + b"}"
        log.write_raw(wire.target_key("uav1"), huge, 1 * NS, wire.Target)
        tgt = wire.Target(stamp=2.0, uav="uav1", target=(1.0, 1.0), sector=9999)
        log.write(wire.target_key("uav1"), tgt)
    r = subprocess.run(
        [sys.executable, "-m", "patrol.cli", "report", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr


def test_the_sim_clamps_commands_to_the_vehicles_limits_and_counts_them() -> None:
    """The issue: a fake command with speed 1000 moved a vehicle 100 m in one step. 1000 no
    longer decodes (the wire's speed bound is the scenario's); 50 m/s is clamped to V."""
    with pytest.raises(wire.DecodeError):
        wire.decode(
            wire.command_key("uav1"), b'{"stamp":1.0,"uav":"uav1","heading":0.0,"speed":1000}'
        )
    sc = scen.load("paper")
    core = SimCore(sc)
    x0 = core.states["uav1"].x
    cmd = wire.Command(stamp=0.0, uav="uav1", heading=0.0, speed=50.0)
    core.step(sc.dt, {"uav1": cmd})
    assert core.states["uav1"].x - x0 == pytest.approx(0.5 * sc.dt)  # V = 0.5 m/s
    assert core.clamps == {"uav1": 1, "uav2": 0}
    core.step(sc.dt, {"uav1": wire.Command(stamp=0.1, uav="uav1", heading=0.0, speed=0.5)})
    assert core.clamps["uav1"] == 1  # a command within the limits is not


OVERSIZED = {
    # the probes: a ValueError and a RecursionError traceback
    "a 5000-digit integer (TOML)": ("x.toml", "seed = " + "9" * 5000 + "\n", "5000 digits"),
    "10,000 nested brackets (TOML)": ("x.toml", "x = " + "[" * 10_000 + "]" * 10_000, "deeper"),
    "a 5000-digit integer (JSON)": ("x.json", '{"seed": ' + "9" * 5000 + "}", "5000 digits"),
    "10,000 nested brackets (JSON)": (
        "x.json",
        '{"x": ' + "[" * 10_000 + "]" * 10_000 + "}",
        "deep",
    ),
    "a file of 5 MB": ("x.toml", "# " + "x" * (5 << 20) + "\n", "bytes"),
}


@pytest.mark.parametrize("case", sorted(OVERSIZED))
def test_input_files_are_parsed_within_limits(tmp_path: Path, case: str) -> None:
    """Size, nesting and integers are bounded before parsing: one line and exit 2, for a
    scenario and for `patrol op region` (which reads the file before it asks anyone)."""
    name, text, what = OVERSIZED[case]
    path = tmp_path / name
    path.write_text(text)
    for args in (("simulate", "--scenario", str(path)), ("op", "region", str(path))):
        rc, err, wall = (
            _patrol(*args, "--connect", "tcp/127.0.0.1:9") if args[0] == "op" else _patrol(*args)
        )
        assert rc == 2 and len(err) == 1 and what in err[0] and str(path) in err[0], (args, err)
        assert wall < 30.0
