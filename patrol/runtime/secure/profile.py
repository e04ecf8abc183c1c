"""A profile directory: every identity's certificate and Zenoh config, the router's ACL.

``init`` writes, for every identity (patrol.runtime.secure)::

    DIR/ca.pem                 the CA certificate (public)
    DIR/ca-key.pem             the CA private key (0600): keep it offline; it mints identities
    DIR/IDENTITY/zenoh.json5   the Zenoh config of that process, certificates inline (0600)
    DIR/IDENTITY/{cert,key,ca}.pem   the same material as PEM files, for inspection
    DIR/router/zenoh.json5     the router's config: TLS listener with mTLS and the ACL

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

A radio (patrol.runtime.radio): over TLS (TCP) a lost segment holds back every sample
behind it, so for each UAV the profile also holds its own router (``router-UAV``,
``uav_router_config``), joined to the ground's over TLS with only the UAV's status,
token, take-off/land port and the planner's removals on that link (acl.radio_grants),
and its radio key, in the UAV's directory and its ground bridge's (``bridge-UAV``):
the bridges carry the latest-value streams as sealed datagrams. Zenoh offers no DTLS,
and its QUIC links are congestion controlled with no setting in Zenoh, which takes a
radio's random loss for congestion (``benchmarks/netfaults.py --secure --topology flat
--link``, ``benchmarks/radio_links.py``).
"""

from __future__ import annotations

import base64
import datetime as dt
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from patrol import wire
from patrol.runtime.radio import keys as radio_keys
from patrol.runtime.secure import (
    LIVE,
    OPERATOR,
    PLANNER,
    RADIO_PREFIXES,
    RECORDER,
    REPLAY,
    ROLES,
    ROUTER,
    SIM,
    SecureError,
    ground_bridge,
    uav_router,
)
from patrol.runtime.secure.acl import Grants, acl
from patrol.runtime.secure.certs import DEFAULT_DAYS, Authority, issue, load_ca, new_ca, reusable

CONFIG = "zenoh.json5"
DEFAULT_LISTEN = "tls/0.0.0.0:7447"
DEFAULT_CONNECT = "tls/localhost:7447"
# names the router's certificate is valid for (a client checks the endpoint's host against them)
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1", "router")
# a UAV's own router, on its companion computer: its onboard and radio bridge reach it there
UAV_ROUTER_LISTEN = "tls/127.0.0.1:7447"
UAV_ROUTER_HOSTS = ("localhost", "127.0.0.1")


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


def uav_router_config(
    ca: bytes, cert: bytes, key: bytes, connect: str, uav: str, uavs: Sequence[str]
) -> dict[str, Any]:
    """UAV `uav`'s own router (identity ``router-UAV``): a TLS listener with mTLS on the
    companion computer for its onboard and radio bridge, joined to the ground's router
    over the radio with its own certificate. What crosses that link is the ground's ACL
    for ``router-UAV`` (acl.radio_grants); this router's own ACL keeps the vehicle's bus
    to its own vehicle: the sim, which stands in for every vehicle, may not put another
    vehicle's state here (those come over the radio bridge, as on a real helicopter)."""
    cfg = router_config(ca, cert, key, UAV_ROUTER_LISTEN, [], False)
    cfg["connect"] = {"endpoints": [connect]}
    cfg["transport"]["link"]["tls"] |= {
        "connect_certificate_base64": _b64(cert),
        "connect_private_key_base64": _b64(key),
        "verify_name_on_connect": True,
    }
    others = [wire.state_key(u) for u in uavs if u != uav]
    rules = (
        []
        if not others
        else [
            {
                "id": "bus-own-vehicle",
                "permission": "deny",
                "flows": ["ingress"],
                "messages": ["put", "delete"],
                "key_exprs": others,
            }
        ]
    )
    cfg["access_control"] = {
        "enabled": True,
        "default_permission": "allow",
        "rules": rules,
        "subjects": [{"id": "cn-sim", "cert_common_names": [SIM]}],
        "policies": [{"id": "sim", "rules": [r["id"] for r in rules], "subjects": ["cn-sim"]}]
        if rules
        else [],
    }
    return cfg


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
        if u in ROLES or u.startswith(RADIO_PREFIXES):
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
    uav_router_hosts: dict[str, Sequence[str]] | None = None,
) -> list[str]:
    """Write a complete profile into `root` (module docstring); the identities written.

    `extra`: more identities and what they may do (the latency benchmark's own).
    `keep` (``--keep``, what compose's one-shot init runs at every start): an existing
    profile's CA is kept, and so is every identity's key and certificate that is still
    good (``certs.reusable``); missing or stale ones are issued by that CA, and every
    config, the router's ACL included, is written anew from the arguments. Without a CA
    in `root` it is a new profile. The identities kept are appended to `kept`.
    `uav_router_hosts`: per UAV, the names its own router's certificate is valid for
    (default ``UAV_ROUTER_HOSTS``)."""
    uavs = check_uavs(uavs)
    for ep, what in ((listen, "--listen"), (connect, "--connect")):
        if not ep.startswith("tls/"):
            raise SecureError(f"{what}: {ep!r} is not a TLS endpoint (tls/HOST:PORT)")
    if not 0 < days <= 36500:
        raise SecureError(f"--days: {days} is not in 1..36500")
    mint = _Mint(root, keep, force, days, kept)
    ca = mint.ca
    cert, key = mint.material(ROUTER, router_hosts)
    write_identity(
        root, ca, ROUTER, router_config(ca.cert, cert, key, listen, uavs, replay, extra), cert, key
    )
    names = [ROUTER]
    more = [*([REPLAY] if replay else []), *(extra or {})]
    for name in [SIM, PLANNER, RECORDER, OPERATOR, LIVE, *uavs, *more]:
        cert, key = mint.material(name)
        write_identity(root, ca, name, client_config(ca.cert, cert, key, connect), cert, key)
        names.append(name)
    for u in uavs:
        names += write_radio(root, mint, u, uavs, connect, (uav_router_hosts or {}).get(u))
    return names


def write_radio(
    root: Path, mint: _Mint, u: str, uavs: Sequence[str], connect: str, hosts: Any
) -> list[str]:
    """UAV `u`'s radio identities (its router, its ground bridge) and its radio key, in
    the UAV's directory and its ground bridge's (kept with ``--keep`` if both hold it)."""
    ca = mint.ca
    cert, key = mint.material(uav_router(u), tuple(hosts or UAV_ROUTER_HOSTS))
    cfg = uav_router_config(ca.cert, cert, key, connect, u, uavs)
    write_identity(root, ca, uav_router(u), cfg, cert, key)
    bridge = ground_bridge(u)
    cert, key = mint.material(bridge)
    write_identity(root, ca, bridge, client_config(ca.cert, cert, key, connect), cert, key)
    paths = [root / u / radio_keys.FILE, root / bridge / radio_keys.FILE]
    held = {p.read_text() for p in paths if p.is_file()}
    rk = (
        radio_keys.parse(held.pop(), str(paths[0]))
        if mint.reuse and len(held) == 1 and all(p.is_file() for p in paths)
        else radio_keys.new(u)
    )
    for p in paths:
        _write(p, rk.to_json() + "\n", private=True)
    return [uav_router(u), bridge]


class _Mint:
    """The CA of the profile in `root` (kept with `keep`, else a new one written there) and
    the certificates it gives each identity: kept ones (`keep`, appended to `kept`) or new."""

    def __init__(
        self, root: Path, keep: bool, force: bool, days: int, kept: list[str] | None
    ) -> None:
        old = load_ca(root) if keep else None
        if root.exists() and any(root.iterdir()) and not (force or keep):
            raise SecureError(
                f"{root}: not empty (an existing profile?); use --force to replace it"
            )
        root.mkdir(mode=0o700, parents=True, exist_ok=True)
        self.root, self.days, self.kept = root, days, kept
        self.now = now = dt.datetime.now(dt.UTC)
        self.reuse = old is not None
        if old is not None:
            from cryptography import x509

            if x509.load_pem_x509_certificate(old.cert).not_valid_after_utc <= now:
                raise SecureError(
                    f"{root / 'ca.pem'}: the CA has expired; use --force for a new one"
                )
            self.ca = old
        else:
            self.ca = new_ca()
            _write(root / "ca.pem", self.ca.cert, private=False)
            _write(root / "ca-key.pem", self.ca.key, private=True)

    def material(self, name: str, hosts: Sequence[str] = ()) -> tuple[bytes, bytes]:
        """(certificate, key) PEM of identity `name` (`hosts`: the router's server names)."""
        ca, root = self.ca, self.root
        if self.reuse and (got := reusable(ca, root / name, name, hosts, self.now)):
            if self.kept is not None:
                self.kept.append(name)
            return got
        if not ca.key:
            raise SecureError(
                f"{root / 'ca-key.pem'}: missing; the CA key is needed to issue {name!r}"
            )
        return issue(ca, name, hosts=hosts, days=self.days)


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
