"""compose.yaml, its air-gapped override and the Dockerfile cannot rot: their structure is
checked here, and each service's command (the router's from deploy/compose.airgap.yaml) is
run as a local process.

CI also runs them for real in Docker (deploy/compose-test, from .ci/run).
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
ROUTER_LISTEN = "tcp/0.0.0.0:7447"
VARIABLE = re.compile(r"\$\{(\w+):-([^}]*)\}")


def defaults(value: Any) -> Any:
    """`value` with every ``${NAME:-default}`` replaced by its default, as compose does with
    NAME unset (lists and mappings element by element)."""
    if isinstance(value, str):
        assert "$" not in VARIABLE.sub("", value), f"only ${{NAME:-default}} in {value!r}"
        return VARIABLE.sub(lambda m: m.group(2), value)
    if isinstance(value, list):
        return [defaults(v) for v in value]
    if isinstance(value, dict):
        return {k: defaults(v) for k, v in value.items()}
    return value


def raw(name: str = "compose.yaml") -> dict[str, Any]:
    doc = yaml.safe_load((ROOT / name).read_text())
    assert isinstance(doc, dict)
    return doc


def compose() -> dict[str, Any]:
    """compose.yaml as compose resolves it with none of its variables set."""
    return dict(defaults(raw()))


def airgap() -> dict[str, Any]:
    """deploy/compose.airgap.yaml, likewise."""
    return dict(defaults(raw("deploy/compose.airgap.yaml")))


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
    assert flag(cmd, "--listen") == ROUTER_LISTEN
    assert "--no-multicast-scouting" in cmd


def test_airgap_router_is_patrol_router_with_the_official_routers_flags() -> None:
    services = compose()["services"]
    over = airgap()["services"]
    assert set(over) == {"router"}, "the override replaces the router only"
    router = over["router"]
    cmd = router["command"]
    assert isinstance(cmd, list), "exec form"
    assert cmd[:2] == ["patrol", "router"]
    # zenohd's flags, with the official router's values
    assert cmd[2:] == services["router"]["command"]
    assert router["image"] == services["sim"]["image"], "the Python services' image"
    assert router["build"] == "."
    assert router.get("stop_signal", "SIGTERM") == "SIGTERM"


def test_short_runs_set_duration_and_speedup_of_sim_and_recorder_together() -> None:
    doc = raw()["services"]
    sim, rec = doc["sim"]["command"], doc["recorder"]["command"]
    assert flag(sim, "--duration") == flag(rec, "--duration") == "${PATROL_DURATION:-600}"
    assert flag(sim, "--speedup") == "${PATROL_SPEEDUP:-1}"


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


def test_team_override_flies_every_vehicle_of_its_scenario() -> None:
    """deploy/compose.team4.yaml, the example of N onboards: one service per vehicle of the
    scenario, every process on that scenario, and the sim waiting for each onboard."""
    from patrol.wire import scenario

    services = {**compose()["services"]}
    for name, svc in dict(defaults(raw("deploy/compose.team4.yaml")))["services"].items():
        services[name] = {**services.get(name, {}), **svc}
    python = {n: s for n, s in services.items() if n != "router"}
    names = {str(flag(s["command"], "--scenario")) for s in python.values()}
    assert len(names) == 1, names
    sc = scenario.load(names.pop())
    onboards = {
        flag(s["command"], "--uav"): n for n, s in python.items() if s["command"][2] == "onboard"
    }
    assert set(onboards) == set(sc.vehicle_ids()), onboards
    sim = services["sim"]["command"]
    waits = [sim[i + 1] for i, k in enumerate(sim[:-1]) if k == "--wait"]
    assert {f"onboard/{u}" for u in sc.vehicle_ids()} <= set(waits)
    for name in onboards.values():
        svc = services[name]
        assert svc["image"] == services["uav1"]["image"] and svc["init"] is True, name
        assert flag(svc["command"], "--connect") == "tcp/router:7447", name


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


def test_dockerfile_installs_every_package_offline_or_from_the_index() -> None:
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim$", text, re.M)
    # wheels/*.whl in the context: no index at all; else the index
    assert re.search(r'pip install --no-index --find-links wheels "\.[\[\]\w,]*"', text)
    assert re.search(r'else .*\bpip install "\.[\[\]\w,]*" ;', text, re.S)
    assert (ROOT / "wheels").is_dir(), "wheels/ is in the tree, so COPY wheels always works"
    # deploy/wheels downloads what the offline install needs: the same extras
    extras = set(re.findall(r'pip install [^;]*"\.(\[[\w,]+\])"', text))
    assert len(extras) == 1, f"both installs take the same extras, got {extras}"
    assert f'"${{root}}{extras.pop()}"' in (ROOT / "deploy/wheels").read_text()
    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    include = find["find"]["include"]
    tops = {pkg for pkg in include if "." not in pkg}
    copied = re.findall(r"^COPY (\S+) ", text, re.M)
    for top in [*tops, "wheels"]:
        assert top in copied, f"Dockerfile does not COPY {top}"
    lines = (ROOT / ".dockerignore").read_text().splitlines()
    ignored = [ln.strip() for ln in lines if ln.strip() and not ln.startswith("#")]
    for needed in [*tops, "wheels", "pyproject.toml", "README.md"]:
        assert needed not in ignored, f".dockerignore drops {needed}"
    for init in ROOT.glob("*/**/__init__.py"):  # a subpackage not found is not in the image
        pkg = ".".join(init.parent.relative_to(ROOT).parts)
        if pkg.split(".")[0] in tops:
            assert pkg in tops or f"{pkg.split('.')[0]}.*" in include, f"packages.find lacks {pkg}"


# --- each Python service's command, run as a local process ----------------------


def local_command(
    name: str, svc: dict[str, Any], endpoint: str, root: Path
) -> tuple[list[str], dict[str, str]]:
    """The service's command as a local process: the router's endpoints (listen and connect)
    replaced by `endpoint`, volume paths by folders under `root`, ``python`` and ``patrol`` by
    this interpreter, a WebSocket port by a free one on loopback; its environment."""
    mounts = [v.split(":")[:2] for v in svc.get("volumes", [])]
    argv = []
    cmd = list(svc["command"])
    if "--port" in cmd:
        cmd[cmd.index("--port") + 1] = str(free_port())
    if "--host" in cmd:
        cmd[cmd.index("--host") + 1] = "127.0.0.1"
    for arg in cmd:
        arg = arg.replace(ROUTER_EP, endpoint).replace(ROUTER_LISTEN, endpoint)
        for host, ctr in mounts:
            if arg == ctr or arg.startswith(ctr + "/"):
                arg = str(root / host) + arg[len(ctr) :]
        argv.append(arg)
    if argv[0] == "patrol":
        argv[:1] = [sys.executable, "-m", "patrol.cli"]
    else:
        assert argv[0] == "python", argv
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
    """What deploy/compose-test runs in Docker (the air-gapped router), as local processes."""
    from patrol import wire
    from patrol.harness import runcheck
    from patrol.log import reader
    from patrol.log.recover import read_complete

    services = compose()["services"]
    # the router service as the air-gapped override has it (its environment from compose.yaml)
    router_svc = {**services["router"], **airgap()["services"]["router"]}
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs: dict[str, subprocess.Popen[bytes]] = {}
    outs: dict[str, Path] = {}

    def logs() -> str:
        return "\n".join(f"--- {n}\n{p.read_text()[-3000:]}" for n, p in outs.items())

    def start(name: str, svc: dict[str, Any]) -> None:
        argv, env = local_command(name, svc, endpoint, tmp_path)
        outs[name] = tmp_path / f"{name}.out"
        with open(outs[name], "wb") as out:
            procs[name] = subprocess.Popen(
                argv, cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT
            )

    (tmp_path / "logs").mkdir()
    codes: dict[str, int] = {}
    try:
        start("router", router_svc)
        localrouter.until(
            lambda: f"listening on {endpoint}" in outs["router"].read_text(),
            60,
            "the router's listening line",
            procs,
            logs,
        )
        with localrouter.open_client(endpoint) as hub:
            watch = localrouter.Watch(hub)
            poses = hub.declare_subscriber(wire.ALL_POSES, zenoh.handlers.RingChannel(256))
            assignments = hub.declare_subscriber(
                wire.ASSIGNMENT_KEY, zenoh.handlers.RingChannel(64)
            )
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
                    start(name, services[name])
                localrouter.until(
                    lambda: watch.poll() >= want, 60, f"liveliness {sorted(want)}", procs, logs
                )
                # the sim's clock runs (it waited for every token), onboards fly, planner assigns
                localrouter.until(
                    flowing, 60, "poses for 1 s of sim time and assignments", procs, logs
                )
                # and the recorder has them: it may miss the first assignments (published
                # before its subscription reached the planner), so wait on its log (flushed
                # every second) for an assignment of each UAV, as a long compose run has
                log_file = tmp_path / "logs" / "compose.mcap"
                localrouter.until(
                    lambda: recorded_assignments(log_file) >= set(uavs),
                    60,
                    "an assignment of each UAV in the recorder's log",
                    procs,
                    logs,
                )
            finally:
                # `docker compose stop`: SIGTERM to every service; the recorder last here
                order = [n for n in PY_SERVICES if n != "recorder"] + ["recorder"]
                for name in order:
                    if name in procs:
                        codes[name] = stop(procs[name])
            localrouter.until(lambda: not watch.poll(), 10, "every token gone after SIGTERM")
    finally:
        if "router" in procs:
            codes["router"] = stop(procs["router"])
    assert codes == dict.fromkeys(["router", *PY_SERVICES], 0), f"exit codes {codes}\n{logs()}"

    rec = services["recorder"]["command"]
    log_path = Path(
        local_command("recorder", services["recorder"], endpoint, tmp_path)[0][
            rec.index("--log") + 1
        ]
    )
    assert log_path.parent == tmp_path / "logs"
    # deploy/compose-test's checks: the contract, both UAVs assigned, no separation below r_s
    found = runcheck.problems(log_path)
    assert found == [], f"{found}\n{logs()}"
    assert runcheck.sim_finished(log_path), "the sim's token withdrawal is not in the log"
    log = reader.read(log_path)
    for u in uavs:
        assert any(r.topic == wire.pose_key(u) for r in log.records), f"no {u} pose in the log"
    topics = {t for t, _, _ in read_complete(log_path)}
    assert {wire.alive_key(*t.split("/")) for t in want} <= topics, "liveliness not recorded"


def recorded_assignments(path: Path) -> set[str]:
    """The UAVs with an assignment in the complete part of a log being written."""
    from patrol import wire
    from patrol.log.recover import read_complete

    if not path.exists():
        return set()
    out = set()
    for topic, _t, data in read_complete(path):
        if topic == wire.ASSIGNMENT_KEY:
            msg = wire.decode(topic, data)
            assert isinstance(msg, wire.Assignment)
            out.add(msg.uav)
    return out


def stop(p: subprocess.Popen[bytes]) -> int:
    """SIGTERM, as `docker compose stop`; SIGKILL after a grace period, as Docker does."""
    p.send_signal(signal.SIGTERM)
    try:
        return p.wait(30)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.wait()


def test_runcheck_fails_a_log_with_separation_below_r_s(tmp_path: Path) -> None:
    import msgspec

    from patrol.harness import runcheck
    from patrol.harness.inprocess import simulate_to_log
    from patrol.wire import scenario

    sc = msgspec.structs.replace(scenario.load("fig5"), mode="none")
    simulate_to_log(sc, tmp_path / "none.mcap")
    found = runcheck.problems(tmp_path / "none.mcap")
    assert len(found) == 1 and found[0].startswith("separation ") and "below r_s" in found[0]
    assert not runcheck.sim_finished(tmp_path / "none.mcap"), "no sim process, no sim token"
    assert runcheck.main(["verify", str(tmp_path / "none.mcap")]) == 1
