"""compose.yaml, its overrides (air-gapped, insecure, team4) and the Dockerfile cannot rot:
their structure is checked here, and each service's command (the router's program from
deploy/compose.airgap.yaml) is run as a local process, in the secure profile of compose.yaml
(the profile written by secure-init's own command) and in the insecure override.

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

import pytest
import yaml
import zenoh

from tests import localrouter
from tests.localrouter import free_port

ROOT = Path(__file__).resolve().parent.parent
PY_SERVICES = ("sim", "planner", "uav1", "uav2", "recorder", "live")
INIT = "secure-init"
SECURE_EP = "tls/router:7447"
INSECURE_EP = "tcp/router:7447"
INSECURE_LISTEN = "tcp/0.0.0.0:7447"
SECURE_MOUNT = "/secure"  # where each service finds its identity (PATROL_SECURE)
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


def compose(*overrides: str) -> dict[str, Any]:
    """compose.yaml with `overrides` applied in order, as compose resolves them with none of
    their variables set: a service's environment merged by variable, its volumes by container
    path, its depends_on by service, any other key replaced (a command as a whole)."""
    doc = dict(defaults(raw()))
    services = {n: dict(s) for n, s in doc["services"].items()}
    volumes = dict(doc.get("volumes") or {})
    for name in overrides:
        over = dict(defaults(raw(name)))
        volumes |= over.get("volumes") or {}
        for svc, keys in over["services"].items():
            cur = services.setdefault(svc, {})
            for key, value in keys.items():
                if key in ("environment", "depends_on") and key in cur:
                    cur[key] = {**cur[key], **value}
                elif key == "volumes" and key in cur:
                    by_path = {v.split(":")[1]: v for v in [*cur[key], *value]}
                    cur[key] = list(by_path.values())
                else:
                    cur[key] = value
    return {"services": services, "volumes": volumes}


def airgap() -> dict[str, Any]:
    """deploy/compose.airgap.yaml alone."""
    return dict(defaults(raw("deploy/compose.airgap.yaml")))


def flag(cmd: list[str], name: str) -> str | None:
    """The value after `name` in an exec-form command, or None."""
    return cmd[cmd.index(name) + 1] if name in cmd else None


def identity(name: str, svc: dict[str, Any]) -> str:
    """The service's identity in the secure profile (patrol.runtime.secure)."""
    cmd = svc["command"]
    if name == "router":
        return "router"
    return str(flag(cmd, "--uav")) if cmd[2] == "onboard" else str(cmd[2])


def named_mounts(svc: dict[str, Any]) -> dict[str, tuple[str, bool]]:
    """The service's named volumes: volume -> (container path, read-only)."""
    out = {}
    for v in svc.get("volumes", []):
        src, ctr, *mode = v.split(":")
        if not src.startswith((".", "/")):
            out[src] = (ctr, mode == ["ro"])
    return out


def test_services_are_the_documented_ones() -> None:
    assert set(compose()["services"]) == {INIT, "router", *PY_SERVICES}


def test_router_is_the_official_image_at_the_python_package_version() -> None:
    router = compose()["services"]["router"]
    image, _, tag = router["image"].partition(":")
    assert image == "eclipse/zenoh"
    assert re.fullmatch(r"\d+\.\d+\.\d+", tag), f"pin an exact release, not {tag!r}"
    # Zenoh speaks one protocol across the patch releases of a minor version
    # (pyproject.toml: eclipse-zenoh>=1.10.1,<1.11; the image is the release tested, 1.10.2).
    installed = version("eclipse-zenoh")
    assert tag.split(".")[:2] == installed.split(".")[:2], f"router {tag}, Python {installed}"
    # zenohd's flags: the profile's router config (TLS listener, mTLS, the ACL)
    assert router["command"] == ["--config", f"{SECURE_MOUNT}/zenoh.json5"]
    assert router["depends_on"][INIT] == {"condition": "service_completed_successfully"}


def test_the_secure_profile_is_the_default_and_each_service_holds_only_its_own_identity() -> None:
    """secure-init writes every identity into its own volume (nested under the CA's); each
    service mounts only the volume of its own identity, read-only, at /secure; the CA key is
    in no service but secure-init."""
    doc = compose()
    services = doc["services"]
    init = services[INIT]
    cmd = init["command"]
    assert cmd[:4] == ["patrol", "secure", "init", SECURE_MOUNT], "the profile in /secure"
    assert "--keep" in cmd, "a restart keeps the CA and the identities"
    assert "--force" not in cmd
    assert flag(cmd, "--connect") == SECURE_EP
    assert "depends_on" not in init and init["image"] == services["sim"]["image"]
    written = {ctr: vol for vol, (ctr, ro) in named_mounts(init).items() if not ro}
    assert written[SECURE_MOUNT] == "secure", "the CA (and the operator's identity)"
    uavs = init["environment"]["PATROL_UAVS"].split(",")
    for name in ["router", *PY_SERVICES]:
        svc = services[name]
        who = identity(name, svc)
        mounts = named_mounts(svc)
        assert mounts == {written[f"{SECURE_MOUNT}/{who}"]: (SECURE_MOUNT, True)}, (
            f"{name}: only its own identity {who!r}, read-only, at {SECURE_MOUNT}: {mounts}"
        )
        if svc["command"][:3] == ["python", "-m", "onboard"]:
            assert who in uavs, f"secure-init issues no identity to {who}"
    assert set(doc["volumes"]) == set(named_mounts(init)), "every volume declared"


def test_airgap_router_is_patrol_router_with_the_official_routers_flags() -> None:
    services = compose()["services"]
    over = airgap()["services"]
    assert set(over) == {"router"}, "the override replaces the router only"
    router = over["router"]
    # the program only: the arguments stay the profile's (zenohd's flags, which patrol
    # router takes too), so this override combines with the secure and the insecure one
    assert router["entrypoint"] == ["patrol", "router"]
    assert "command" not in router
    assert router["image"] == services["sim"]["image"], "the Python services' image"
    assert router["build"] == "."
    assert router.get("stop_signal", "SIGTERM") == "SIGTERM"


def test_short_runs_set_duration_and_speedup_of_sim_and_recorder_together() -> None:
    doc = raw()["services"]
    sim, rec = doc["sim"]["command"], doc["recorder"]["command"]
    assert flag(sim, "--duration") == flag(rec, "--duration") == "${PATROL_DURATION:-600}"
    assert flag(sim, "--speedup") == "${PATROL_SPEEDUP:-1}"


@pytest.mark.parametrize("insecure", [False, True], ids=["secure", "insecure"])
def test_python_services_are_clients_of_the_router_with_clean_shutdown(insecure: bool) -> None:
    services = compose(*(["deploy/compose.insecure.yaml"] if insecure else []))["services"]
    for name in PY_SERVICES:
        svc = services[name]
        cmd = svc["command"]
        assert isinstance(cmd, list) and all(isinstance(a, str) for a in cmd), (
            f"{name}: command must be an exec-form list of strings (signals reach Python)"
        )
        assert cmd[:2] == ["python", "-m"], name
        # where and how to reach the router: the environment, which an override merges
        for zflag in ("--mode", "--connect", "--listen", "--secure", "--zenoh-config"):
            assert zflag not in cmd, f"{name}: {zflag} in the command, not the environment"
        env = svc["environment"]
        if insecure:
            assert env == {
                "PATROL_SECURE": "",
                "PATROL_ZENOH_MODE": "client",
                "PATROL_ZENOH_CONNECT": INSECURE_EP,
            }, name
        else:
            assert env == {"PATROL_SECURE": SECURE_MOUNT, "PATROL_ZENOH_CONNECT": SECURE_EP}, name
        assert svc.get("init") is True, f"{name}: tini as PID 1 forwards SIGTERM"
        assert svc.get("stop_signal", "SIGTERM") == "SIGTERM", name
        assert re.fullmatch(r"\d+s", str(svc.get("stop_grace_period", ""))), name
        assert svc["depends_on"] == {
            INIT: {"condition": "service_completed_successfully"},
            "router": {"condition": "service_started"},
        }, name
        assert svc.get("build") == "." and svc.get("image"), f"{name}: the one image"
    images = {services[n]["image"] for n in PY_SERVICES}
    assert len(images) == 1, f"one image for the Python services, got {images}"
    router = services["router"]["command"]
    if insecure:
        assert router == ["--listen", INSECURE_LISTEN, "--no-multicast-scouting"]
        assert services[INIT]["command"][:2] == ["python", "-c"], "writes nothing, says so"
    else:
        assert flag(router, "--config") == f"{SECURE_MOUNT}/zenoh.json5"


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
    scenario, every process on that scenario, and the sim waiting for each onboard; in the
    secure profile, an identity for each UAV, in its own volume."""
    from patrol.wire import scenario

    doc = compose("deploy/compose.team4.yaml")
    services = doc["services"]
    python = {n: s for n, s in services.items() if n not in ("router", INIT)}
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
    init = services[INIT]
    assert set(init["environment"]["PATROL_UAVS"].split(",")) == set(sc.vehicle_ids())
    written = {ctr: vol for vol, (ctr, _ro) in named_mounts(init).items()}
    for name in onboards.values():
        svc = services[name]
        assert svc["image"] == services["uav1"]["image"] and svc["init"] is True, name
        assert svc["environment"] == services["uav1"]["environment"], name
        assert svc["depends_on"] == services["uav1"]["depends_on"], name
        vol = written[f"{SECURE_MOUNT}/{identity(name, svc)}"]
        assert named_mounts(svc) == {vol: (SECURE_MOUNT, True)}, name
    assert set(doc["volumes"]) == set(named_mounts(init))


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


def volume_dirs(services: dict[str, Any], root: Path) -> dict[str, Path]:
    """Each named volume's local folder: where secure-init's command, run locally, writes
    it (its mount path under `root`; the nested identity volumes under the CA's)."""
    mounts = named_mounts(services[INIT])
    return {vol: root / ctr.lstrip("/") for vol, (ctr, _ro) in mounts.items()}


def local_command(
    name: str, svc: dict[str, Any], port: int, root: Path, volumes: dict[str, Path]
) -> tuple[list[str], dict[str, str]]:
    """The service's entrypoint and command as a local process: the router's endpoints
    (listen and connect, TLS or TCP) replaced by loopback port `port`, volume paths (in
    arguments and environment) by their local folders (bind mounts under `root`, named
    volumes as `volumes` maps them), ``python`` and ``patrol`` by this interpreter, a
    WebSocket port by a free one on loopback; its environment."""
    mounts: list[tuple[str, Path]] = []
    for v in svc.get("volumes", []):
        src, ctr = v.split(":")[:2]
        mounts.append((ctr, root / src if src.startswith((".", "/")) else volumes[src]))
    mounts.sort(key=lambda m: -len(m[0]))  # a nested mount before its parent

    def local(arg: str) -> str:
        arg = arg.replace(SECURE_EP, f"tls/127.0.0.1:{port}")
        arg = arg.replace(INSECURE_EP, f"tcp/127.0.0.1:{port}")
        arg = arg.replace(INSECURE_LISTEN, f"tcp/127.0.0.1:{port}")
        for ctr, path in mounts:
            if arg == ctr or arg.startswith(ctr + "/"):
                return str(path) + arg[len(ctr) :]
        return arg

    cmd = [*svc.get("entrypoint", []), *svc["command"]]
    if "--port" in cmd:
        cmd[cmd.index("--port") + 1] = str(free_port())
    if "--host" in cmd:
        cmd[cmd.index("--host") + 1] = "127.0.0.1"
    argv = [local(a) for a in cmd]
    if argv[0] == "patrol":
        argv[:1] = [sys.executable, "-m", "patrol.cli"]
    else:
        assert argv[0] == "python", argv
        argv[0] = sys.executable
    env = {**os.environ, **{k: local(str(v)) for k, v in (svc.get("environment") or {}).items()}}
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


@pytest.mark.parametrize("insecure", [False, True], ids=["secure", "insecure"])
def test_compose_services_run_as_local_processes(tmp_path: Path, insecure: bool) -> None:
    """What deploy/compose-test runs in Docker (the air-gapped router), as local processes:
    compose.yaml's secure profile (secure-init's command writes it first, and again at a
    restart keeps it), or the insecure override."""
    from patrol import wire
    from patrol.harness import runcheck
    from patrol.log import reader
    from patrol.log.recover import read_complete

    overrides = ["deploy/compose.airgap.yaml"]
    if insecure:
        overrides.append("deploy/compose.insecure.yaml")
    services = compose(*overrides)["services"]
    volumes = volume_dirs(services, tmp_path)
    port = free_port()
    scheme = "tcp" if insecure else "tls"
    endpoint = f"{scheme}/127.0.0.1:{port}"
    procs: dict[str, subprocess.Popen[bytes]] = {}
    outs: dict[str, Path] = {}

    def logs() -> str:
        return "\n".join(f"--- {n}\n{p.read_text()[-3000:]}" for n, p in outs.items())

    def start(name: str, svc: dict[str, Any]) -> None:
        argv, env = local_command(name, svc, port, tmp_path, volumes)
        if "--config" in argv:  # the profile's router listens on 7447: here a free port
            argv += ["--listen", endpoint]
        outs[name] = tmp_path / f"{name}.out"
        with open(outs[name], "wb") as out:
            procs[name] = subprocess.Popen(
                argv, cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT
            )

    def init() -> str:
        argv, env = local_command(INIT, services[INIT], port, tmp_path, volumes)
        res = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        return res.stdout

    (tmp_path / "logs").mkdir()
    said = init()
    hub_identity: Path | None = None
    if insecure:
        assert "insecure development profile" in said and not any(tmp_path.glob("**/*.pem"))
    else:
        # 6 processes, 2 UAVs, and each UAV's router and ground bridge (its radio)
        assert "issued 12:" in said, said
        ca = (volumes["secure"] / "ca.pem").read_bytes()
        router_cfg = (volumes["secure-router"] / "zenoh.json5").read_bytes()
        # a restart: the same CA and every identity, the configs written again
        again = init()
        assert "kept the CA" in again and "issued none" in again, again
        assert (volumes["secure"] / "ca.pem").read_bytes() == ca
        assert (volumes["secure-router"] / "zenoh.json5").read_bytes() == router_cfg
        # the test's own session: the recorder's identity (reads everything, watches tokens)
        (vol,) = named_mounts(services["recorder"])
        hub_identity = volumes[vol]
    codes: dict[str, int] = {}
    try:
        start("router", services["router"])
        localrouter.until(
            lambda: f"listening on {endpoint}" in outs["router"].read_text(),
            60,
            "the router's listening line",
            procs,
            logs,
        )
        with localrouter.open_client(endpoint, secure=hub_identity) as hub:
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
        local_command("recorder", services["recorder"], port, tmp_path, volumes)[0][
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
