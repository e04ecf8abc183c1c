"""Private network namespaces for network-fault tests: a ground namespace and one per onboard.

The ground namespace holds the ground's Zenoh router (``patrol router``), the
planner and the recorder (clients of it) and the sim. Each UAV has its own
namespace, as its helicopter's companion computer: a Zenoh router of its own (the
usual Zenoh deployment on a robot) and the onboard, a client of it. Two links
join a UAV's namespace to the ground's:

- the **radio** (``10.0.K.2`` on the UAV's side, ``10.0.K.1`` on the ground's): the
  UAV's router joins the ground's router over it, so all the UAV's traffic with
  the planner and its peers crosses it. Faults are put here: netem's loss and
  delay, or a cut (loss 100 %: packets vanish as out of radio range, the sockets
  stay open). The kernel this is tested on has no ``sch_netem`` (``tc qdisc ...
  netem`` answers "Specified qdisc kind is unknown"), so the radio is a pair of TUN
  devices joined by a user-space forwarder that applies netem's loss and delay
  (tests/radiolink.py) rather than a veth pair with ``tc qdisc ... netem``.
- the **vehicle bus** (``10.1.K.2`` / ``10.1.K.1``, a veth pair): the sim stands in
  for every vehicle, so it joins each UAV's router over that UAV's bus, as a Zenoh
  peer (a peer does not forward between routers: nothing crosses from one UAV to
  another or to the ground through the sim). A cut radio leaves a UAV its own
  vehicle, as on a real helicopter whose flight controller is wired to the
  companion computer. The UAV router's access control keeps each kind of traffic
  on its own link (:func:`uav_router_config`). The UAV's router joins the ground's
  over two links of the radio, TCP and UDP (``Net.router_radio``, ``RADIO_TRANSPORT``):
  the real-time streams go best effort over UDP, never behind a lost TCP segment.

Names carry a per-run prefix (``pt<pid>x<n>``): helpers run the suite at the same
time on one machine, and every namespace (so every device in it) is deleted and
every forwarder stopped in ``close()``. Traffic only ever goes to these namespaces.
Creating a namespace needs root (CAP_NET_ADMIN and CAP_SYS_ADMIN); :func:`require`
fails the test with one line when that, ``ip`` or ``/dev/net/tun`` is missing.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

_SEQ = itertools.count()
ROUTER_PORT = 7447  # inside the private namespaces: no other process listens there
SIM_PORT = 7448
BRIDGE_PORT = 7450  # the radio bridge's UDP port at both ends (patrol.runtime.radio)


class NetnsError(AssertionError):
    """The namespaces could not be made: an assertion, so the test fails with its line."""


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if r.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {r.stderr.strip()}")


def require() -> None:
    """Fail (not skip) with one line if this machine cannot make network namespaces."""
    if shutil.which("ip") is None:
        raise NetnsError("network-fault tests need `ip` (apt-get install iproute2)")
    if not Path("/dev/net/tun").exists():
        raise NetnsError("network-fault tests need /dev/net/tun (the radio's TUN devices)")
    if os.geteuid() != 0:
        raise NetnsError("network-fault tests need root (ip netns add); CI runs them as root")


class Net:
    """The namespaces of one test run (see the module docstring); use :func:`net`."""

    def __init__(self, uavs: list[str]) -> None:
        require()
        self.prefix = f"pt{os.getpid()}x{next(_SEQ)}"
        self.ground = f"{self.prefix}g"
        self.uavs = list(uavs)
        self.ns = {u: f"{self.prefix}u{k}" for k, u in enumerate(self.uavs, 1)}
        self.index = {u: k for k, u in enumerate(self.uavs, 1)}
        self._made: list[str] = []
        self._links: dict[str, subprocess.Popen[str]] = {}
        try:
            self._make()
        except BaseException:
            self.close()
            raise

    def _add_ns(self, name: str) -> None:
        _ip("netns", "add", name)
        self._made.append(name)
        _ip("-n", name, "link", "set", "lo", "up")

    def _make(self) -> None:
        self._add_ns(self.ground)
        for u in self.uavs:
            k = self.index[u]
            ns = self.ns[u]
            self._add_ns(ns)
            # the vehicle bus: a veth pair, made inside the namespaces (names never meet)
            _ip(
                *("-n", self.ground, "link", "add", f"bus{k}", "type", "veth"),
                *("peer", "name", "bus", "netns", ns),
            )
            self._address(self.ground, f"bus{k}", f"10.1.{k}.1/24")
            self._address(ns, "bus", f"10.1.{k}.2/24")
            # the radio: two TUN devices and the forwarder between them
            link = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "tests.radiolink",
                    self.ground,
                    f"radio{k}",
                    ns,
                    "radio",
                    "--seed",
                    str(k),
                ],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
            self._links[u] = link
            assert link.stdout is not None
            ready = link.stdout.readline()
            if not ready.startswith('{"ready"'):
                raise NetnsError(f"the radio forwarder of {u} did not start (exit {link.poll()})")
            _ip(
                "-n",
                self.ground,
                "addr",
                "add",
                f"10.0.{k}.1",
                "peer",
                f"10.0.{k}.2",
                *("dev", f"radio{k}"),
            )
            _ip("-n", self.ground, "link", "set", f"radio{k}", "up")
            _ip("-n", ns, "addr", "add", f"10.0.{k}.2", "peer", f"10.0.{k}.1", "dev", "radio")
            _ip("-n", ns, "link", "set", "radio", "up")

    @staticmethod
    def _address(ns: str, dev: str, cidr: str) -> None:
        _ip("-n", ns, "addr", "add", cidr, "dev", dev)
        _ip("-n", ns, "link", "set", dev, "up")

    def forwarders(self) -> list[subprocess.Popen[str]]:
        """The radios' forwarder processes."""
        return list(self._links.values())

    # --- endpoints -------------------------------------------------------------------

    def router_listen(self, udp: bool = True) -> list[str]:
        """The ground router's endpoints: the ground's loopback and each UAV's radio (TCP,
        and with `udp` UDP on the same port: the radio's best-effort link)."""
        radios = [f"tcp/10.0.{k}.1:{ROUTER_PORT}" for k in self.index.values()]
        if udp:
            radios += [f"udp/10.0.{k}.1:{ROUTER_PORT}" for k in self.index.values()]
        return [self.router_local(), *radios]

    def router_local(self) -> str:
        """A router in its own namespace, on that namespace's loopback."""
        return f"tcp/127.0.0.1:{ROUTER_PORT}"

    def router_radio(self, uav: str, udp: bool = True) -> list[str]:
        """The ground router, seen from `uav`'s namespace (over its radio): a TCP link for the
        reliable traffic and, with `udp`, a UDP link for the best-effort streams, both in
        one Zenoh transport (``RADIO_TRANSPORT``)."""
        host = f"10.0.{self.index[uav]}.1:{ROUTER_PORT}"
        # exit_on_failure: the router connects its TCP endpoint first and waits for it (with
        # retries, for ever) before it opens the UDP one (``RADIO_TRANSPORT``: the join race)
        tcp = f"tcp/{host}?rel=1" + ("#exit_on_failure=true" if udp else "")
        return [tcp] + ([f"udp/{host}?rel=0"] if udp else [])

    def uav_router_listen(self, uav: str) -> list[str]:
        """`uav`'s router: its namespace's loopback (the onboard) and its vehicle bus (the sim)."""
        return [self.router_local(), self.sim_bus(uav)]

    def sim_bus(self, uav: str) -> str:
        """`uav`'s router, seen from the ground (over its vehicle bus)."""
        return f"tcp/10.1.{self.index[uav]}.2:{ROUTER_PORT}"

    def radio_address(self, uav: str, side: str) -> str:
        """HOST:PORT of the radio bridge of `uav` on `side` (``uav`` or ``ground``)."""
        return f"10.0.{self.index[uav]}.{2 if side == 'uav' else 1}:{BRIDGE_PORT}"

    def sim_listen(self) -> str:
        """The sim listens somewhere as a peer: the ground's loopback, beside the router."""
        return f"tcp/127.0.0.1:{SIM_PORT}"

    # --- running in a namespace ------------------------------------------------------

    def exec_prefix(self, uav: str | None) -> list[str]:
        """The command prefix that runs a program in a UAV's namespace (None: the ground's)."""
        return ["ip", "netns", "exec", self.ground if uav is None else self.ns[uav]]

    # --- faults ----------------------------------------------------------------------

    def _ask(self, uav: str, command: str) -> dict[str, Any]:
        link = self._links[uav]
        assert link.stdin is not None and link.stdout is not None
        link.stdin.write(command + "\n")
        link.stdin.flush()
        answer = json.loads(link.stdout.readline() or "{}")
        if "error" in answer or not answer:
            raise NetnsError(f"radio of {uav}: {command!r}: {answer or 'no answer'}")
        return dict(answer)

    def set_radio(self, uav: str, loss: float = 0.0, delay: float = 0.0) -> dict[str, Any]:
        """netem's ``loss LOSS*100% delay DELAY*1000ms`` on `uav`'s radio, each direction on
        its own (loss in [0, 1], delay [s] wall); the counters so far."""
        return self._ask(uav, f"set {loss!r} {delay!r}")

    def links(self, deadline: float) -> dict[str, list[str]]:
        """Wait (up to `deadline` s) until the ground router has a TCP and a UDP link to every
        UAV's router; their protocols by router zid. Fails with what it saw."""
        r = subprocess.run(
            [
                *self.exec_prefix(None),
                *(sys.executable, "-c", LINKS, self.router_local()),
                *(str(deadline), str(len(self.uavs))),
            ],
            capture_output=True,
            text=True,
            timeout=deadline * 2 + 30,
        )
        seen = r.stdout.strip().splitlines()
        if r.returncode != 0:
            raise NetnsError(f"the radios' links: {seen[-1:] or r.stderr.strip()}")
        return dict(json.loads(seen[-1]))

    def cut(self, uav: str) -> dict[str, Any]:
        """The radio goes silent both ways (loss 100 %)."""
        return self.set_radio(uav, 1.0, 0.0)

    def restore(self, uav: str, loss: float = 0.0, delay: float = 0.0) -> dict[str, Any]:
        """The radio back (clean, or to the given faults)."""
        return self.set_radio(uav, loss, delay)

    def radio_counters(self, uav: str) -> dict[str, Any]:
        """Packets received, dropped by the loss draw, delivered, per direction
        (``a->b`` ground to UAV, ``b->a`` UAV to ground)."""
        return self._ask(uav, "stats")

    def close(self) -> None:
        """Stop the forwarders (their TUN devices go with them), delete every namespace made
        (their veths go with them)."""
        for link in self._links.values():
            if link.stdin is not None:
                link.stdin.close()
            try:
                link.wait(10)
            except subprocess.TimeoutExpired:
                link.kill()
                link.wait()
            if link.stdout is not None:
                link.stdout.close()
        self._links.clear()
        for name in reversed(self._made):
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=30)
        self._made.clear()


# Both routers of a radio admit two links per transport (Zenoh's multilink: the default is
# one): the TCP link carries what is reliable (declarations, liveliness, statuses,
# assignments), the UDP link the best-effort streams (patrol.runtime.zenoh_config.stream_qos),
# so a lost segment of one never holds the others back. Zenoh picks the link of each
# message by its reliability (zenoh-transport ``TransportUnicastUniversal::select``; a
# message with no link of its reliability takes any link, so until the UDP link is up the
# streams ride the TCP link as before).
#
# Joining: the TCP link first, then the UDP link. Opened at once (Zenoh's default for a
# router's connect endpoints: each in the background), a transport whose UDP link came up
# first on either side, even 0.3 ms before the TCP one, sent the routers' first link-state
# messages over both links; one overtook the other ("Received LinkState ... with unknown
# link mapping 0" in the router's log), and the ground router then ignored every
# declaration of that UAV's router for good: its onboard was never heard (4 runs of the
# cut-radio fixture in 7 on a loaded machine; the message is in the logs of both failed
# runs that had RUST_LOG=zenoh=info). With
# ``exit_on_failure=true`` on the TCP endpoint, Zenoh's orchestrator connects it and waits
# (retrying for ever: a router's connect timeout is infinite) before the next endpoint, so
# both sides' transports begin with the TCP link and reliable messages never ride the UDP
# one. The router's start then waits for the ground: it is started after the ground router.
# Not tried over a lossy radio: joining. Zenoh does not retransmit a UDP link's handshake
# (four messages: at 30 % loss one attempt in four gets through, and a failed one waits
# transport/unicast/open_timeout, 10 s). The tests join over a clean radio and then apply
# the faults (``Net.links`` waits for both links).
# Tried and not kept: Zenoh's QUIC over UDP in mixed reliability (``udp/...?rel=1;
# mixed_rel=1``: reliable streams and unreliable datagrams in one connection, no race):
# its datagrams are congestion controlled, and at 30 % loss QUIC's window collapses, so
# poses queued for seconds (3.8 s late in a 30 s run) as over TCP.
RADIO_TRANSPORT = {"transport": {"unicast": {"max_links": 2}}}


def ground_router_config(path: Path) -> Path:
    """The ground router's Zenoh config: the radio's two links (``RADIO_TRANSPORT``), and its
    admin space readable (``Net.links`` reads the links there)."""
    cfg = {**RADIO_TRANSPORT, "adminspace": {"enabled": True, "permissions": {"read": True}}}
    path.write_text(json.dumps(cfg, indent=2))
    return path


# A client of the ground's router: until argv[2] s have passed, the radio links of its
# router peers (admin space), one JSON line {router zid: [protocol, ...]} a second
LINKS = """
import json, sys, time, zenoh
cfg = zenoh.Config()
cfg.insert_json5("mode", '"client"')
cfg.insert_json5("scouting/multicast/enabled", "false")
cfg.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
want = int(sys.argv[3])
with zenoh.open(cfg) as s:
    end = time.monotonic() + float(sys.argv[2])
    while True:
        links = {}
        for r in s.get("@/*/router", timeout=2.0):
            if r.ok is None:
                continue
            for x in json.loads(r.ok.payload.to_string()).get("sessions", []):
                if x.get("whatami") == "router":
                    links[x["peer"]] = sorted(l["dst"].split("/")[0] for l in x["links"])
        print(json.dumps(links), flush=True)
        done = len(links) == want and all(v == ["tcp", "udp"] for v in links.values())
        if done or time.monotonic() > end:
            sys.exit(0 if done else 1)
        time.sleep(1.0)  # the poll period of a deadline loop
"""


def uav_router_config(path: Path, uav: str, uavs: list[str], ground_poses: bool = True) -> Path:
    """`uav`'s router's Zenoh config: access control by interface (module docstring).

    - the **vehicle bus** carries this vehicle's own traffic only: the clock, its state,
      its commands. Every vehicle's state is on the sim's side of every bus (one sim for
      all); the others' are dropped here, since on a real helicopter they would not be
      on its wires.
    - the **radio** carries everything else, never the vehicle's own traffic (which
      would otherwise also reach the ground a second time, late, and replay ten seconds
      of old clock ticks after a cut). With `ground_poses` the other vehicles' states
      (``patrol/sim/*/state``, the independent pose source: in a real deployment the
      motion capture on the ground) reach the UAV over it; without, a UAV knows its
      peers only from their onboards' poses, so a cut radio makes a UAV truly silent
      to the others.
    """
    own = ["patrol/sim/clock", f"patrol/sim/{uav}/state", "patrol/uav/*/command"]
    others = [f"patrol/sim/{u}/state" for u in uavs if u != uav]
    radio_deny = own + ([] if ground_poses else others)

    def deny(rid: str, keys: list[str]) -> dict[str, Any]:
        return {
            "id": rid,
            "permission": "deny",
            "flows": ["egress", "ingress"],
            "messages": ["put", "delete", "declare_subscriber"],
            "key_exprs": keys,
        }

    rules = [deny("radio-deny", radio_deny), deny("bus-deny", others)]
    cfg = {
        **RADIO_TRANSPORT,
        "access_control": {
            "enabled": True,
            "default_permission": "allow",
            "rules": rules,
            "subjects": [
                {"id": "radio", "interfaces": ["radio"]},
                {"id": "bus", "interfaces": ["bus"]},
            ],
            "policies": [
                {"id": "radio", "rules": ["radio-deny"], "subjects": ["radio"]},
                {"id": "bus", "rules": ["bus-deny"], "subjects": ["bus"]},
            ],
        },
    }
    path.write_text(json.dumps(cfg, indent=2))
    return path


@contextmanager
def net(uavs: list[str]) -> Iterator[Net]:
    n = Net(uavs)
    try:
        yield n
    finally:
        n.close()


def leftover(prefix: str) -> list[str]:
    """Namespaces of `prefix` still there (for the teardown test)."""
    return (
        [p.name for p in Path("/run/netns").glob(f"{prefix}*")]
        if Path("/run/netns").exists()
        else []
    )
