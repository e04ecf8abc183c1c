"""compose.yaml and the Dockerfile cannot rot: their structure is checked here, and each
Python service's command is run as a local process (tests/test_compose_run.py).

No Docker engine runs on the development machines or CI; CI also validates the file with
Debian's ``docker-compose config -q`` (.ci/run).
"""

from __future__ import annotations

import re
import tomllib
from importlib.metadata import version
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parent.parent
PY_SERVICES = ("sim", "planner", "uav1", "uav2", "recorder")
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
    assert router["image"] == f"eclipse/zenoh:{version('eclipse-zenoh')}"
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
    from patrol import scenario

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


def test_dockerfile_installs_every_package() -> None:
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim$", text, re.M)
    assert re.search(r"^RUN pip install \.", text, re.M)
    packages = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"
    ]
    copied = re.findall(r"^COPY (\S+) ", text, re.M)
    for pkg in packages:
        assert pkg in copied, f"Dockerfile does not COPY package {pkg}"
    lines = (ROOT / ".dockerignore").read_text().splitlines()
    ignored = [ln.strip() for ln in lines if ln.strip() and not ln.startswith("#")]
    for needed in [*packages, "pyproject.toml", "README.md"]:
        assert needed not in ignored, f".dockerignore drops {needed}"
