"""The secure profile's files (patrol.runtime.secure): certificates, configs, the ACL, and the
one-line errors of a wrong profile. The attacks on a running team: tests/test_attacks.py."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from patrol import wire
from patrol.harness.up import INSECURE_NOTE
from patrol.runtime import secure
from patrol.runtime.secure import certs
from patrol.runtime.secure import profile as secure_profile

UAVS = ["uav1", "uav2"]


def identities(uavs: list[str]) -> list[str]:
    """What ``init`` writes for `uavs`: the processes, the UAVs, then each UAV's radio."""
    radio = [n for u in uavs for n in (secure.uav_router(u), secure.ground_bridge(u))]
    return ["router", "sim", "planner", "recorder", "operator", "live", *uavs, *radio]


ALL = identities(UAVS)


@pytest.fixture(scope="module")
def profile(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("profile") / "p"
    assert secure_profile.init(root, UAVS) == ALL
    return root


def _config(profile: Path, name: str) -> dict:  # type: ignore[type-arg]
    text = (profile / name / secure_profile.CONFIG).read_text()
    return json.loads(text.split("\n", 1)[1])  # after the // header line


def test_every_identity_has_a_certificate_of_the_ca_with_its_common_name(profile: Path) -> None:
    ca = x509.load_pem_x509_certificate((profile / "ca.pem").read_bytes())
    ca_key = ca.public_key()
    assert isinstance(ca_key, ec.EllipticCurvePublicKey)
    for name in ALL:
        cert = x509.load_pem_x509_certificate((profile / name / "cert.pem").read_bytes())
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
        assert cn == name
        cert.verify_directly_issued_by(ca)  # raises if not signed by the CA
        assert (profile / name / "identity").read_text().strip() == name
        for private in ("key.pem", secure_profile.CONFIG):
            mode = stat.S_IMODE((profile / name / private).stat().st_mode)
            assert mode == 0o600, f"{name}/{private}: mode {oct(mode)}"
    assert stat.S_IMODE((profile / "ca-key.pem").stat().st_mode) == 0o600
    router = x509.load_pem_x509_certificate((profile / "router" / "cert.pem").read_bytes())
    alt = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    names = {str(v) for v in alt.get_values_for_type(x509.DNSName)}
    ips = {str(v) for v in alt.get_values_for_type(x509.IPAddress)}
    assert {"router", "localhost"} <= names and "127.0.0.1" in ips


def test_configs_are_tls_only_clients_and_an_mtls_router(profile: Path) -> None:
    for name in ALL:
        cfg = _config(profile, name)
        assert cfg["transport"]["link"]["protocols"] == ["tls"]
        assert cfg["scouting"]["multicast"]["enabled"] is False
        tls = cfg["transport"]["link"]["tls"]
        assert tls["enable_mtls"] is True
        if name == "router":
            assert cfg["mode"] == "router" and cfg["listen"]["endpoints"] == [
                secure_profile.DEFAULT_LISTEN
            ]
        elif name.startswith("router-"):  # a UAV's own router: on its companion computer
            assert cfg["mode"] == "router"
            assert cfg["listen"]["endpoints"] == [secure_profile.UAV_ROUTER_LISTEN]
            assert cfg["connect"]["endpoints"] == [secure_profile.DEFAULT_CONNECT]
            assert tls["verify_name_on_connect"] is True and "connect_certificate_base64" in tls
        else:
            assert cfg["mode"] == "client" and cfg["listen"]["endpoints"] == []
            assert cfg["connect"]["endpoints"] == [secure_profile.DEFAULT_CONNECT]
            assert "access_control" not in cfg


def _allowed(acl: dict, who: str, flow: str, message: str) -> set[str]:  # type: ignore[type-arg]
    policy = next(p for p in acl["policies"] if p["subjects"] == [f"cn-{who}"])
    rules = [r for r in acl["rules"] if r["id"] in policy["rules"]]
    return {
        k
        for r in rules
        if r["permission"] == "allow" and flow in r["flows"] and message in r["messages"]
        for k in r["key_exprs"]
    }


def test_acl_default_deny_by_common_name_with_the_issues_grants(profile: Path) -> None:
    acl = _config(profile, "router")["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]} == {
        f"cn-{n}": [n] for n in ALL if n != "router"
    }
    put = {n: _allowed(acl, n, "ingress", "put") for n in ALL if n != "router"}
    for u in UAVS:  # its own pose, status and sim command, nothing else
        assert put[u] == {wire.pose_key(u), wire.status_key(u), wire.command_key(u)}
        subs = _allowed(acl, u, "ingress", "declare_subscriber")
        assert subs == {
            wire.ALL_POSES,
            wire.target_key(u),
            wire.ALL_STATES,  # its own state, and its peers' (a silent peer's pose source)
            wire.CLOCK_KEY,
            wire.ALL_STATUS,
            wire.REMOVED_KEY,
        }
    assert put["planner"] == {
        wire.ALL_TARGETS,
        wire.ASSIGNMENT_KEY,
        wire.CONFLICT_KEY,
        wire.OPERATOR_LOG_KEY,
        wire.REMOVED_KEY,
    }
    assert put["sim"] == {wire.state_key("*"), wire.CLOCK_KEY}
    sim_subs = _allowed(acl, "sim", "ingress", "declare_subscriber")
    assert sim_subs == {wire.command_key("*"), wire.CLOCK_KEY}
    assert put["recorder"] == set() and put["operator"] == set()
    assert _allowed(acl, "recorder", "ingress", "declare_subscriber") == {wire.ALL_KEYS}
    # the operator port: only the planner declares it, only the operator queries it
    # the operator port: only the planner declares it, only the operator queries it; the
    # same for each UAV's take-off / land queryable
    for n in put:
        queryable = _allowed(acl, n, "ingress", "declare_queryable")
        query = _allowed(acl, n, "ingress", "query")
        mine = {"planner": {wire.OPERATOR_REQUEST_KEY}} | {u: {wire.vehicle_key(u)} for u in UAVS}
        mine |= {secure.uav_router(u): {wire.vehicle_key(u)} for u in UAVS}
        assert queryable == mine.get(n, set()), n
        ops = {"operator": {wire.OPERATOR_REQUEST_KEY, wire.vehicle_key("*")}}
        ops["live"] = {wire.OPERATOR_REQUEST_KEY}  # the Foxglove bridge relays operator requests
        assert query == ops.get(n, set()), n
    # a UAV's radio: its router's TLS link carries its status, its ground bridge its pose
    for u in UAVS:
        r, b = secure.uav_router(u), secure.ground_bridge(u)
        assert put[r] == {wire.status_key(u)} and put[b] == {wire.pose_key(u)}
        assert _allowed(acl, r, "egress", "put") == {wire.ALL_STATUS, wire.REMOVED_KEY}
        # told of the statuses' subscribers only: it sends nothing else over the radio's TLS
        assert _allowed(acl, r, "egress", "declare_subscriber") == {wire.ALL_STATUS}
        assert _allowed(acl, b, "egress", "put") == {
            wire.target_key(u),
            wire.ALL_POSES,
            wire.ALL_STATES,
        }
    # liveliness tokens: each process its own
    assert _allowed(acl, "uav1", "ingress", "liveliness_token") == {
        wire.alive_key("onboard", "uav1")
    }


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"uavs": ["uav1", "planner"]}, "name of a process identity"),
        ({"uavs": ["uav 1"]}, "letters, digits"),
        ({"uavs": ["uav1", "uav1"]}, "given twice"),
        ({"uavs": ["uav1"], "listen": "tcp/0.0.0.0:7447"}, "not a TLS endpoint"),
        ({"uavs": ["uav1"], "days": 0}, "--days"),
    ],
)
def test_init_refuses_bad_inputs(tmp_path: Path, kwargs: dict, message: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(secure.SecureError, match=message):
        secure_profile.init(tmp_path / "p", **kwargs)


def test_init_refuses_to_overwrite_a_profile(profile: Path) -> None:
    with pytest.raises(secure.SecureError, match="not empty"):
        secure_profile.init(profile, UAVS)


def test_init_keep_keeps_the_ca_and_good_identities_and_issues_the_rest(tmp_path: Path) -> None:
    """--keep (compose's secure-init at every start): the CA and every good identity kept,
    a new UAV, an expired certificate and a router with other host names issued anew, the
    configs (the ACL) written from the new arguments."""
    import datetime as dt

    root = tmp_path / "p"
    secure_profile.init(root, UAVS)
    before = {n: (root / n / "cert.pem").read_bytes() for n in ALL}
    ca = (root / "ca.pem").read_bytes()
    # uav1's certificate expired (a window in the past), signed by the same CA
    authority = certs.Authority(cert=ca, key=(root / "ca-key.pem").read_bytes())
    old = dt.datetime.now(dt.UTC) - dt.timedelta(days=30)
    cert, key = certs.issue(authority, "uav1", days=2, not_before=old)
    (root / "uav1" / "cert.pem").write_bytes(cert)
    (root / "uav1" / "key.pem").write_bytes(key)
    kept: list[str] = []
    names = secure_profile.init(root, [*UAVS, "uav3"], keep=True, kept=kept)
    assert names == identities([*UAVS, "uav3"])
    assert kept == [n for n in ALL if n != "uav1"], "every good identity kept"
    assert (root / "ca.pem").read_bytes() == ca, "the same CA"
    for n in kept:
        assert (root / n / "cert.pem").read_bytes() == before[n], n
    fresh = x509.load_pem_x509_certificate((root / "uav1" / "cert.pem").read_bytes())
    fresh.verify_directly_issued_by(x509.load_pem_x509_certificate(ca))
    assert fresh.not_valid_after_utc > dt.datetime.now(dt.UTC) + dt.timedelta(days=300)
    assert "cn-uav3" in {s["id"] for s in _config(root, "router")["access_control"]["subjects"]}
    # again: nothing to issue; another router host name: the router's certificate anew
    kept.clear()
    secure_profile.init(root, [*UAVS, "uav3"], keep=True, kept=kept)
    assert kept == identities([*UAVS, "uav3"])
    kept.clear()
    secure_profile.init(root, UAVS, router_hosts=["router", "base.example"], keep=True, kept=kept)
    assert "router" not in kept and len(kept) == len(ALL) - 1
    # the CA key taken offline: a profile with nothing to issue is still rewritten, a new
    # identity is refused in one line
    (root / "ca-key.pem").unlink()
    hosts = ["router", "base.example"]
    secure_profile.init(root, UAVS, router_hosts=hosts, keep=True)
    with pytest.raises(secure.SecureError, match="the CA key is needed to issue 'uav4'"):
        secure_profile.init(root, [*UAVS, "uav4"], router_hosts=hosts, keep=True)


def test_init_keep_in_an_empty_or_mount_point_directory_is_a_new_profile(tmp_path: Path) -> None:
    """compose: the identity volumes are mounted (empty folders) before the first init."""
    root = tmp_path / "p"
    for n in ("router", "uav1"):
        (root / n).mkdir(parents=True)
    kept: list[str] = []
    assert secure_profile.init(root, UAVS, keep=True, kept=kept) == ALL and kept == []
    assert (root / "ca-key.pem").is_file() and (root / "uav1" / secure_profile.CONFIG).is_file()


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *argv], capture_output=True, text=True, timeout=120
    )


def test_cli_init_then_errors_are_one_line(tmp_path: Path) -> None:
    ok = _run("patrol.cli", "secure", "init", str(tmp_path / "p"), "--uavs", "a1,a2")
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "p" / "a2" / secure_profile.CONFIG).is_file()
    again = _run("patrol.cli", "secure", "init", str(tmp_path / "p"))
    assert again.returncode == 2 and "not empty" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1
    keep = _run("patrol.cli", "secure", "init", str(tmp_path / "p"), "--uavs", "a1,a2", "--keep")
    assert keep.returncode == 0, keep.stderr
    assert "kept the CA" in keep.stdout and "issued none" in keep.stdout
    both = _run("patrol.cli", "secure", "init", str(tmp_path / "p"), "--keep", "--force")
    assert both.returncode == 2 and "not allowed with" in both.stderr
    host = _run(
        "patrol.cli", "secure", "init", str(tmp_path / "q"), "--connect", "tls/elsewhere:7447"
    )
    assert host.returncode == 2 and "not among the router's names" in host.stderr


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["planner", "--secure", "{missing}"], "is not a directory"),
        (["onboard", "--uav", "uav1", "--secure", "{p}/uav2"], "holds the identity 'uav2'"),
        (["sim", "--secure", "{p}", "--mode", "peer"], "--mode peer is refused"),
        (
            ["recorder", "--log", "{tmp}/x.mcap", "--secure", "{p}", "--listen", "tls/127.0.0.1:1"],
            "--listen is refused",
        ),
        (["planner", "--secure", "{p}", "--connect", "tcp/127.0.0.1:7447"], "not a TLS endpoint"),
    ],
)
def test_a_process_with_a_wrong_profile_says_so_in_one_line(
    profile: Path, tmp_path: Path, argv: list[str], message: str
) -> None:
    args = [a.format(p=profile, tmp=tmp_path, missing=tmp_path / "missing") for a in argv]
    res = _run(*args)
    assert res.returncode == 2, res.stderr
    assert message in res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_patrol_up_names_a_missing_identity(tmp_path: Path) -> None:
    secure_profile.init(tmp_path / "p", ["uav1"])  # the paper scenario flies uav1 and uav2
    res = _run("patrol.cli", "up", "--secure", str(tmp_path / "p"), "--duration", "1")
    assert res.returncode == 2
    assert "no identity 'uav2'" in res.stderr and "Traceback" not in res.stderr


def test_insecure_patrol_up_says_so_in_one_line_at_start(tmp_path: Path) -> None:
    from tests.procs import free_port

    res = _run(
        "patrol.cli",
        "up",
        "--duration",
        "0.5",
        "--speedup",
        "10",
        "--no-status",
        "--hub",
        f"tcp/127.0.0.1:{free_port()}",
        "--log",
        str(tmp_path / "up.mcap"),
    )
    assert res.returncode == 0, res.stderr
    first = res.stderr.splitlines()[0]
    assert first.startswith("patrol up: run ") and first.endswith(INSECURE_NOTE), first
    assert res.stderr.count("insecure development profile") == 1


def test_every_process_that_follows_the_clock_hears_it_through_the_router(profile: Path) -> None:
    """Through a real secure router (mTLS, the ACL): the onboards (whose stamp checks and
    MAVLink pose stamps follow the clock, patrol.runtime.clock) and the sim (which stops on
    another run's tick) receive the sim's clock; the UAVs had no grant for it."""
    import time

    import zenoh

    from tests import localrouter

    port = localrouter.free_port()
    endpoint = f"tls/127.0.0.1:{port}"

    def client(who: str) -> zenoh.Session:
        cfg = zenoh.Config.from_file(str(secure_profile.identity_config(profile, who)))
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        deadline = time.monotonic() + 60.0
        while True:  # the router may not listen yet on a loaded machine: retry to a deadline
            try:
                return zenoh.open(cfg)
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise

    with localrouter.secure_router(profile / "router" / secure_profile.CONFIG, port):
        sim = client("sim")
        listeners = {who: client(who) for who in ["planner", "sim", *UAVS]}
        heard: dict[str, int] = dict.fromkeys(listeners, 0)
        subs = [
            s.declare_subscriber(
                wire.CLOCK_KEY, lambda _s, w=who: heard.__setitem__(w, heard[w] + 1)
            )
            for who, s in listeners.items()
        ]
        pub = sim.declare_publisher(wire.CLOCK_KEY)
        k = 0

        def everyone() -> bool:
            nonlocal k
            pub.put(wire.encode(wire.Clock(stamp=0.1 * k)))
            k += 1
            return all(n > 0 for n in heard.values())

        try:
            localrouter.until(
                everyone, 60.0, "the clock at every follower", logs=lambda: f"heard {heard}"
            )
        finally:
            for sub in subs:
                sub.undeclare()
            for s in [sim, *listeners.values()]:
                s.close()
