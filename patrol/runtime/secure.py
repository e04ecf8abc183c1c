"""Secure profile: a private CA, a certificate per process, Zenoh configs, the router's ACL.

``patrol secure init DIR [--uavs uav1,uav2]`` writes, for every identity (the
certificate's common name is the identity)::

    DIR/ca.pem                 the CA certificate (public)
    DIR/ca-key.pem             the CA private key (0600): keep it offline; it mints identities
    DIR/IDENTITY/zenoh.json5   the Zenoh config of that process, certificates inline (0600)
    DIR/IDENTITY/{cert,key,ca}.pem   the same material as PEM files, for inspection
    DIR/router/zenoh.json5     the router's config: TLS listener with mTLS and the ACL

Identities: ``router``, ``sim``, ``planner``, ``recorder``, ``operator``, ``live``
(the Foxglove bridge: reads everything, relays operator requests) and one per UAV
(``uav1`` ...); ``replay`` only with ``--replay`` (it may publish every topic, so a
live deployment should not issue it).

``--keep`` makes ``init`` idempotent (compose.yaml's one-shot ``secure-init`` service
runs it at every ``docker compose up``): the CA of a profile already in DIR is kept,
every identity's key and certificate too while it is signed by that CA, carries its
name (the router's: its host names) and is valid for another day; missing or stale
ones are issued anew, and every config, the ACL included, is rewritten from the
arguments (a UAV added to ``--uavs`` gets an identity, the running team keeps theirs).

Transport (every config): ``transport/link/protocols = ["tls"]`` (no TCP, UDP, QUIC
or shared-memory fallback), multicast scouting off, explicit endpoints. The router
listens with ``enable_mtls``: a client without a certificate signed by this CA, or
with an expired one, cannot open a session. Every process is a *client* of the
router: peers would link to each other directly and bypass the router's ACL.

A lossy radio in this profile: the real-time streams are best effort
(patrol.runtime.zenoh_config.stream_qos), but with TLS over TCP the only link they ride
it, behind every lost segment, as everything did before. The insecure radio set-up's
second link, plain UDP (README "Reliability", "Network faults"), would carry poses and
targets unauthenticated around TLS, so this profile does not open one; Zenoh offers no
DTLS, and its QUIC datagrams (``quic/...?mixed_rel=1``, TLS 1.3) are congestion controlled
and queued seconds at 30 % loss (measured without certificates). So under 30 % loss the
secure profile's patrol holds, safely, as in README "Known limitations".

Access control (on the router, Zenoh's ``access_control``): default deny; rules by
certificate common name; ingress (what a client may send to the router) and egress
(what the router may forward to it) are separate rules. Pitfalls from the Zenoh
manual and its source (zenoh/src/net/routing/interceptor/) that shape the rules:

- A rule allows a message when one of its key expressions *includes* the message's
  key expression. A subscriber on ``patrol/uav/*/pose`` needs a rule on that
  expression (or wider), not one per UAV.
- A denied put is dropped silently: the publisher gets no error. The attack tests
  therefore look at what reached the subscribers, never at the publisher.
- A publisher in client mode only sends where the router declared a matching
  subscriber (Zenoh 1.x interests), a querier where it declared a queryable: without
  ``declare_subscriber`` on egress a permitted put never leaves the publisher. The
  declarations it sees are the subscribers' own expressions (``patrol/**`` from the
  recorder), so that egress rule is on ``patrol/**``, and it is given to every
  identity: who subscribes to what is visible to the team, not the data. Every
  client's puts and queries then reach the router, and the ingress rules alone
  decide (what the attack tests exercise).
- Queries and liveliness are their own message kinds: ``query``/``reply``/
  ``declare_queryable`` for the operator port; ``liveliness_token``,
  ``declare_liveliness_subscriber`` and ``liveliness_query`` for the tokens.
- Multicast transports bypass the ACL: scouting and multicast links are off.

Runtime needs only zenoh (the configs carry the PEM material base64-encoded);
``cryptography`` (the ``secure`` extra) is imported by ``init`` alone, so a companion
computer can run its onboard with its own identity directory and nothing else.
"""

from __future__ import annotations

import argparse
import base64
import datetime as dt
import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from patrol import wire
from patrol.errors import UserError

ROUTER = "router"
SIM = "sim"
PLANNER = "planner"
RECORDER = "recorder"
OPERATOR = "operator"
REPLAY = "replay"
LIVE = "live"
ROLES = (ROUTER, SIM, PLANNER, RECORDER, OPERATOR, REPLAY, LIVE)
CONFIG = "zenoh.json5"
DEFAULT_LISTEN = "tls/0.0.0.0:7447"
DEFAULT_CONNECT = "tls/localhost:7447"
# names the router's certificate is valid for (a client checks the endpoint's host against them)
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1", "router")
DEFAULT_DAYS = 365  # [days] validity of the process certificates
CA_DAYS = 3650  # [days] validity of the CA certificate


class SecureError(UserError):
    """A mistake in the secure profile's inputs or files: one line, exit status 2."""


# --- access-control rules ---------------------------------------------------


@dataclass(frozen=True)
class Grants:
    """What one identity may do, as Zenoh key expressions."""

    put: tuple[str, ...] = ()  # publishes on
    sub: tuple[str, ...] = ()  # subscribes to
    queryable: tuple[str, ...] = ()  # answers queries on
    query: tuple[str, ...] = ()  # sends queries on
    token: tuple[str, ...] = ()  # declares liveliness tokens on
    alive: tuple[str, ...] = ()  # watches liveliness tokens on


def grants(
    uavs: Sequence[str], replay: bool = False, extra: dict[str, Grants] | None = None
) -> dict[str, Grants]:
    """Who may do what: the team's data flow, nothing more."""
    p = wire.PREFIX
    g: dict[str, Grants] = {
        SIM: Grants(
            put=(wire.state_key("*"), wire.CLOCK_KEY),
            # the clock too: a tick of another run (same profile, same router) stops it
            sub=(wire.command_key("*"), wire.CLOCK_KEY),
            token=(wire.alive_key("sim", "sim"),),
            alive=(wire.ALL_ALIVE,),
        ),
        PLANNER: Grants(
            put=(
                wire.ALL_TARGETS,
                wire.ASSIGNMENT_KEY,
                wire.CONFLICT_KEY,
                wire.OPERATOR_LOG_KEY,
                wire.REMOVED_KEY,  # the operator removed a silent vehicle
            ),
            # every vehicle's own telemetry too, and the statuses: a silent UAV's position
            # and its "landed" (planner.core, silent UAVs)
            sub=(wire.CLOCK_KEY, wire.ALL_POSES, wire.ALL_STATES, wire.ALL_STATUS),
            queryable=(wire.OPERATOR_REQUEST_KEY,),
            token=(wire.alive_key("planner", "planner"),),
            # the recorder's: the planner joins once it is heard (planner/node.py --wait)
            alive=(wire.alive_key("onboard", "*"), wire.alive_key("recorder", "recorder")),
        ),
        # everything in, nothing out (its token tells the sim it is ready to record)
        RECORDER: Grants(
            sub=(wire.ALL_KEYS,),
            token=(wire.alive_key("recorder", "recorder"),),
            alive=(wire.ALL_ALIVE,),
        ),
        # the planner's operator port, and take-off / land at each onboard (MAVLink link)
        OPERATOR: Grants(query=(wire.OPERATOR_REQUEST_KEY, wire.vehicle_key("*"))),
        # the Foxglove bridge (python -m live): reads everything, relays operator requests
        LIVE: Grants(
            sub=(wire.ALL_KEYS,),
            query=(wire.OPERATOR_REQUEST_KEY,),
            token=(wire.alive_key("live", "live"),),
        ),
    }
    for u in uavs:
        g[u] = Grants(
            put=(wire.pose_key(u), wire.status_key(u), wire.command_key(u)),
            # the clock: every stamp is checked against it (patrol.runtime.clock), and the
            # MAVLink link stamps its poses with it (without it the link never commands)
            # every vehicle's telemetry (its own state, and its peers' as a pose source that
            # does not die with their onboard), the peers' statuses ("landed") and the
            # planner's removals: a silent peer (onboard.core)
            sub=(
                wire.ALL_POSES,
                wire.target_key(u),
                wire.ALL_STATES,
                wire.CLOCK_KEY,
                wire.ALL_STATUS,
                wire.REMOVED_KEY,
            ),
            token=(wire.alive_key("onboard", u),),
            alive=(wire.alive_key("onboard", "*"),),
            queryable=(wire.vehicle_key(u),),  # take-off / land requests (onboard/vehicle_ops.py)
        )
    if replay:
        g[REPLAY] = Grants(put=(f"{p}/**",))
    return g | (extra or {})


def _rule(rid: str, flow: str, messages: list[str], keys: Iterable[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": sorted(set(keys)),
    }


def acl(
    uavs: Sequence[str], replay: bool = False, extra: dict[str, Grants] | None = None
) -> dict[str, Any]:
    """The router's ``access_control`` section: default deny, one subject per common name."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for name, gr in grants(uavs, replay, extra).items():
        # Every identity learns of the team's subscribers and queryables (where they are,
        # not what they carry): its publishers and queriers then send, and the ingress rules
        # below are what stops a message (module docstring; the attack tests rely on it).
        mine: list[dict[str, Any]] = [
            _rule(
                f"{name}-match",
                "egress",
                ["declare_subscriber", "declare_queryable"],
                [wire.ALL_KEYS, *gr.put, *gr.query],  # (an extra identity's keys may lie outside)
            )
        ]
        if gr.put:
            mine.append(_rule(f"{name}-put", "ingress", ["put"], gr.put))
        if gr.sub:
            mine.append(_rule(f"{name}-sub", "ingress", ["declare_subscriber"], gr.sub))
            mine.append(_rule(f"{name}-sub-data", "egress", ["put"], gr.sub))
        if gr.queryable:
            mine.append(
                _rule(f"{name}-queryable", "ingress", ["declare_queryable", "reply"], gr.queryable)
            )
            mine.append(_rule(f"{name}-queryable-in", "egress", ["query"], gr.queryable))
        if gr.query:
            mine.append(_rule(f"{name}-query", "ingress", ["query"], gr.query))
            mine.append(_rule(f"{name}-query-reply", "egress", ["reply"], gr.query))
        if gr.token:
            mine.append(_rule(f"{name}-token", "ingress", ["liveliness_token"], gr.token))
        if gr.alive:
            mine.append(
                _rule(
                    f"{name}-alive",
                    "ingress",
                    ["declare_liveliness_subscriber", "liveliness_query"],
                    gr.alive,
                )
            )
            mine.append(_rule(f"{name}-alive-tokens", "egress", ["liveliness_token"], gr.alive))
        rules += mine
        subjects.append({"id": f"cn-{name}", "cert_common_names": [name]})
        policies.append(
            {"id": f"{name}", "rules": [r["id"] for r in mine], "subjects": [f"cn-{name}"]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# --- Zenoh configs ------------------------------------------------------------


def _b64(pem: bytes) -> str:
    return base64.b64encode(pem).decode("ascii")


def _tls_common() -> dict[str, Any]:
    return {
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {"protocols": ["tls"]},
            "shared_memory": {"enabled": False},
        },
    }


def router_config(
    ca: bytes,
    cert: bytes,
    key: bytes,
    listen: str,
    uavs: Sequence[str],
    replay: bool,
    extra: dict[str, Grants] | None = None,
) -> dict[str, Any]:
    cfg = _tls_common()
    cfg["mode"] = "router"
    cfg["listen"] = {"endpoints": [listen]}
    cfg["connect"] = {"endpoints": []}
    cfg["transport"]["link"]["tls"] = {
        "root_ca_certificate_base64": _b64(ca),
        "listen_certificate_base64": _b64(cert),
        "listen_private_key_base64": _b64(key),
        "enable_mtls": True,
        # a client whose certificate expires while connected is cut off then
        "close_link_on_expiration": True,
    }
    cfg["access_control"] = acl(uavs, replay, extra)
    return cfg


def client_config(ca: bytes, cert: bytes, key: bytes, connect: str) -> dict[str, Any]:
    cfg = _tls_common()
    cfg["mode"] = "client"
    cfg["connect"] = {"endpoints": [connect]}
    cfg["listen"] = {"endpoints": []}
    cfg["transport"]["link"]["tls"] = {
        "root_ca_certificate_base64": _b64(ca),
        "connect_certificate_base64": _b64(cert),
        "connect_private_key_base64": _b64(key),
        "enable_mtls": True,  # on a client: present the certificate
        "verify_name_on_connect": True,
        "close_link_on_expiration": True,
    }
    return cfg


# --- certificates (cryptography, imported here only) ----------------------------


@dataclass(frozen=True)
class Authority:
    """A CA: its certificate and private key as PEM."""

    cert: bytes
    key: bytes


def new_ca(
    name: str = "patrol CA", days: int = CA_DAYS, now: dt.datetime | None = None
) -> Authority:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = now or dt.datetime.now(dt.UTC)
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )
    return Authority(
        cert=cert.public_bytes(serialization.Encoding.PEM),
        key=key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        ),
    )


def issue(
    ca: Authority,
    name: str,
    hosts: Sequence[str] = (),
    days: int = DEFAULT_DAYS,
    not_before: dt.datetime | None = None,
) -> tuple[bytes, bytes]:
    """(certificate, private key) PEM for identity `name` (the common name), signed by `ca`.

    `hosts`: DNS names or IP addresses the certificate is also valid for as a TLS
    server (the router's); every certificate is valid for client and server use.
    `not_before` (default now) and `days` give the validity window; the tests make an
    expired certificate with a window in the past.
    """
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    ca_cert = x509.load_pem_x509_certificate(ca.cert)
    ca_key = serialization.load_pem_private_key(ca.key, password=None)
    assert isinstance(ca_key, ec.EllipticCurvePrivateKey)
    start = not_before or (dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5))
    key = ec.generate_private_key(ec.SECP256R1())
    alt: list[x509.GeneralName] = [x509.DNSName(name)]
    for h in dict.fromkeys(h for h in hosts if h != name):
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            alt.append(x509.DNSName(h))
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(start + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=False,
                crl_sign=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.CLIENT_AUTH, ExtendedKeyUsageOID.SERVER_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(alt), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    return cert.public_bytes(serialization.Encoding.PEM), key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


# --- writing and reading a profile directory -----------------------------------


def _write(path: Path, data: bytes | str, private: bool) -> None:
    raw = data.encode() if isinstance(data, str) else data
    # create with the final mode: a private key is never readable by others, not even briefly
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(raw)
    os.chmod(path, 0o600 if private else 0o644)


def check_uavs(uavs: Sequence[str]) -> list[str]:
    import re

    out: list[str] = []
    for u in uavs:
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", u):
            raise SecureError(f"--uavs: {u!r} is not 1-64 of letters, digits, _ and -")
        if u in ROLES:
            raise SecureError(f"--uavs: {u!r} is the name of a process identity; rename the UAV")
        if u in out:
            raise SecureError(f"--uavs: {u!r} given twice")
        out.append(u)
    if not out:
        raise SecureError("--uavs: give at least one UAV id")
    return out


def write_identity(
    root: Path, ca: Authority, name: str, cfg: dict[str, Any], cert: bytes, key: bytes
) -> None:
    d = root / name
    d.mkdir(mode=0o700, exist_ok=True)
    _write(d / "ca.pem", ca.cert, private=False)
    _write(d / "cert.pem", cert, private=False)
    _write(d / "key.pem", key, private=True)
    header = (
        f"// patrol secure profile: Zenoh config of identity {name!r} (holds its private key)\n"
    )
    _write(d / CONFIG, header + json.dumps(cfg, indent=2) + "\n", private=True)
    _write(d / "identity", name + "\n", private=False)


def _load_ca(root: Path) -> Authority | None:
    """The CA of an existing profile in `root` (its key may be absent: kept offline)."""
    cert = root / "ca.pem"
    if not cert.is_file():
        return None
    key = root / "ca-key.pem"
    return Authority(cert=cert.read_bytes(), key=key.read_bytes() if key.is_file() else b"")


def _reusable(
    ca: Authority, d: Path, name: str, hosts: Sequence[str], now: dt.datetime
) -> tuple[bytes, bytes] | None:
    """(certificate, key) PEM kept in identity directory `d`, or None when it must be issued
    anew: missing, not signed by `ca`, another common name, other server names (`hosts`,
    the router's), or valid for less than a day more."""
    import ipaddress

    from cryptography import x509
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import NameOID

    if not ((d / "cert.pem").is_file() and (d / "key.pem").is_file()):
        return None
    cert_pem, key_pem = (d / "cert.pem").read_bytes(), (d / "key.pem").read_bytes()
    try:
        cert = x509.load_pem_x509_certificate(cert_pem)
        cert.verify_directly_issued_by(x509.load_pem_x509_certificate(ca.cert))
        key = serialization.load_pem_private_key(key_pem, password=None)
    except (ValueError, TypeError, InvalidSignature):
        return None
    if key.public_key() != cert.public_key():
        return None
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if [a.value for a in cn] != [name]:
        return None
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc - dt.timedelta(days=1):
        return None
    alt = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    have = {str(v) for v in alt.get_values_for_type(x509.DNSName)}
    have |= {str(v) for v in alt.get_values_for_type(x509.IPAddress)}
    want = {name}
    for h in hosts:
        try:
            want.add(str(ipaddress.ip_address(h)))
        except ValueError:
            want.add(h)
    return (cert_pem, key_pem) if have == want else None


def init(
    root: Path,
    uavs: Sequence[str],
    listen: str = DEFAULT_LISTEN,
    connect: str = DEFAULT_CONNECT,
    router_hosts: Sequence[str] = DEFAULT_ROUTER_HOSTS,
    days: int = DEFAULT_DAYS,
    replay: bool = False,
    force: bool = False,
    extra: dict[str, Grants] | None = None,
    keep: bool = False,
    kept: list[str] | None = None,
) -> list[str]:
    """Write a complete profile into `root` (module docstring); the identities written.

    `extra`: more identities and what they may do (the latency benchmark's own).
    `keep` (``--keep``, what compose's one-shot init runs at every start): an existing
    profile's CA is kept, and so is every identity's key and certificate that is still
    good (`_reusable`); missing or stale ones are issued by that CA, and every config,
    the router's ACL included, is written anew from the arguments. Without a CA in
    `root` it is a new profile. The identities kept are appended to `kept`."""
    uavs = check_uavs(uavs)
    for ep, what in ((listen, "--listen"), (connect, "--connect")):
        if not ep.startswith("tls/"):
            raise SecureError(f"{what}: {ep!r} is not a TLS endpoint (tls/HOST:PORT)")
    if not 0 < days <= 36500:
        raise SecureError(f"--days: {days} is not in 1..36500")
    old = _load_ca(root) if keep else None
    if root.exists() and any(root.iterdir()) and not (force or keep):
        raise SecureError(f"{root}: not empty (an existing profile?); use --force to replace it")
    root.mkdir(mode=0o700, parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC)
    if old is not None:
        from cryptography import x509

        if x509.load_pem_x509_certificate(old.cert).not_valid_after_utc <= now:
            raise SecureError(f"{root / 'ca.pem'}: the CA has expired; use --force for a new one")
        ca = old
    else:
        ca = new_ca()
        _write(root / "ca.pem", ca.cert, private=False)
        _write(root / "ca-key.pem", ca.key, private=True)

    def material(name: str, hosts: Sequence[str] = ()) -> tuple[bytes, bytes]:
        if old is not None and (got := _reusable(ca, root / name, name, hosts, now)):
            if kept is not None:
                kept.append(name)
            return got
        if not ca.key:
            raise SecureError(
                f"{root / 'ca-key.pem'}: missing; the CA key is needed to issue {name!r}"
            )
        return issue(ca, name, hosts=hosts, days=days)

    cert, key = material(ROUTER, router_hosts)
    write_identity(
        root, ca, ROUTER, router_config(ca.cert, cert, key, listen, uavs, replay, extra), cert, key
    )
    names = [ROUTER]
    more = [*([REPLAY] if replay else []), *(extra or {})]
    for name in [SIM, PLANNER, RECORDER, OPERATOR, LIVE, *uavs, *more]:
        cert, key = material(name)
        write_identity(root, ca, name, client_config(ca.cert, cert, key, connect), cert, key)
        names.append(name)
    return names


def identity_config(path: str | os.PathLike[str], name: str) -> Path:
    """The Zenoh config of identity `name` in a profile directory.

    `path` is either the directory ``patrol secure init`` wrote (the identity's
    subdirectory is taken) or one identity's own directory (a companion computer
    holds only its UAV's); the identity it holds must be `name`.
    """
    p = Path(path)
    if not p.is_dir():
        raise SecureError(f"--secure: {p} is not a directory (run `patrol secure init {p}` first)")
    own = p / CONFIG
    if not own.is_file():
        own = p / name / CONFIG
        if not own.is_file():
            raise SecureError(
                f"--secure: no identity {name!r} in {p} (no {name}/{CONFIG}); "
                f"run `patrol secure init {p}` with this identity"
            )
    marker = own.parent / "identity"
    held = marker.read_text().strip() if marker.is_file() else own.parent.name
    if held != name:
        raise SecureError(f"--secure: {own.parent} holds the identity {held!r}, not {name!r}")
    return own


# --- command line -------------------------------------------------------------------


def _default_uavs() -> str:
    from patrol.wire import scenario

    return ",".join(scenario.load("paper").vehicle_ids())


def register(sub: Any) -> None:
    p = sub.add_parser("secure", help="secure profile: certificates, Zenoh configs, access control")
    ssub = p.add_subparsers(dest="secure_cmd", required=True)
    i = ssub.add_parser("init", help="write a CA, per-process certificates, configs and the ACL")
    i.add_argument("dir", help="directory to write (must be empty or absent, unless --force)")
    i.add_argument(
        "--uavs",
        default=os.environ.get("PATROL_UAVS") or None,
        help="comma-separated UAV ids (default $PATROL_UAVS, else the paper scenario's)",
    )
    i.add_argument(
        "--listen", default=DEFAULT_LISTEN, help=f"router's TLS endpoint (default {DEFAULT_LISTEN})"
    )
    i.add_argument(
        "--connect",
        default=DEFAULT_CONNECT,
        help=f"where the processes find the router (default {DEFAULT_CONNECT})",
    )
    i.add_argument(
        "--router-host",
        action="append",
        default=None,
        metavar="HOST",
        help="DNS name or IP the router's certificate is valid for, repeatable "
        f"(default {', '.join(DEFAULT_ROUTER_HOSTS)}); the --connect host must be one",
    )
    i.add_argument("--days", type=int, default=DEFAULT_DAYS, help="certificate validity [days]")
    i.add_argument(
        "--replay",
        action="store_true",
        help="also issue the `replay` identity (may publish every topic; not for a live base)",
    )
    again = i.add_mutually_exclusive_group()
    again.add_argument("--force", action="store_true", help="replace an existing profile")
    again.add_argument(
        "--keep",
        action="store_true",
        help="keep an existing profile's CA and every identity still valid, issue the missing "
        "ones and rewrite the configs (compose's one-shot init runs this at every start)",
    )
    i.set_defaults(func=cmd_init)
    r = ssub.add_parser("router", help="run a Zenoh router from a profile (as zenohd -c would)")
    r.add_argument("dir", help="the profile directory, or its router/ directory")
    r.add_argument("--listen", action="append", metavar="ENDPOINT", help="override the endpoint")
    r.set_defaults(func=cmd_router)


def cmd_init(args: argparse.Namespace) -> int:
    try:
        import cryptography  # noqa: F401
    except ImportError:
        raise SecureError(
            "patrol secure init needs the `cryptography` package: pip install 'patrol[secure]'"
        ) from None
    uavs = [u.strip() for u in (args.uavs or _default_uavs()).split(",") if u.strip()]
    hosts = args.router_host or list(DEFAULT_ROUTER_HOSTS)
    host = args.connect.removeprefix("tls/").rsplit(":", 1)[0].strip("[]")
    if host not in hosts:
        raise SecureError(
            f"--connect: host {host!r} is not among the router's names {hosts} (--router-host)"
        )
    root = Path(args.dir)
    kept: list[str] = []
    names = init(
        root,
        uavs,
        args.listen,
        args.connect,
        hosts,
        args.days,
        args.replay,
        args.force,
        keep=args.keep,
        kept=kept,
    )
    issued = [n for n in names if n not in kept]
    if kept:
        print(f"patrol secure: kept the CA of {root} and {len(kept)} identities: {', '.join(kept)}")
    what = f"issued {len(issued)}: {', '.join(issued)}" if issued else "issued none"
    print(f"patrol secure: wrote the configs of {len(names)} identities to {root}; {what}")
    print(
        f"patrol secure: keep {root / 'ca-key.pem'} offline; give each machine only its own "
        f"directory ({root}/IDENTITY)"
    )
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    from patrol.runtime import router

    argv = [str(identity_config(args.dir, ROUTER))]
    for ep in args.listen or []:
        argv += ["--listen", ep]
    return router.main(argv)
