"""The companion computer (docs/deploy.md, deploy/): a minimal install that runs the onboard
process, its configuration by file and environment, its systemd unit, and what it does
when the router is unreachable at start.

The minimal install is real: a fresh venv with only deploy/requirements-onboard.txt and
the package installed with --no-deps (pip may take the wheels from its local cache).
"""

from __future__ import annotations

import configparser
import json
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from patrol import wire
from tests import localrouter
from tests.localrouter import free_port

ROOT = Path(__file__).resolve().parent.parent
DEPLOY = ROOT / "deploy"
UNIT = DEPLOY / "patrol-onboard.service"
ENV_FILE = DEPLOY / "onboard.env"
VENV_IN_UNIT = "/opt/patrol/venv"
ENV_IN_UNIT = "/etc/patrol/onboard.env"
SECURE_IN_ENV = "/etc/patrol/secure"
# What the minimal venv may hold: the two run-time dependencies, the package, pip's own.
ALLOWED = {"eclipse-zenoh", "msgspec", "numpy", "patrol", "pip", "setuptools", "wheel"}


def requirements(name: str = "requirements-onboard.txt") -> list[str]:
    lines = (DEPLOY / name).read_text().splitlines()
    return [ln.strip() for ln in lines if ln.strip() and not ln.startswith("#")]


def env_file() -> dict[str, str]:
    """deploy/onboard.env as systemd's EnvironmentFile reads it (KEY=VALUE, # comments)."""
    env = {}
    for ln in ENV_FILE.read_text().splitlines():
        ln = ln.strip()
        if ln and not ln.startswith("#"):
            key, _, value = ln.partition("=")
            env[key.strip()] = value.strip()
    return env


def unit() -> configparser.ConfigParser:
    cp = configparser.ConfigParser(interpolation=None, strict=True)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string(UNIT.read_text())
    return cp


def test_onboard_requirements_are_pyproject_ranges() -> None:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    reqs = requirements()
    assert {r.split(">")[0].split("=")[0] for r in reqs} == {"eclipse-zenoh", "msgspec", "numpy"}
    for r in reqs:
        assert r in deps, f"{r} is not the range of pyproject.toml {deps}"


def test_mavlink_requirements_are_the_mavlink_extra() -> None:
    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert requirements("requirements-onboard-mavlink.txt") == extra["mavlink"]
    assert set(extra["mavlink"]) <= set(extra["test"])  # CI tests the MAVLink link


def test_radio_requirements_are_the_secure_extra() -> None:
    """The radio bridge on a companion computer needs the secure extra (its AEAD)."""
    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert requirements("requirements-onboard-radio.txt") == extra["secure"]


def test_mavlink_link_without_pymavlink_is_one_line_naming_the_extra(onboard_venv: Path) -> None:
    py = str(onboard_venv / "bin" / "python")
    res = subprocess.run(
        [py, "-m", "onboard", "--uav", "uav1", "--link", "mavlink", "--device", "/dev/ttyACM0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "onboard uav1: error: --link mavlink needs pymavlink: pip install 'patrol[mavlink]'"
    ]


def test_unit_shows_the_device_option_and_env_file_its_variables() -> None:
    assert "--device" in UNIT.read_text()
    assert "SupplementaryGroups" in unit()["Service"]  # serial ports belong to dialout
    env = env_file()
    for var in ("PATROL_MAVLINK_DEVICE", "PATROL_MAVLINK_BAUD", "PATROL_ALTITUDE"):
        assert var in env


def test_env_file_configures_uav_link_and_router() -> None:
    from onboard.link import LINKS
    from patrol.wire import scenario

    env = env_file()
    sc = scenario.load(env["PATROL_SCENARIO"])
    assert env["PATROL_UAV"] in sc.vehicle_ids()
    assert env["PATROL_LINK"] in LINKS
    # the secure profile: the UAV's own identity directory and the router's TLS endpoint
    assert env["PATROL_SECURE"] == SECURE_IN_ENV
    assert env["PATROL_ZENOH_CONNECT"].startswith("tls/")
    assert "PATROL_ZENOH_MODE" not in env or env["PATROL_ZENOH_MODE"] == "client"


def test_systemd_unit_shape() -> None:
    svc = unit()["Service"]
    assert svc["Restart"] == "on-failure"
    assert svc["EnvironmentFile"] == ENV_IN_UNIT
    assert shlex.split(svc["ExecStart"]) == [f"{VENV_IN_UNIT}/bin/python", "-m", "onboard"]
    assert svc["KillSignal"] == "SIGTERM"
    assert unit()["Install"]["WantedBy"] == "multi-user.target"


@pytest.fixture(scope="module")
def onboard_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv holding only what the onboard process needs (the documented install)."""
    tmp = tmp_path_factory.mktemp("companion")
    src = tmp / "src"  # a copy, so that building does not write into the work tree
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for pkg in ("patrol", "onboard", "planner", "sim"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "-q"]
    reqs = str(DEPLOY / "requirements-onboard.txt")
    subprocess.run([*pip, "-r", reqs], check=True, timeout=300)
    subprocess.run([*pip, "--no-deps", str(src)], check=True, timeout=300)
    return venv


def test_minimal_install_has_only_onboard_needs_and_runs(onboard_venv: Path) -> None:
    py = str(onboard_venv / "bin" / "python")
    listed = subprocess.run(
        [py, "-m", "pip", "list", "--format=json"], capture_output=True, text=True, check=True
    )
    names = {p["name"].lower() for p in json.loads(listed.stdout)}
    assert names <= ALLOWED, f"more than the onboard needs: {sorted(names - ALLOWED)}"
    helped = subprocess.run([py, "-m", "onboard", "--help"], capture_output=True, text=True)
    assert helped.returncode == 0, helped.stderr
    for opt in ("--uav", "--scenario", "--link", "--connect", "--mode", "--zenoh-config"):
        assert opt in helped.stdout


def test_systemd_verify_accepts_the_unit(onboard_venv: Path, tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze not installed")
    text = UNIT.read_text().replace(VENV_IN_UNIT, str(onboard_venv))
    text = text.replace(ENV_IN_UNIT, str(ENV_FILE))
    local = tmp_path / UNIT.name
    local.write_text(text)
    res = subprocess.run([analyze, "verify", str(local)], capture_output=True, text=True)
    assert res.returncode == 0 and not res.stdout.strip() and not res.stderr.strip(), (
        res.stdout + res.stderr
    )


def unit_process(venv: Path, connect: str, identity: Path) -> tuple[list[str], dict[str, str]]:
    """The unit's ExecStart in the unit's environment (systemd passes no login environment),
    with the router endpoint of the env file pointed at `connect` and its identity
    directory (/etc/patrol/secure) at `identity`."""
    svc = unit()["Service"]
    argv = shlex.split(svc["ExecStart"].replace(VENV_IN_UNIT, str(venv)))
    env = {"PATH": "/usr/bin:/bin"}
    for assignment in shlex.split(svc.get("Environment", "")):
        key, _, value = assignment.partition("=")
        env[key] = value
    env.update(env_file())
    env["PATROL_ZENOH_CONNECT"] = connect
    assert env["PATROL_SECURE"] == SECURE_IN_ENV
    env["PATROL_SECURE"] = str(identity)
    return argv, env


@pytest.fixture
def dialer(
    onboard_venv: Path, tmp_path: Path
) -> Iterator[tuple[subprocess.Popen[bytes], int, Path]]:
    """The onboard process as the unit starts it, dialling a loopback port where no router is:
    a bare TCP listener that accepts and drops its connection attempts. Its identity is the
    env file's UAV's own directory of a secure profile (all a companion computer holds)."""
    from patrol.runtime.secure import profile as secure_profile

    profile = tmp_path / "profile"
    secure_profile.init(profile, ["uav1", "uav2"])
    port = free_port()
    raw = socket.create_server(("127.0.0.1", port))
    raw.settimeout(60)
    own = tmp_path / "etc-patrol-secure"
    shutil.copytree(profile / env_file()["PATROL_UAV"], own)
    argv, env = unit_process(onboard_venv, f"tls/127.0.0.1:{port}", own)
    out = tmp_path / "onboard.out"
    with open(out, "wb") as f:
        proc = subprocess.Popen(argv, env=env, stdout=f, stderr=subprocess.STDOUT)
    try:
        # Two connection attempts in a row: it is in zenoh.open (after its signal
        # handlers are installed) and it retries after a failed handshake.
        for _ in range(2):
            conn, _addr = raw.accept()
            conn.close()
        assert proc.poll() is None, out.read_text()
        raw.close()
        yield proc, port, profile
    finally:
        raw.close()
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def test_onboard_retries_an_unreachable_router_then_connects_and_hovers(
    dialer: tuple[subprocess.Popen[bytes], int, Path],
) -> None:
    proc, port, profile = dialer
    uav = env_file()["PATROL_UAV"]
    # the ground station's router: the profile's TLS listener with mTLS and access control
    with localrouter.secure_router(profile / "router" / "zenoh.json5", port) as hub:
        watch = localrouter.Watch(hub)
        token = f"onboard/{uav}"
        localrouter.until(lambda: token in watch.poll(), 60, token, {"onboard": proc})
        # Connected, no planner: on its vehicle's state it commands a hover (speed 0).
        cmds = hub.declare_subscriber(wire.command_key(uav), zenoh.handlers.FifoChannel(64))
        status = hub.declare_subscriber(wire.status_key(uav), zenoh.handlers.FifoChannel(64))
        state = hub.declare_publisher(wire.state_key(uav))
        localrouter.until(lambda: localrouter.matching(state), 30, "state subscriber")
        got: list[wire.Command] = []
        states: list[wire.Status] = []

        def answered() -> bool:
            if not got:  # one state at a time: the link is a ring of one
                pose = wire.Pose(stamp=1.0, uav=uav, x=1.0, y=2.0, heading=0.0, speed=0.0)
                state.put(wire.encode(pose))
            for sub, into in ((cmds, got), (status, states)):
                while (s := sub.try_recv()) is not None:
                    into.append(wire.decode(str(s.key_expr), s.payload.to_bytes()))  # type: ignore[arg-type]
            return bool(got) and bool(states)

        localrouter.until(answered, 30, "a command and a status", {"onboard": proc})
        assert got[0].speed == 0.0
        assert states[0].mode == "hold"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0


def test_onboard_stops_on_sigterm_while_the_router_is_unreachable(
    dialer: tuple[subprocess.Popen[bytes], int, Path],
) -> None:
    proc, _port, _profile = dialer
    proc.send_signal(signal.SIGTERM)
    try:
        rc = proc.wait(10)
    except subprocess.TimeoutExpired:
        rc = None
    assert rc == 0
