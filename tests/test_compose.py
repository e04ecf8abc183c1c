"""compose.yaml and the Dockerfile cannot rot: their structure is checked here, and each
Python service's command is run as a local process (tests/test_compose_run.py).

No Docker engine runs on the development machines or CI; CI also validates the file with
Debian's ``docker-compose config -q`` (.ci/run).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path
from typing import Any

import yaml
import zenoh

from tests import localrouter
from tests.localrouter import free_port

ROOT = Path(__file__).resolve().parent.parent
PY_SERVICES = ("sim", "planner", "uav1", "uav2", "recorder", "live")
ROUTER_EP = "tcp/router:7447"


def compose() -> dict[str, Any]:
    doc = yaml.safe_load((ROOT / "compose.yaml").read_text())
    assert isinstance(doc, dict)
    return doc


def flag(cmd: list[str], name: str) -> str | None:
    """The value after `name` in an exec-form command, or None."""
    return cmd[cmd.index(name) + 1] if name in cmd else None


def test_services_are_the_documented_ones() -> None:
    assert set(compose()["services"]) == {"router", *PY_SERVICES}


def test_router_is_the_official_image_at_the_python_package_version() -> None:
    router = compose()["services"]["router"]
    image, _, tag = router["image"].partition(":")
    assert image == "eclipse/zenoh"
    assert re.fullmatch(r"\d+\.\d+\.\d+", tag), f"pin an exact release, not {tag!r}"
    # Zenoh speaks one protocol across the patch releases of a minor version
    # (pyproject.toml: eclipse-zenoh>=1.10.1,<1.11; the image is the release tested, 1.10.2).
    installed = version("eclipse-zenoh")
    assert tag.split(".")[:2] == installed.split(".")[:2], f"router {tag}, Python {installed}"
    cmd = router["command"]
    assert isinstance(cmd, list), "exec form"
    assert flag(cmd, "--listen") == "tcp/0.0.0.0:7447"
    assert "--no-multicast-scouting" in cmd


def test_python_services_are_clients_of_the_router_with_clean_shutdown() -> None:
    services = compose()["services"]
    for name in PY_SERVICES:
        svc = services[name]
        cmd = svc["command"]
        assert isinstance(cmd, list) and all(isinstance(a, str) for a in cmd), (
            f"{name}: command must be an exec-form list of strings (signals reach Python)"
        )
        assert cmd[:2] == ["python", "-m"], name
        assert flag(cmd, "--mode") == "client", name
        assert flag(cmd, "--connect") == ROUTER_EP, name
        assert "--listen" not in cmd, f"{name}: a client needs no listener"
        assert svc.get("init") is True, f"{name}: tini as PID 1 forwards SIGTERM"
        assert svc.get("stop_signal", "SIGTERM") == "SIGTERM", name
        assert re.fullmatch(r"\d+s", str(svc.get("stop_grace_period", ""))), name
        assert "router" in svc.get("depends_on", []), name
        assert svc.get("build") == "." and svc.get("image"), f"{name}: the one image"
    images = {services[n]["image"] for n in PY_SERVICES}
    assert len(images) == 1, f"one image for the Python services, got {images}"


def test_onboard_services_fly_distinct_scenario_vehicles() -> None:
    from patrol.wire import scenario

    services = compose()["services"]
    ids = []
    for name in ("uav1", "uav2"):
        cmd = services[name]["command"]
        assert cmd[2] == "onboard"
        assert flag(cmd, "--link") == "sim"
        sc = scenario.load(str(flag(cmd, "--scenario")))
        ids.append(flag(cmd, "--uav"))
        assert ids[-1] in sc.vehicle_ids()
    assert len(set(ids)) == 2


def test_recorder_log_is_on_the_logs_volume() -> None:
    rec = compose()["services"]["recorder"]
    log = str(flag(rec["command"], "--log"))
    mounts = [v.split(":") for v in rec["volumes"]]
    assert any(host == "./logs" and log.startswith(ctr + "/") for host, ctr in mounts), (
        f"{log} is not under the ./logs volume {rec['volumes']}"
    )


def test_live_bridge_is_published_on_the_hosts_loopback_only() -> None:
    live = compose()["services"]["live"]
    port = flag(live["command"], "--port")
    # inside the container it must bind every interface for the published port to reach it
    assert flag(live["command"], "--host") == "0.0.0.0"
    assert live["ports"] == [f"127.0.0.1:{port}:{port}/tcp"], "no authentication: loopback only"


def test_dockerfile_installs_every_package() -> None:
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim$", text, re.M)
    assert re.search(r"^RUN pip install \.", text, re.M)
    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    packages = [p for p in find["find"]["include"] if "." not in p]
    copied = re.findall(r"^COPY (\S+) ", text, re.M)
    for pkg in packages:
        assert pkg in copied, f"Dockerfile does not COPY package {pkg}"
    lines = (ROOT / ".dockerignore").read_text().splitlines()
    ignored = [ln.strip() for ln in lines if ln.strip() and not ln.startswith("#")]
    for needed in [*packages, "pyproject.toml", "README.md"]:
        assert needed not in ignored, f".dockerignore drops {needed}"


# --- each Python service's command, run as a local process ----------------------


def local_command(
    name: str, svc: dict[str, Any], endpoint: str, root: Path
) -> tuple[list[str], dict[str, str]]:
    """The service's command as a local process: the router endpoint replaced by `endpoint`,
    volume paths by folders under `root`, ``python`` by this interpreter, a WebSocket port
    by a free one on loopback; its environment."""
    mounts = [v.split(":")[:2] for v in svc.get("volumes", [])]
    argv = []
    cmd = list(svc["command"])
    if "--port" in cmd:
        cmd[cmd.index("--port") + 1] = str(free_port())
    if "--host" in cmd:
        cmd[cmd.index("--host") + 1] = "127.0.0.1"
    for arg in cmd:
        arg = arg.replace(ROUTER_EP, endpoint)
        for host, ctr in mounts:
            if arg == ctr or arg.startswith(ctr + "/"):
                arg = str(root / host) + arg[len(ctr) :]
        argv.append(arg)
    assert argv[0] == "python"
    argv[0] = sys.executable
    env = {**os.environ, **{k: str(v) for k, v in (svc.get("environment") or {}).items()}}
    return argv, env


def expected_tokens(services: dict[str, Any]) -> set[str]:
    """The liveliness token (role/name) each Python service declares."""
    tokens = set()
    for name in PY_SERVICES:
        cmd = services[name]["command"]
        module = cmd[2]
        if module == "onboard":
            tokens.add(f"onboard/{flag(cmd, '--uav')}")
        else:
            role = module.rsplit(".", 1)[-1]
            tokens.add(f"{role}/{role}")
    return tokens


def test_compose_services_run_as_local_processes(tmp_path: Path) -> None:
    from patrol import wire
    from patrol.log import contract, reader
    from patrol.log.recover import read_complete

    services = compose()["services"]
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs: dict[str, subprocess.Popen[bytes]] = {}
    outs: dict[str, Path] = {}

    def logs() -> str:
        return "\n".join(f"--- {n}\n{p.read_text()[-3000:]}" for n, p in outs.items())

    (tmp_path / "logs").mkdir()
    with localrouter.router(port) as hub:
        watch = localrouter.Watch(hub)
        poses = hub.declare_subscriber(wire.ALL_POSES, zenoh.handlers.RingChannel(256))
        assignments = hub.declare_subscriber(wire.ASSIGNMENT_KEY, zenoh.handlers.RingChannel(64))
        stamps: dict[str, float] = {}
        assigned: set[str] = set()

        def flowing() -> bool:
            while (s := poses.try_recv()) is not None:
                msg = wire.decode(str(s.key_expr), s.payload.to_bytes())
                assert isinstance(msg, wire.Pose)
                stamps[msg.uav] = max(msg.stamp, stamps.get(msg.uav, 0.0))
            while (s := assignments.try_recv()) is not None:
                msg = wire.decode(str(s.key_expr), s.payload.to_bytes())
                assert isinstance(msg, wire.Assignment)
                assigned.add(msg.uav)
            return assigned >= set(uavs) and all(stamps.get(u, 0.0) >= 1.0 for u in uavs)

        uavs = [str(flag(services[n]["command"], "--uav")) for n in ("uav1", "uav2")]
        want = expected_tokens(services)
        try:
            for name in PY_SERVICES:
                argv, env = local_command(name, services[name], endpoint, tmp_path)
                outs[name] = tmp_path / f"{name}.out"
                with open(outs[name], "wb") as out:
                    procs[name] = subprocess.Popen(
                        argv, cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT
                    )
            localrouter.until(
                lambda: watch.poll() >= want, 60, f"liveliness {sorted(want)}", procs, logs
            )
            # the sim's clock runs (it waited for every token), onboards fly, planner assigns
            localrouter.until(flowing, 60, "poses for 1 s of sim time and assignments", procs, logs)
        finally:
            # `docker compose stop`: SIGTERM to every service; the recorder last here
            order = [n for n in PY_SERVICES if n != "recorder"] + ["recorder"]
            codes = {}
            for name in order:
                if name not in procs:
                    continue
                procs[name].send_signal(signal.SIGTERM)
                try:
                    codes[name] = procs[name].wait(30)
                except subprocess.TimeoutExpired:
                    procs[name].kill()
                    codes[name] = procs[name].wait()
        assert codes == dict.fromkeys(PY_SERVICES, 0), f"exit codes {codes}\n{logs()}"
        localrouter.until(lambda: not watch.poll(), 10, "every token gone after SIGTERM")

    rec = services["recorder"]["command"]
    log_path = Path(
        local_command("recorder", services["recorder"], endpoint, tmp_path)[0][
            rec.index("--log") + 1
        ]
    )
    assert log_path.parent == tmp_path / "logs"
    assert contract.check(log_path) == [], logs()
    log = reader.read(log_path)
    for u in uavs:
        assert any(r.topic == wire.pose_key(u) for r in log.records), f"no {u} pose in the log"
    topics = {t for t, _, _ in read_complete(log_path)}
    assert {wire.alive_key(*t.split("/")) for t in want} <= topics, "liveliness not recorded"
