"""Network faults: each onboard in its own network namespace, its radio cut or made lossy.

Real processes in private namespaces (tests/netns.py): the ground's router
(``patrol router``), planner, recorder and sim in the ground namespace; in each UAV's
namespace its own router, joined to the ground's over the UAV's radio, and the
onboard, a client of it; the sim reaches each UAV's router over that UAV's vehicle
bus. The separation is read back from the recorder's MCAP log with the report's code
(patrol.analysis.report: the sim's true states).

Wall time: the radio's delay is wall time, so these runs are at ``--speedup 1``
(200 ms of radio delay is then 200 ms of the UAVs' time, as the issue means it;
at speed-up 5 it would be a full second of sim time).

These tests need root (network namespaces): without it they fail with one line
(tests/netns.py ``require``), they do not skip; CI runs as root.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from patrol import wire
from patrol.analysis import report
from patrol.log import contract, reader
from patrol.log.recover import read_complete
from patrol.runtime.secure import SIM
from patrol.runtime.secure.profile import CONFIG
from tests import netns
from tests.procs import DEADLINE, Proc, wait_for

SCENARIO = "three_uavs"  # built in: three helicopters over a 4 x 4 grid, 0.5 m/s
UAVS = ["uav1", "uav2", "uav3"]


# A Zenoh session in a UAV's namespace, a client of that UAV's router: what the UAV
# says while its radio is cut.
WATCH = """
import json, sys, zenoh
cfg = zenoh.Config()
cfg.insert_json5("mode", '"client"')
cfg.insert_json5("scouting/multicast/enabled", "false")
cfg.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
with zenoh.open(cfg) as s:
    sub = s.declare_subscriber(sys.argv[2], zenoh.handlers.FifoChannel(1 << 16))
    print("ready", flush=True)
    for sample in sub:
        print(sample.payload.to_string(), flush=True)
"""


# A client of the ground's router that waits (up to argv[2] s) for liveliness tokens.
ALIVE = """
import json, sys, time, zenoh
cfg = zenoh.Config()
cfg.insert_json5("mode", '"client"')
cfg.insert_json5("scouting/multicast/enabled", "false")
cfg.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
want = set(sys.argv[3:])
with zenoh.open(cfg) as s:
    sub = s.liveliness().declare_subscriber(
        "patrol/alive/**", zenoh.handlers.FifoChannel(1024), history=True
    )
    end = time.monotonic() + float(sys.argv[2])
    while want and time.monotonic() < end:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.05)  # the poll period of a deadline loop
        elif sample.kind == zenoh.SampleKind.PUT:
            want.discard(str(sample.key_expr))
    print(" ".join(sorted(want)), flush=True)
sys.exit(1 if want else 0)
"""


@dataclass
class Team:
    """The processes of one run and the log they write."""

    net: netns.Net
    tmp: Path
    log_path: Path
    procs: dict[str, Proc] = field(default_factory=dict)

    def stderr(self) -> str:
        return "\n".join(f"--- {n}\n{p.stderr()[-2000:]}" for n, p in self.procs.items())

    def records(self) -> list[tuple[str, float, object]]:
        """Every message flushed to the log so far, decoded (topic, log time [s], message)."""
        out: list[tuple[str, float, object]] = []
        if not self.log_path.exists():
            return out
        for topic, t, data in read_complete(self.log_path):
            if wire.type_of_key(topic) is None:
                continue
            try:
                out.append((topic, t, wire.decode(topic, data)))
            except wire.DecodeError:
                continue
        return out

    def alive(self, may_end: str | None = None) -> None:
        dead = {
            n: p.p.returncode
            for n, p in self.procs.items()
            if p.p.poll() is not None and not (n == may_end and p.p.returncode == 0)
        }
        if dead:
            raise AssertionError(f"processes exited {dead}\n{self.stderr()}")


def clock_of(recs: list[tuple[str, float, object]]) -> float:
    return max((t for k, t, _ in recs if k == wire.CLOCK_KEY), default=0.0)


def assignments(recs: list[tuple[str, float, object]]) -> list[wire.Assignment]:
    return [m for _k, _t, m in recs if isinstance(m, wire.Assignment)]


# The secure profile's links to the router (``secure_profile``, topology "flat"): "tls" is
# the profile as ``patrol secure init`` writes it; the others put Zenoh's QUIC links, same
# certificates, in its place or beside it, for comparison (benchmarks/netfaults.py
# --secure --topology flat --link). Each is the links' endpoint suffixes ``PROTO/...:PORT``
# + metadata; two links make one Zenoh transport of two links (multilink), picked per
# message by its reliability.
SECURE_LINKS: dict[str, tuple[tuple[str, str], ...]] = {
    "tls": (("tls", ""),),
    "quic": (("quic", ""),),  # one stream
    "quic-mixed": (("quic", "?mixed_rel=1"),),  # reliable on a stream, best effort datagrams
    "quic-multistream": (("quic", "?multistream=1;mixed_rel=1"),),  # a stream per priority
    # reliable over TLS, best effort in QUIC datagrams (the insecure radio's TCP + UDP)
    "tls+quic-datagram": (("tls", "?rel=1"), ("quic", "?rel=0")),
}
# The secure team's set-ups (``secure_team``): "bridge", the profile's radio set-up, a
# router per UAV (its own identity ``router-UAV``) joined to the ground's over TLS, and the
# radio bridge beside it for the latest-value streams (patrol.runtime.radio); "flat", every
# process a client of the ground's router, the onboards over their radios (the vehicles'
# clock, states and commands cross them too), with the links of ``SECURE_LINKS``.
TOPOLOGIES = ("bridge", "flat")
WATCHER = "watch"  # an identity of the test's own: it may watch liveliness tokens


def secure_profile(root: Path, net: netns.Net, link: str = "tls", topology: str = "flat") -> Path:
    """A secure profile for the namespaces (patrol.runtime.secure.profile): the ground's
    router listens on every address of the ground namespace (its loopback and each
    radio); the ground's processes connect over the ground's loopback. "flat": each UAV's
    identity connects to it over that UAV's radio, with the links of `link`
    (``SECURE_LINKS``). "bridge": each UAV's identity connects to its own router, on its
    namespace's loopback; that router listens there and on the UAV's vehicle bus (the
    sim) and joins the ground's over the radio."""
    from patrol.runtime.secure.acl import Grants
    from patrol.runtime.secure.profile import init

    hosts = ["localhost", "127.0.0.1", *(f"10.0.{k}.1" for k in net.index.values())]
    extra = {WATCHER: Grants(alive=(wire.ALL_ALIVE,))}
    own = {u: ["localhost", "127.0.0.1", f"10.1.{k}.2"] for u, k in net.index.items()}
    init(root, net.uavs, router_hosts=hosts, extra=extra, uav_router_hosts=own)
    links = SECURE_LINKS[link]
    port = netns.ROUTER_PORT

    def endpoints(host: str, which: tuple[tuple[str, str], ...]) -> list[str]:
        return [f"{proto}/{host}:{port}{meta}" for proto, meta in which]

    routers = {f"router-{u}": k for u, k in net.index.items()}
    for d in root.iterdir():
        path = d / CONFIG
        if not path.is_file():
            continue
        header, body = path.read_text().split("\n", 1)
        cfg = json.loads(body)
        cfg["transport"]["link"]["protocols"] = sorted({proto for proto, _ in links})
        cfg["transport"].setdefault("unicast", {})["max_links"] = len(links)
        if d.name == "router":
            cfg["listen"]["endpoints"] = endpoints("0.0.0.0", links)
        elif d.name in routers:
            k = routers[d.name]
            cfg["listen"]["endpoints"] = [f"tls/127.0.0.1:{port}", f"tls/10.1.{k}.2:{port}"]
            cfg["connect"]["endpoints"] = [f"tls/10.0.{k}.1:{port}"]
        elif d.name in net.index and topology == "bridge":
            cfg["connect"]["endpoints"] = [f"tls/localhost:{port}"]
        elif d.name in net.index:
            # a client connects to one endpoint, or to every locator of an allOf group
            radio = endpoints(f"10.0.{net.index[d.name]}.1", links)
            group = {"strategy": "allOf", "locators": radio}
            cfg["connect"]["endpoints"] = [group] if len(radio) > 1 else radio
        else:
            cfg["connect"]["endpoints"] = endpoints("localhost", links[:1])
        path.write_text(header + "\n" + json.dumps(cfg, indent=2) + "\n")
    return root


def sim_peer(root: Path, net: netns.Net) -> list[str]:
    """The sim's flags in the "bridge" set-up: a TLS peer (its own identity) of the ground's
    router and of every UAV's router over that UAV's vehicle bus, as each helicopter's
    flight controller is wired to its companion computer. A peer of routers forwards
    nothing between them; it listens on the ground's loopback with its certificate (mTLS)
    and tells no one (gossip and scouting off)."""
    path = root / SIM / CONFIG
    cfg = json.loads(path.read_text().split("\n", 1)[1])
    tls = cfg["transport"]["link"]["tls"]
    tls["listen_certificate_base64"] = tls["connect_certificate_base64"]
    tls["listen_private_key_base64"] = tls["connect_private_key_base64"]
    out = root / "sim-peer.json5"
    out.write_text(json.dumps(cfg, indent=2))
    port = netns.ROUTER_PORT
    ends = [f"tls/localhost:{port}", *(f"tls/10.1.{k}.2:{port}" for k in net.index.values())]
    flags = ["--zenoh-config", str(out), "--mode", "peer", "--listen", "tls/127.0.0.1:0"]
    return flags + [a for ep in ends for a in ("--connect", ep)]


# ALIVE in the secure profile: a session of the watcher's identity (argv[1]: its config)
ALIVE_SECURE = ALIVE.replace(
    """cfg = zenoh.Config()
cfg.insert_json5("mode", '"client"')
cfg.insert_json5("scouting/multicast/enabled", "false")
cfg.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))""",
    "cfg = zenoh.Config.from_file(sys.argv[1])",
)


def _radios_then_sim(
    t: Team, faults: tuple[float, float], duration: float, *args: str, prefix: list[str]
) -> None:
    """The radios' faults set, then the sim at speed-up 1, its clock held until the
    onboards, the planner and the recorder are up."""
    for u in UAVS:
        t.net.set_radio(u, *faults)
    waits = [a for u in UAVS for a in ("--wait", f"onboard/{u}")]
    waits += ["--wait", "planner/planner", "--wait", "recorder/recorder"]
    run = ("--speedup", "1", "--duration", str(duration))
    t.procs["sim"] = Proc(t.tmp, "sim", "sim", *args, *run, *waits, prefix=prefix)


def bridge(t: Team, root: Path, uav: str, side: str, prefix: list[str]) -> None:
    """The radio bridge of `uav` on `side` (patrol.runtime.radio), a client of its side's
    router: bound to its end of the radio, sending to the other."""
    other = "ground" if side == "uav" else "uav"
    t.procs[f"bridge {uav} {side}"] = Proc(
        t.tmp,
        f"bridge {uav} {side}",
        "patrol.runtime.radio",
        *("--side", side, "--uav", uav, "--secure", str(root)),
        *("--bind", t.net.radio_address(uav, side), "--peer", t.net.radio_address(uav, other)),
        prefix=prefix,
    )


def _uav_side(t: Team, root: Path, uav: str, sc: list[str], private: list[str]) -> None:
    """`uav`'s namespace in the "bridge" set-up: its router, its onboard, its bridge."""
    ns = [*t.net.exec_prefix(uav), *private]
    name = f"router {uav}"
    cfg = str(root / f"router-{uav}" / CONFIG)
    t.procs[name] = Proc(t.tmp, name, "patrol.cli", "router", "--zenoh-config", cfg, prefix=ns)
    wait_for(lambda: "listening on" in t.procs[name].stderr(), f"{uav}'s router")
    sec = ["--secure", str(root)]
    t.procs[f"onboard {uav}"] = Proc(
        t.tmp, f"onboard {uav}", "onboard", *sc, "--uav", uav, *sec, prefix=ns
    )
    bridge(t, root, uav, "uav", ns)


@contextmanager
def secure_team(
    tmp: Path,
    net: netns.Net,
    duration: float,
    scenario: str = SCENARIO,
    link: str = "tls",
    faults: tuple[float, float] = (0.0, 0.0),
    topology: str = "bridge",
) -> Iterator[Team]:
    """The team of ``team`` in the secure profile (docs/how-to/secure.md): the ground's
    router with mTLS and the ACL, every process with its own identity. `topology`
    (``TOPOLOGIES``): "bridge", a router per UAV and the radio bridge; "flat", every
    process a client of the ground's router, the onboards over their radios with the
    links of `link` (``SECURE_LINKS``), the vehicle buses not used. `faults` as in
    ``team``."""
    # a runs folder of the team's own: a secure process given no --connect joins the only
    # ``patrol up`` on this machine (patrol.runtime.runs), and other runs may be flying
    private = ["env", f"PATROL_RUNS_DIR={tmp / 'runs'}"]
    g = [*net.exec_prefix(None), *private]
    root = secure_profile(tmp / "secure", net, link if topology == "flat" else "tls", topology)
    t = Team(net, tmp, tmp / "run.mcap")
    sc = ["--scenario", scenario]
    try:
        router_cfg = str(root / "router" / CONFIG)
        t.procs["router"] = Proc(
            tmp, "router", "patrol.cli", "router", "--zenoh-config", router_cfg, prefix=g
        )
        wait_for(lambda: "listening on" in t.procs["router"].stderr(), "the router")
        sec = ["--secure", str(root)]
        t.procs["planner"] = Proc(tmp, "planner", "planner", *sc, *sec, prefix=g)
        t.procs["recorder"] = Proc(
            tmp, "recorder", "recorder", *sc, *sec, "--log", str(t.log_path), prefix=g
        )
        for u in UAVS:
            if topology == "bridge":
                bridge(t, root, u, "ground", g)
                _uav_side(t, root, u, sc, private)
                continue
            ns = [*net.exec_prefix(u), *private]
            t.procs[f"onboard {u}"] = Proc(
                tmp, f"onboard {u}", "onboard", *sc, "--uav", u, *sec, prefix=ns
            )
        tokens = [wire.alive_key("onboard", u) for u in UAVS]
        watch = str(root / WATCHER / CONFIG)
        heard = subprocess.run(
            [*g, sys.executable, "-c", ALIVE_SECURE, watch, str(DEADLINE), *tokens],
            capture_output=True,
            text=True,
            timeout=DEADLINE * 2,
        )
        assert heard.returncode == 0, f"the ground never heard: {heard.stdout}{heard.stderr}"
        sim = sim_peer(root, net) if topology == "bridge" else sec
        _radios_then_sim(t, faults, duration, *sc, *sim, prefix=g)
        yield t
    finally:
        order = ["sim", *[f"onboard {u}" for u in UAVS], "planner", "recorder"]
        order += [f"bridge {u} {side}" for u in UAVS for side in ("uav", "ground")]
        order += [f"router {u}" for u in UAVS] + ["router"]
        for name in order:
            if name in t.procs:
                t.procs[name].stop()


@contextmanager
def team(
    tmp: Path,
    net: netns.Net,
    duration: float,
    scenario: str = SCENARIO,
    ground_poses: bool = True,
    udp: bool = True,
    faults: tuple[float, float] = (0.0, 0.0),
) -> Iterator[Team]:
    """Routers, planner, recorder, sim (ground) and an onboard per UAV namespace.

    `scenario`: built-in name or file, with the vehicles uav1, uav2, uav3.
    `ground_poses`: the vehicles' states reach the UAVs over their radios (the
    independent pose source; tests/netns.py ``uav_router_config``).
    `udp`: each radio has a UDP link for the best-effort streams beside its TCP link
    (tests/netns.py ``RADIO_TRANSPORT``); without, TCP only (the set-up of before).
    `faults`: (loss, delay [s]) on every radio once the team has joined (both links up,
    every onboard heard on the ground) and before the clock starts: the whole patrol runs
    under them (joining over a lossy radio is not covered: tests/netns.py)."""
    g = net.exec_prefix(None)
    t = Team(net, tmp, tmp / "run.mcap")
    local = ["--mode", "client", "--connect", net.router_local()]
    sc = ["--scenario", scenario]
    try:
        listen = [a for ep in net.router_listen(udp) for a in ("--listen", ep)]
        ground_cfg = str(netns.ground_router_config(tmp / "router.json5"))
        t.procs["router"] = Proc(
            tmp,
            "router",
            "patrol.cli",
            "router",
            *listen,
            *("--no-multicast-scouting", "--zenoh-config", ground_cfg),
            prefix=g,
        )
        wait_for(lambda: "listening on" in t.procs["router"].stderr(), "the router")
        t.procs["planner"] = Proc(tmp, "planner", "planner", *sc, *local, prefix=g)
        t.procs["recorder"] = Proc(
            tmp, "recorder", "recorder", *sc, *local, "--log", str(t.log_path), prefix=g
        )
        for u in UAVS:
            ns = net.exec_prefix(u)
            listen = [a for ep in net.uav_router_listen(u) for a in ("--listen", ep)]
            t.procs[f"router {u}"] = Proc(
                tmp,
                f"router {u}",
                "patrol.cli",
                "router",
                *listen,
                *[a for ep in net.router_radio(u, udp) for a in ("--connect", ep)],
                "--no-multicast-scouting",
                "--zenoh-config",
                str(netns.uav_router_config(tmp / f"router-{u}.json5", u, UAVS, ground_poses)),
                prefix=ns,
            )
            wait_for(lambda u=u: "listening on" in t.procs[f"router {u}"].stderr(), f"{u}'s router")
            t.procs[f"onboard {u}"] = Proc(
                tmp, f"onboard {u}", "onboard", *sc, "--uav", u, *local, prefix=ns
            )
        # the sim hears the onboards over the vehicle buses; the clock starts once the ground
        # hears each of them over its radio too (a lossy radio can take seconds to join)
        tokens = [wire.alive_key("onboard", u) for u in UAVS]
        heard = subprocess.run(
            [*g, sys.executable, "-c", ALIVE, net.router_local(), str(DEADLINE), *tokens],
            capture_output=True,
            text=True,
            timeout=DEADLINE * 2,
        )
        assert heard.returncode == 0, f"the ground never heard: {heard.stdout}{heard.stderr}"
        if udp:
            net.links(DEADLINE)
        bus = ["--listen", net.sim_listen(), "--connect", net.router_local()]
        bus += [a for u in UAVS for a in ("--connect", net.sim_bus(u))]
        _radios_then_sim(t, faults, duration, *sc, *bus, prefix=g)
        yield t
    finally:
        # the sim first (the clock stops), the recorder last (it finalises the log)
        order = ["sim", *[f"onboard {u}" for u in UAVS], "planner", "recorder"]
        order += [f"router {u}" for u in UAVS] + ["router"]
        for name in order:
            if name in t.procs:
                t.procs[name].stop()


def until(
    t: Team, pred: object, what: str, timeout: float = DEADLINE, may_end: str | None = None
) -> None:
    """Poll `pred` against a deadline; fail at once if a process exits (but `may_end` with 0)."""

    def check() -> bool:
        t.alive(may_end)
        return bool(pred())  # type: ignore[operator]

    wait_for(check, what, timeout)


@contextmanager
def watcher(net: netns.Net, uav: str, key: str) -> Iterator[subprocess.Popen[str]]:
    w = subprocess.Popen(
        [*net.exec_prefix(uav), sys.executable, "-c", WATCH, net.router_local(), key],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert w.stdout is not None
        assert w.stdout.readline().strip() == "ready", w.stderr.read() if w.stderr else ""
        yield w
    finally:
        w.terminate()
        w.wait(DEADLINE)


def separation(log_path: Path) -> report.Report:
    assert contract.check(log_path) == []
    return report.analyse(report.load(log_path), log_path)


@dataclass
class CutRun:
    rep: report.Report
    log: reader.Log
    said: list[dict[str, Any]]  # uav1's statuses, heard in its own namespace
    figures: dict[str, Any]
    stderr: dict[str, str]
    before: dict[str, Any]
    during: dict[str, Any]


@pytest.fixture(scope="module")
def cut_run(tmp_path_factory: pytest.TempPathFactory) -> CutRun:
    """uav1's radio silent for 10 s (wall) mid-patrol, then back; one run for the tests below."""
    tmp = tmp_path_factory.mktemp("cut")
    cut_for = 10.0  # [s] wall (= sim time at speed-up 1)
    # no vehicle states over the radios: the others know uav1 only from its onboard's poses,
    # so the cut makes it silent to them (with the ground's states they would still see it)
    with netns.net(UAVS) as net, team(tmp, net, duration=120.0, ground_poses=False) as t:
        until(
            t,
            lambda: (
                {a.uav for a in assignments(t.records())} == set(UAVS)
                and clock_of(t.records()) >= 8.0
            ),
            "the patrol to run (assignments for every UAV, 8 s)",
        )
        with watcher(net, "uav1", wire.status_key("uav1")) as w:
            t_cut = clock_of(t.records())
            before = net.cut("uav1")
            end = time.monotonic() + cut_for
            wait_for(lambda: time.monotonic() >= end, "the cut", cut_for + 5.0)
            w.terminate()  # before the radio returns: all it heard is from the cut
            said = [json.loads(line) for line in w.communicate(timeout=DEADLINE)[0].splitlines()]
            during = net.restore("uav1")
        # the sim time of the restore, from what uav1 said last (a status a second at least):
        # the log's clock lags while the ground router waits on the cut radio
        t_back = max((s["stamp"] for s in said), default=clock_of(t.records()))
        until(
            t,
            lambda: any(
                a.uav == "uav1" and a.stamp > t_back + 0.5 for a in assignments(t.records())
            ),
            "a new assignment for uav1 after the radio returns",
        )
        t_end = clock_of(t.records())
    rep = separation(t.log_path)
    figures = {
        "t_cut": t_cut,
        "t_back": t_back,
        "t_end": t_end,
        "min_separation": rep.min_separation,
        "time_below_r_s": rep.time_below_r_s,
        "assignments": rep.assignments,
        "radio uav1 during the cut": {k: during[k] for k in ("a->b", "b->a")},
        "radio uav1 before": {k: before[k] for k in ("a->b", "b->a", "queued")},
    }
    print(json.dumps(figures))
    return CutRun(
        rep=rep,
        log=report.load(t.log_path),
        said=said,
        figures=figures,
        stderr={n: p.stderr() for n, p in t.procs.items()},
        before=before,
        during=during,
    )


def test_a_cut_radio_the_uav_holds_on_its_own_and_the_patrol_goes_on(cut_run: CutRun) -> None:
    """uav1's radio cut for 10 s: its onboard, still on its vehicle, finds the planner silent
    and holds; the others patrol on round it; no sample below r_s; after the radio returns
    the planner assigns uav1 sectors again (the fixture waits for that)."""
    r, rep, figures = cut_run, cut_run.rep, cut_run.figures
    t_cut, t_back = figures["t_cut"], figures["t_back"]
    err = "\n".join(r.stderr.values())
    assert rep.min_separation is not None and rep.min_separation > rep.r_s, figures
    assert rep.time_below_r_s == 0.0, figures
    # the cut was a cut: the radio dropped packets both ways and delivered none but those
    # already past its loss draw when the cut came (in flight, as netem's queue would still
    # deliver them: a full run once delivered 2 of them after the cut)
    in_flight = r.before["queued"]
    for way in ("a->b", "b->a"):
        assert r.during[way]["dropped"] > r.before[way]["dropped"], figures
        delivered = r.during[way]["delivered"] - r.before[way]["delivered"]
        assert 0 <= delivered <= in_flight, (delivered, in_flight, figures)
    # uav1 on its own: its onboard saw the planner silent and held (or escaped), commanding
    # its vehicle all along (the sim's failsafe never had to hover it)
    # the first "planner silent" uav1 said, heard in its own namespace as it said it (the
    # log's clock lags the sim's by a second or more while the ground router waits on the
    # cut radio, so t_cut and t_back are only bounds); everything after it is a hold
    silent = [s["stamp"] for s in r.said if s["reason"] == "planner silent"]
    assert silent, r.said
    settled = min(silent)
    in_cut = [s for s in r.said if s["stamp"] >= settled]
    assert all(s["mode"] in ("hold", "emergency") for s in in_cut), in_cut
    assert t_cut < settled < t_cut + 10.0, (t_cut, settled)
    assert "uav1: no command since" not in r.stderr["sim"], err
    states = [
        x.msg
        for x in r.log.records
        if x.topic == wire.state_key("uav1") and settled + 0.25 < x.log_time < t_back - 0.5
    ]
    # a hold, not patrol flight: it stays within r_a of where it stopped (its velocity filter
    # may still ease it away from the others' growing uncertainty while it cannot hear them;
    # patrol flight at V over the window would be several metres)
    assert len(states) > 20, len(states)
    path = sum(math.dist((a.x, a.y), (b.x, b.y)) for a, b in itertools.pairwise(states))
    figures["uav1 path while holding [m]"] = path
    assert path <= rep.r_a, figures
    # the others treat uav1 as silent: an obstacle where it was last heard, not a reason
    # to hold (README, "A vehicle is never forgotten"): they patrol on round it
    others = [
        x.msg
        for x in r.log.records
        if isinstance(x.msg, wire.Status) and x.msg.uav != "uav1" and settled < x.msg.stamp < t_back
    ]
    seen = [(s.uav, s.mode, s.reason) for s in others]
    assert {s.uav for s in others if s.mode == "transit"} == {"uav2", "uav3"}, seen
    assert "Traceback" not in err, err


def test_a_cut_radio_the_silent_uav_is_never_forgotten(cut_run: CutRun) -> None:
    """While uav1 is silent the planner keeps it and its sector: nothing positive said it is
    gone (its token going with the lease is not). No bare "uav1 left" (the planner's line
    when it forgets a UAV), and no other UAV drew uav1's sector until uav1 drew again."""
    err = cut_run.stderr["planner"]
    assert re.search(r"^planner: uav1 left at t=[\d.]+ s$", err, re.M) is None, err
    t_cut, t_back = cut_run.figures["t_cut"], cut_run.figures["t_back"]
    drawn = [x.msg for x in cut_run.log.records if isinstance(x.msg, wire.Assignment)]
    mine = [a.sector for a in drawn if a.uav == "uav1" and a.stamp <= t_cut]
    assert mine, drawn
    again = min((a.stamp for a in drawn if a.uav == "uav1" and a.stamp > t_cut), default=1e9)
    taken = [a for a in drawn if a.uav != "uav1" and t_cut < a.stamp < again]
    assert all(a.sector != mine[-1] for a in taken), (mine[-1], taken, t_back)


@dataclass
class LossyRun:
    rep: report.Report
    per_uav: dict[str, int]
    late: dict[str, float]
    counters: dict[str, Any]
    figures: dict[str, Any]


LOSSY_DURATION = 30.0  # [s] sim = wall at speed-up 1


@pytest.fixture(scope="module")
def lossy_run(tmp_path_factory: pytest.TempPathFactory) -> LossyRun:
    """30 % loss and 200 ms delay each way on every UAV's radio for a short patrol
    (benchmarks/netfaults.py runs the issue's 600 s)."""
    tmp = tmp_path_factory.mktemp("lossy")
    with netns.net(UAVS) as net, team(tmp, net, LOSSY_DURATION, faults=(0.3, 0.2)) as t:
        counters = fly(t, LOSSY_DURATION)
    return lossy_figures(t, counters)


def fly(t: Team, duration: float) -> dict[str, Any]:
    """Wait for the sim to run its `duration`; the radios' counters then."""
    until(
        t,
        lambda: t.procs["sim"].p.poll() is not None,
        "the sim to run its duration",
        timeout=duration * 3 + DEADLINE,
        may_end="sim",
    )
    return {u: t.net.radio_counters(u) for u in UAVS}


def lossy_figures(t: Team, counters: dict[str, Any]) -> LossyRun:
    """The figures of a finished lossy run, from its log."""
    rep = separation(t.log_path)
    recs = [x.msg for x in report.load(t.log_path).records if isinstance(x.msg, wire.Assignment)]
    per_uav = {u: len([a for a in recs if a.uav == u]) for u in UAVS}
    late = {u: max((a.stamp for a in recs if a.uav == u), default=0.0) for u in UAVS}
    figures = {
        "min_separation": rep.min_separation,
        "time_below_r_s": rep.time_below_r_s,
        "assignments": per_uav,
        "last assignment": late,
        "hold [s]": rep.idle_time,
        "radios": {u: {k: c[k] for k in ("a->b", "b->a")} for u, c in counters.items()},
    }
    print(json.dumps(figures))
    return LossyRun(rep=rep, per_uav=per_uav, late=late, counters=counters, figures=figures)


def test_lossy_delayed_radios_keep_separation(lossy_run: LossyRun) -> None:
    """30 % loss and 200 ms delay on every radio: no sample below r_s, and the loss was
    applied (about 30 % of the packets each way)."""
    rep, figures = lossy_run.rep, lossy_run.figures
    assert rep.min_separation is not None and rep.min_separation > rep.r_s, figures
    assert rep.time_below_r_s == 0.0, figures
    for u, c in lossy_run.counters.items():
        for way in ("a->b", "b->a"):
            got = c[way]["dropped"] / max(1, c[way]["received"])
            assert 0.2 < got < 0.4, (u, way, figures)


# The same 30 s unperturbed (``benchmarks/netfaults.py --duration 30 --loss 0 --delay 0``):
# 4 assignments per UAV, 0.2 s in hold each (waiting for the first target). The lossy run
# must keep at least half of that patrol going, every UAV in transit most of the time.
MIN_ASSIGNMENTS = 2  # per UAV in LOSSY_DURATION: half the unperturbed 4
MAX_HOLD = 0.2 * LOSSY_DURATION  # [s] per UAV: a fifth of the run (unperturbed 0.2 s)


def test_lossy_delayed_radios_the_patrol_goes_on(lossy_run: LossyRun) -> None:
    """30 % loss and 200 ms delay on every radio: the patrol goes on. The real-time streams
    that cross the radio (poses, targets) go best effort over each radio's UDP link, so a
    lost packet holds nothing back, and the planner's silence threshold adds the delay
    poses arrive with (planner.core ``heard``). With the set-up of before (TCP radios,
    every stream reliable) every UAV had one assignment and 21-28 s of the 30 in hold: the
    planner took them for silent, their poses 2.5-3.2 s late."""
    figures = lossy_run.figures
    for u in UAVS:
        assert lossy_run.per_uav[u] >= MIN_ASSIGNMENTS, (u, figures)
        # in hold at most a fifth of the run, so in transit the rest: on till the end (no
        # bound on the last assignment's time: one far sector is up to 17 s of flight)
        assert lossy_run.rep.idle_time[u] <= MAX_HOLD, (u, figures)


def test_namespaces_and_radios_go_on_close() -> None:
    """Teardown: every namespace of the run is deleted and every radio forwarder ends
    (other runs on the machine use the same addresses in their own namespaces)."""
    with netns.net(UAVS) as net:
        prefix = net.prefix
        assert len(netns.leftover(prefix)) == 1 + len(UAVS)
        links = net.forwarders()
        assert links and all(p.poll() is None for p in links)
    assert netns.leftover(prefix) == []
    assert all(p.poll() is not None for p in links)


# An attacker on the ground's side of uav1's radio (argv: the radio's device, the ground
# bridge's HOST:PORT, the profile, how many of each): it captures genuine datagrams both
# ways off the device, then sends the ground bridge the captured UAV ones again
# (replays), the captured ground ones back (reflected), poses of uav1 sealed with uav2's
# key (under uav2's key id, and under uav1's: forged), uav1's key sealing what the UAV may
# not send (a target, another UAV's pose), and junk. Every pose it seals is at x = 99 m,
# so the log shows whether one got through. Prints what it sent, by kind, as JSON.
ATTACK = """
import json, os, socket, sys, time
from pathlib import Path
from patrol import wire
from patrol.runtime.radio import channel, keys, routes
dev, host, port = sys.argv[1], sys.argv[2], int(sys.argv[3])
root, n = Path(sys.argv[4]), int(sys.argv[5])
cap = socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(0x0003))
cap.bind((dev, 0))
up, down = [], []
while len(up) < n or len(down) < n:
    pkt, addr = cap.recvfrom(65536)
    ihl = (pkt[0] & 15) * 4
    if pkt[0] >> 4 != 4 or pkt[9] != 17 or int.from_bytes(pkt[ihl + 2:ihl + 4], "big") != port:
        continue
    (down if addr[2] == socket.PACKET_OUTGOING else up).append(pkt[ihl + 8:])
cap.close()
k1, k2 = keys.load(root / "uav1"), keys.load(root / "uav2")
pose = wire.Pose(uav="uav1", stamp=1.0, x=99.0, y=1.0, heading=0.0, speed=0.0)
body = wire.encode(pose)
def sealed(key, what, count):
    tx = channel.Sender(key, routes.UAV, 7)
    return [tx.seal(what, body, time.time_ns() // 1000) for _ in range(count)]
kinds = {
    "replay": up[:n],
    "wrong direction": down[:n],
    "another key id": sealed(k2, wire.pose_key("uav1"), n),
    "forged": sealed(keys.RadioKey("uav2", k1.key_id, k2.key), wire.pose_key("uav1"), n),
    "key not allowed": sealed(k1, wire.target_key("uav1"), n // 2)
    + sealed(k1, wire.pose_key("uav2"), n - n // 2),
    "bad frame": [os.urandom(40) for _ in range(n)],
}
tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for datagrams in kinds.values():
    for d in datagrams:
        tx.sendto(d, (host, port))
print(json.dumps({k: len(v) for k, v in kinds.items()}), flush=True)
"""
ATTACKS = 40  # datagrams of each kind


@dataclass
class SecureLossyRun(LossyRun):
    sent: dict[str, int]  # the attack's datagrams, by kind
    refused: dict[str, int]  # the ground bridge of uav1's refusals, by reason
    poses_at_99: int  # uav1 poses in the log at the attack's x


@pytest.fixture(scope="module")
def secure_lossy_run(tmp_path_factory: pytest.TempPathFactory) -> SecureLossyRun:
    """The lossy run in the secure profile (``secure_team``: a router per UAV and the radio
    bridge): 30 % loss and 200 ms delay each way on every radio, mTLS and the ACL on the
    routers' TLS link, the radio key on the bridge's datagrams. Once the patrol runs, the
    ``ATTACK`` on uav1's ground bridge."""
    tmp = tmp_path_factory.mktemp("secure-lossy")
    with netns.net(UAVS) as net, secure_team(tmp, net, LOSSY_DURATION, faults=(0.3, 0.2)) as t:
        until(t, lambda: clock_of(t.records()) >= 5.0, "the patrol to run (5 s)")
        host, port = net.radio_address("uav1", "ground").split(":")
        r = subprocess.run(
            [
                *net.exec_prefix(None),
                *(sys.executable, "-c", ATTACK, "radio1", host, port),
                *(str(tmp / "secure"), str(ATTACKS)),
            ],
            capture_output=True,
            text=True,
            timeout=DEADLINE,
        )
        assert r.returncode == 0, r.stderr
        sent = json.loads(r.stdout)
        counters = fly(t, LOSSY_DURATION)
    run = lossy_figures(t, counters)
    said = t.procs["bridge uav1 ground"].stderr()
    m = re.search(r"refused: (.*); sending", said)
    assert m, said
    refused = {k: int(v) for k, v in re.findall(r"([a-z][a-z ]*?) (\d+)(?:, |$)", m.group(1))}
    recs = report.load(t.log_path).records
    at_99 = [x for x in recs if isinstance(x.msg, wire.Pose) and x.msg.x == 99.0]
    return SecureLossyRun(**vars(run), sent=sent, refused=refused, poses_at_99=len(at_99))


def test_secure_profile_over_lossy_radios_keeps_separation(secure_lossy_run: LossyRun) -> None:
    """The secure profile over 30 % loss and 200 ms: the team joins with its certificates
    (each UAV's router over its radio), and no sample is below r_s."""
    rep, figures = secure_lossy_run.rep, secure_lossy_run.figures
    assert rep.min_separation is not None and rep.min_separation > rep.r_s, figures
    assert rep.time_below_r_s == 0.0, figures
    for u, c in secure_lossy_run.counters.items():
        for way in ("a->b", "b->a"):
            got = c[way]["dropped"] / max(1, c[way]["received"])
            assert 0.2 < got < 0.4, (u, way, figures)


def test_secure_profile_over_lossy_radios_the_patrol_goes_on(secure_lossy_run: LossyRun) -> None:
    """As the insecure profile's (``test_lossy_delayed_radios_the_patrol_goes_on``): the
    latest-value streams cross each radio as the bridge's datagrams, so a lost one delays
    only itself. Over TLS alone (every process a client of the ground's router) every UAV
    had one assignment and held most of the run."""
    figures = secure_lossy_run.figures
    for u in UAVS:
        assert secure_lossy_run.per_uav[u] >= MIN_ASSIGNMENTS, (u, figures)
        assert secure_lossy_run.rep.idle_time[u] <= MAX_HOLD, (u, figures)


def test_the_radio_bridge_refuses_replayed_reflected_and_forged_datagrams(
    secure_lossy_run: SecureLossyRun,
) -> None:
    """The ``ATTACK`` on uav1's ground bridge mid-patrol: every datagram refused and counted
    by its reason (replays, reflections, another UAV's key, forgeries, keys the UAV may not
    send, junk), none of its poses in the log, and the patrol went on (the tests above)."""
    run = secure_lossy_run
    for kind, n in run.sent.items():
        assert n == ATTACKS, run.sent
        assert run.refused.get(kind, 0) >= n, (kind, run.refused)
    assert run.poses_at_99 == 0
