"""Operator in the loop over real Zenoh: ``patrol op`` subprocesses against the real system.

One ``patrol up`` (recorder, sim, planner, two onboards as processes) per
module on its own loopback port; every request kind is sent by a real
``patrol op`` subprocess, accepted and rejected, and the effect is checked on
the bus (targets, vehicle states, assignments). The last test stops the
system and reads the recorded log: every request and reply is in it.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from patrol import wire
from patrol.log import contract, reader
from patrol.runtime import lifecycle
from patrol.wire import scenario as scen
from patrol.wire.operator import OperatorEvent, SetWeights, decode_reply
from tests.procs import DEADLINE, Bus, free_port, hub, wait_for

SPEEDUP = "10"
PAPER_REGION = """
[region.grid]
rows = 3
cols = 3
cell = 2.0
exclude = [[1, 1]]
"""


@dataclass
class System:
    port: int
    tmp: Path
    up: subprocess.Popen[bytes]
    bus: Bus
    log_sub: Any
    events: list[OperatorEvent] = field(default_factory=list)
    calls: int = 0  # requests sent by patrol op that reached the planner

    @property
    def log(self) -> Path:
        return self.tmp / "up.mcap"

    def poll(self) -> None:
        self.bus.poll()
        for s in lifecycle.drain(self.log_sub):
            ev = wire.decode(str(s.key_expr), s.payload.to_bytes())
            assert isinstance(ev, OperatorEvent)
            self.events.append(ev)

    def until(self, pred: Any, what: str, timeout: float = DEADLINE) -> None:
        def check() -> bool:
            self.poll()
            return bool(pred())

        wait_for(check, what, timeout)

    def op(self, *args: str, timeout: float = 30.0) -> tuple[int, dict[str, Any]]:
        """Run ``patrol op ARGS --json`` against this system; (exit status, reply)."""
        rc, out, err = run_op(self.port, *args, timeout=timeout)
        assert out, err
        doc = json.loads(out.splitlines()[-1])
        if "op" in doc:
            self.calls += 1
        return rc, doc

    def state(self) -> dict[str, Any]:
        rc, doc = self.op("status")
        assert rc == 0 and doc["accepted"]
        return dict(doc["state"])

    def uav(self, u: str) -> dict[str, Any]:
        return next(x for x in self.state()["uavs"] if x["uav"] == u)


def run_op(port: int, *args: str, timeout: float = 30.0) -> tuple[int, str, str]:
    cmd = [sys.executable, "-m", "patrol.cli", "op", *args]
    cmd += ["--connect", hub(port), "--timeout", str(timeout), "--json", "--operator", "tester"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout + DEADLINE)
    return r.returncode, r.stdout, r.stderr


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    tmp = tmp_path_factory.mktemp("operator")
    port = free_port()
    cmd = [sys.executable, "-m", "patrol.cli", "up", "--scenario", "paper"]
    cmd += ["--duration", "100000", "--speedup", SPEEDUP, "--log", str(tmp / "up.mcap")]
    cmd += ["--hub", hub(port), "--no-status"]
    with open(tmp / "up.stdout", "wb") as out, open(tmp / "up.stderr", "wb") as err:
        up = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=err)
    bus = Bus(port)
    log_sub = bus.session.declare_subscriber(
        wire.OPERATOR_LOG_KEY, zenoh.handlers.FifoChannel(1024)
    )
    sys_ = System(port, tmp, up, bus, log_sub)
    try:
        # the planner is alive and has drawn a sector for each UAV
        sys_.until(
            lambda: (
                "planner/planner" in bus.alive
                and {a.uav for a in bus.assignments()} == {"uav1", "uav2"}
            ),
            "the planner to assign both UAVs",
        )
        yield sys_
    finally:
        if up.poll() is None:
            up.terminate()
            try:
                up.wait(DEADLINE)
            except subprocess.TimeoutExpired:
                up.kill()
                up.wait()
        bus.close()


def _near(p: wire.Pose, x: float, y: float, tol: float) -> bool:
    return math.hypot(p.x - x, p.y - y) <= tol


# --- each request, rejected and accepted ------------------------------------------


def test_status(system: System) -> None:
    rc, doc = system.op("status")
    assert rc == 0 and doc["accepted"] and doc["op"] == "status"
    st = doc["state"]
    assert len(st["sectors"]) == 8 and abs(math.fsum(st["weights"]) - 1.0) <= 1e-9
    assert [u["uav"] for u in st["uavs"]] == ["uav1", "uav2"]
    assert doc["replier"]  # the planner's Zenoh id
    # human-readable by default
    r = subprocess.run(
        [sys.executable, "-m", "patrol.cli", "op", "status", "--connect", hub(system.port)],
        capture_output=True,
        text=True,
        timeout=DEADLINE,
    )
    system.calls += 1
    assert r.returncode == 0 and r.stdout.startswith("status: accepted")
    assert "sector   0" in r.stdout and "uav2:" in r.stdout
    # an undecodable request is answered (rejected) and logged, not dropped
    replies = system.bus.session.get(
        wire.OPERATOR_REQUEST_KEY, payload=b'{"op": "status"}', timeout=30.0
    )
    got = [r.ok for r in replies if r.ok is not None]
    system.calls += 1
    assert len(got) == 1
    rep = json.loads(got[0].payload.to_bytes())
    assert rep["accepted"] is False and "invalid request" in rep["reason"]


def test_weights(system: System) -> None:
    for args, reason in [
        (("0.5", "0.5"), "2 weights for 8 sectors"),
        (("-0.125", *["0.125"] * 6, "0.375"), "weights[0]"),
        (("0.1",) * 8, "not 1"),
    ]:
        rc, doc = system.op("weights", *args)
        assert rc == 1 and not doc["accepted"] and reason in doc["reason"], doc
    w = ["0.3", "0.1", "0.1", "0.1", "0.1", "0.1", "0.1", "0.1"]
    rc, doc = system.op("weights", *w)
    assert rc == 0 and doc["accepted"], doc
    assert doc["state"]["weights"] == [float(x) for x in w]
    # non-finite numbers cannot travel as JSON: a usage error before any request
    rc, _out, err = run_op(system.port, "weights", "nan", *["0.125"] * 7)
    assert rc == 2 and "not a finite number" in err


def test_exclude_mid_patrol_no_uav_is_assigned_it_then_include(system: System) -> None:
    rc, doc = system.op("exclude", "8")
    assert rc == 1 and "sector 8 does not exist" in doc["reason"]
    rc, doc = system.op("include", "3")
    assert rc == 1 and "sector 3 is not excluded" in doc["reason"]
    rc, doc = system.op("exclude", "3")
    assert rc == 0 and doc["accepted"], doc
    assert doc["state"]["excluded"] == [3] and doc["state"]["weights"][3] == 0.0
    t_ex = doc["stamp"]
    assert all(u["sector"] != 3 for u in doc["state"]["uavs"])
    rc, doc = system.op("exclude", "3")
    assert rc == 1 and "already excluded" in doc["reason"]

    def after() -> list[wire.Assignment]:
        return [a for a in system.bus.assignments() if a.stamp >= t_ex]

    system.until(lambda: len(after()) >= 8, "8 assignments after the exclusion")
    assert all(a.sector != 3 for a in after()), [a.sector for a in after()]
    assert all(a.weights_after[3] == 0.0 for a in after())
    assert all(abs(math.fsum(a.weights_after) - 1.0) <= 1e-9 for a in after())
    rc, doc = system.op("include", "3")
    assert rc == 0 and doc["accepted"] and doc["state"]["excluded"] == []


def test_region(system: System, tmp_path: Path) -> None:
    bad = tmp_path / "one.toml"
    bad.write_text("[region]\nwaypoints = [[1.0, 1.0]]\n")
    rc, doc = system.op("region", str(bad))
    assert rc == 1 and "1 sectors for 2 UAVs" in doc["reason"]
    typo = tmp_path / "typo.toml"
    typo.write_text("[region]\nwaypoint = [[1.0, 1.0]]\n")
    rc, _out, err = run_op(system.port, "region", str(typo))
    assert rc == 2 and "patrol: error:" in err  # checked before sending
    square = tmp_path / "square.toml"
    square.write_text(
        "weights = [0.4, 0.2, 0.2, 0.2]\n[region.grid]\nrows = 2\ncols = 2\ncell = 3.0\n"
    )
    rc, doc = system.op("region", str(square))
    assert rc == 0 and doc["accepted"], doc
    sectors = [tuple(p) for p in doc["state"]["sectors"]]
    assert sectors == [(1.5, 1.5), (1.5, 4.5), (4.5, 1.5), (4.5, 4.5)]
    t_set = doc["stamp"]
    system.until(
        lambda: len([a for a in system.bus.assignments() if a.stamp >= t_set]) >= 4,
        "assignments in the new region",
    )
    for a in system.bus.assignments():
        if a.stamp >= t_set:
            assert tuple(a.waypoint) in sectors
    paper = tmp_path / "paper.toml"
    paper.write_text(PAPER_REGION)
    rc, doc = system.op("region", str(paper))
    assert rc == 0 and len(doc["state"]["sectors"]) == 8


def test_pause_and_resume(system: System) -> None:
    rc, doc = system.op("resume", "uav1")
    assert rc == 1 and "neither paused nor sent home" in doc["reason"]
    rc, doc = system.op("pause", "ghost")
    assert rc == 1 and "unknown UAV 'ghost'" in doc["reason"]
    # uav1's vehicle states from before the pause on, and its onboard's statuses after it
    states = system.bus.session.declare_subscriber(
        wire.state_key("uav1"), zenoh.handlers.FifoChannel(1 << 16)
    )
    n0 = len(system.bus.statuses)
    rc, doc = system.op("pause", "uav1")
    assert rc == 0 and doc["accepted"], doc
    me = next(u for u in doc["state"]["uavs"] if u["uav"] == "uav1")
    assert me["mode"] == "paused" and me["target_mode"] == "hold"
    spot = me["waypoint"]  # the planner's last known position of uav1

    def held() -> list[wire.Status]:
        return [
            st
            for st in system.bus.statuses[n0:]
            if st.uav == "uav1" and st.reason == "planner hold"
        ]

    system.until(lambda: bool(held()), "uav1's onboard to take the hold")
    t_s = held()[0].stamp
    # the vehicle really hovers
    system.until(
        lambda: (
            system.bus.latest["uav1"].stamp > t_s + 2.0 and system.bus.latest["uav1"].speed == 0.0
        ),
        "uav1 to hover",
    )
    seen = [wire.decode(str(s.key_expr), s.payload.to_bytes()) for s in lifecycle.drain(states)]
    states.undeclare()
    path = [p for p in seen if isinstance(p, wire.Pose)]
    # ... where the pause found it: the spot is a state it flew through (t_spot); it flew
    # on until the hold reached its onboard and the sim (t_stop), at most V, and stays there.
    # How far it flew on is the pause's latency, wall time x the speed-up, so no fixed
    # distance holds on a loaded machine (0.2 m is 40 ms of wall time at 10x).
    at_spot = [p.stamp for p in path if math.hypot(p.x - spot[0], p.y - spot[1]) < 1e-9]
    assert at_spot, "the paused spot is not a state of uav1"
    t_spot = at_spot[-1]
    t_stop = next(p.stamp for p in path if p.stamp >= t_s and p.speed == 0.0)
    v = next(veh.speed for veh in scen.load("paper").vehicles if veh.id == "uav1")
    flown = v * (t_stop - t_spot)  # [m] the farthest it can have flown from the spot
    assert _near(system.bus.latest["uav1"], spot[0], spot[1], flown + 1e-6)
    rc, doc = system.op("pause", "uav1")
    assert rc == 1 and "already paused" in doc["reason"]
    rc, doc = system.op("resume", "uav1")
    assert rc == 0 and doc["accepted"], doc
    assert system.uav("uav1")["mode"] == "patrol"
    system.until(lambda: system.bus.latest["uav1"].speed > 0.0, "uav1 to fly on")


def test_home(system: System) -> None:
    rc, doc = system.op("home", "uav9")
    assert rc == 1 and "unknown UAV 'uav9'" in doc["reason"]
    rc, doc = system.op("home", "uav2")
    assert rc == 0 and doc["accepted"], doc
    assert system.uav("uav2")["mode"] in ("homing", "home")
    system.until(
        lambda: (
            _near(system.bus.latest["uav2"], 5.8, 5.8, 0.15)
            and system.bus.latest["uav2"].speed == 0.0
        ),
        "uav2 to hover at its start",
    )
    assert system.uav("uav2")["mode"] == "home"
    rc, doc = system.op("resume", "uav2")
    assert rc == 0 and doc["accepted"], doc


def test_no_planner_exits_nonzero_within_the_timeout() -> None:
    port = free_port()  # nobody listens here
    t0 = time.monotonic()
    rc, out, err = run_op(port, "status", timeout=2.0)
    wall = time.monotonic() - t0
    assert rc == 3, (out, err)
    assert "no planner answered within 2 s" in err
    assert json.loads(out)["accepted"] is False
    assert wall < 2.0 + 15.0  # the timeout plus interpreter start on a loaded machine


def test_a_planner_without_a_clock_still_answers(tmp_path: Path) -> None:
    """The planner answered only on a clock tick: with no sim (not started yet, or its run
    over, as in tests/test_checkpoint.py on a loaded machine) `patrol op` heard nothing.
    It answers a query that waited a moment without a tick, at the last tick's time."""
    from tests.procs import Proc, node_args

    port = free_port()
    planner = Proc(tmp_path, "planner", "planner", *node_args(port, "paper", "--listen", hub(port)))
    try:
        rc, out, err = run_op(port, "status", timeout=20.0)
        assert rc == 0, (out, err, planner.stderr())
        assert json.loads(out.splitlines()[-1])["state"]["stamp"] == 0.0
        rc, out, err = run_op(port, "exclude", "3", timeout=20.0)
        assert rc == 0 and json.loads(out.splitlines()[-1])["state"]["excluded"] == [3], err
    finally:
        assert planner.stop() == 0, planner.stderr()


# --- the log ------------------------------------------------------------------------


def test_every_request_and_reply_is_on_the_bus_and_in_the_log(system: System) -> None:
    rc, _ = system.op("exclude", "99")
    assert rc == 1
    system.until(lambda: len(system.events) >= system.calls, "an event per request")
    assert len(system.events) == system.calls
    by_tester = [e for e in system.events if e.operator == "tester"]
    assert by_tester and all(e.querier for e in by_tester)  # patrol op attaches its zid
    assert all(e.request is not None for e in by_tester)
    assert any(e.request is None and e.raw for e in system.events)  # the undecodable one
    # stop the system; the recorder has written every event
    system.up.terminate()
    system.up.wait(DEADLINE * 2)
    log = reader.read(system.log)
    logged = [r.msg for r in log.records if r.topic == wire.OPERATOR_LOG_KEY]

    def order(e: OperatorEvent) -> tuple[float, float]:
        return (e.stamp, e.wall or 0.0)

    assert sorted(logged, key=order) == sorted(system.events, key=order)
    assert contract.check(system.log) == []
    assert log.bad == 0


def test_every_accepted_request_of_a_burst_is_in_the_log(tmp_path: Path) -> None:
    """The issue's probe: a burst of 1000 weight changes with --state: 543 accepted, 74 of
    those absent from the log (the recorder dropped their events as "behind the clock":
    the planner stamped them with the step's time after a second of fsyncs). Accepted
    means recorded: one save for the burst, events stamped when published."""
    from tests.procs import Proc, node_args, sim_args

    port = free_port()
    log = tmp_path / "burst.mcap"
    run = ["--run", "r1"]
    waits = ["--wait", "onboard/uav1", "--wait", "onboard/uav2", "--wait", "planner/planner"]
    waits += ["--wait", "recorder/recorder"]
    sim_extra = ["--speedup", "5", "--duration", "100000", *run, *waits]
    procs = [
        Proc(tmp_path, "recorder", "recorder", *node_args(port, "paper", "--log", str(log), *run)),
        Proc(tmp_path, "sim", "sim", *sim_args(port, "paper", *sim_extra)),
        Proc(tmp_path, "uav1", "onboard", *node_args(port, "paper", "--uav", "uav1", *run)),
        Proc(tmp_path, "uav2", "onboard", *node_args(port, "paper", "--uav", "uav2", *run)),
    ]
    state = ["--state", str(tmp_path / "planner.json"), "--wait", "recorder/recorder"]
    procs.append(Proc(tmp_path, "planner", "planner", *node_args(port, "paper", *state, *run)))
    n = 1000
    accepted: set[float] = set()
    try:
        b = Bus(port)
        try:
            b.until(lambda: len(b.assignments()) >= 2, "the first draws")
            querier = b.session.declare_querier(wire.OPERATOR_REQUEST_KEY, timeout=60.0)
            wait_for(lambda: querier.matching_status.matching, "the planner's queryable")
            pending = []
            for k in range(n):
                w = [1.0 / 8] * 8
                w[k % 8], w[(k + 1) % 8] = 0.0, 0.25  # sums to 1, one weight per sector
                req = SetWeights(weights=w, operator="burst", stamp=1.0 + k)
                pending.append(b.session.get(wire.OPERATOR_REQUEST_KEY, payload=wire.encode(req)))
            for k, replies in enumerate(pending):
                for r in replies:
                    if r.ok is not None and decode_reply(r.ok.payload.to_bytes()).accepted:
                        accepted.add(1.0 + k)
            querier.undeclare()
            t = b.t
            b.until(lambda: b.t > t + 5.0, "5 s of sim time after the burst")
        finally:
            b.close()
    finally:
        for p in reversed(procs):
            p.stop()
    assert len(accepted) >= n // 2, len(accepted)
    logged = {
        r.msg.request.stamp
        for r in reader.read(log).records
        if isinstance(r.msg, OperatorEvent) and r.msg.request and r.msg.reply.accepted
    }
    missing = sorted(accepted - logged)
    assert missing == [], (len(missing), procs[0].stderr()[-2000:])
