"""Real processes over loopback for the distributed tests: ports, launching, a watching session.

Every test gets its own hub port (peer mode, multicast off, explicit
endpoints); synchronisation is by liveliness, matching status or polling
against a deadline, never by sleeping a fixed time. Deadlines are generous
so the tests hold on a loaded 2-core machine.
"""

from __future__ import annotations

import math
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from patrol import wire
from patrol.runtime import lifecycle, zenoh_config

DEADLINE = 60.0  # [s] wall: generous, for a loaded machine


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def hub(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def wait_for(pred: Callable[[], bool], what: str, timeout: float = DEADLINE) -> None:
    if not lifecycle.wait_until(pred, timeout, poll=0.01):
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Proc:
    """A child process ``python -m MODULE ...``; its stderr goes to a file in the test's tmp dir."""

    def __init__(
        self, tmp: Path, name: str, module: str, *args: str, prefix: Sequence[str] = ()
    ) -> None:
        """`prefix` goes before the command, e.g. ``ip netns exec NS`` (which execs it, so
        the signals still reach the Python process)."""
        self.name = name
        self.err_path = tmp / f"{name.replace(' ', '_')}.stderr"
        self.out_path = tmp / f"{name.replace(' ', '_')}.stdout"
        self._err = open(self.err_path, "wb")  # noqa: SIM115 - closed in stop()
        self._out = open(self.out_path, "wb")  # noqa: SIM115
        self.p = subprocess.Popen(
            [*prefix, sys.executable, "-m", module, *args],
            stdin=subprocess.DEVNULL,
            stdout=self._out,
            stderr=self._err,
        )

    def stderr(self) -> str:
        return self.err_path.read_text()

    def stdout(self) -> str:
        return self.out_path.read_text()

    def kill(self) -> None:
        self.p.send_signal(signal.SIGKILL)
        self.p.wait()

    def stop(self, timeout: float = 20.0) -> int:
        """SIGTERM, wait, SIGKILL; the exit status (-9 if it had to be killed)."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self._err.close()
        self._out.close()
        return int(self.p.returncode)

    def wait(self, timeout: float = DEADLINE) -> int:
        return int(self.p.wait(timeout))


def node_args(port: int, scenario: str, *extra: str) -> list[str]:
    return ["--scenario", scenario, "--connect", hub(port), *extra]


def sim_args(port: int, scenario: str, *extra: str) -> list[str]:
    return ["--scenario", scenario, "--listen", hub(port), *extra]


def recorded_sim(
    tmp: Path, port: int, log: Path, *sim_extra: str, rec_extra: Sequence[str] = ()
) -> tuple[Proc, Proc]:
    """The paper scenario's sim, its clock held until the recorder is up, and that
    recorder writing ``log``."""
    sim = Proc(
        tmp, "sim", "sim", *sim_args(port, "paper", *sim_extra, "--wait", "recorder/recorder")
    )
    rec = Proc(
        tmp, "recorder", "recorder", *node_args(port, "paper", "--log", str(log), *rec_extra)
    )
    return sim, rec


class Bus:
    """The test's own Zenoh session on the hub: watches liveliness, states, statuses, events."""

    def __init__(self, port: int) -> None:
        bus = zenoh_config.BusConfig(mode="peer", connect=(hub(port),))
        self.session = zenoh.open(zenoh_config.config(bus))
        fifo = zenoh.handlers.FifoChannel
        self._alive = self.session.liveliness().declare_subscriber(
            wire.ALL_ALIVE, fifo(1024), history=True
        )
        self._states = self.session.declare_subscriber(wire.state_key("*"), fifo(1 << 16))
        self._status = self.session.declare_subscriber(wire.ALL_STATUS, fifo(1 << 16))
        self._events = self.session.declare_subscriber(f"{wire.PREFIX}/planner/*", fifo(1 << 16))
        self._targets = self.session.declare_subscriber(wire.ALL_TARGETS, fifo(1 << 16))
        self.alive: set[str] = set()
        self.latest: dict[str, wire.Pose] = {}
        self.t = 0.0
        self.min_sep = math.inf
        self.statuses: list[wire.Status] = []
        self.events: list[Any] = []
        self.targets: list[wire.Target] = []

    def poll(self) -> None:
        for role, name, is_alive in lifecycle.liveliness_events(self._alive):
            (self.alive.add if is_alive else self.alive.discard)(f"{role}/{name}")
        for s in lifecycle.drain(self._states):
            p = wire.decode(str(s.key_expr), s.payload.to_bytes())
            assert isinstance(p, wire.Pose)
            self.latest[p.uav] = p
            self.t = max(self.t, p.stamp)
            for v, q in self.latest.items():
                if v != p.uav and q.stamp == p.stamp:
                    self.min_sep = min(self.min_sep, math.hypot(p.x - q.x, p.y - q.y))
        for s in lifecycle.drain(self._status):
            st = wire.decode(str(s.key_expr), s.payload.to_bytes())
            assert isinstance(st, wire.Status)
            self.statuses.append(st)
        for s in lifecycle.drain(self._events):
            self.events.append(wire.decode(str(s.key_expr), s.payload.to_bytes()))
        for s in lifecycle.drain(self._targets):
            t = wire.decode(str(s.key_expr), s.payload.to_bytes())
            assert isinstance(t, wire.Target)
            self.targets.append(t)

    def until(self, pred: Callable[[], bool], what: str, timeout: float = DEADLINE) -> None:
        def check() -> bool:
            self.poll()
            return pred()

        wait_for(check, what, timeout)

    def sep(self) -> float:
        """Current minimum pairwise separation of the latest states [m]."""
        ps = list(self.latest.values())
        return min(
            (math.hypot(a.x - b.x, a.y - b.y) for i, a in enumerate(ps) for b in ps[i + 1 :]),
            default=math.inf,
        )

    def assignments(self) -> list[wire.Assignment]:
        return [e for e in self.events if isinstance(e, wire.Assignment)]

    def put_matched(self, key: str, payload: bytes, timeout: float = DEADLINE) -> None:
        """Publish once a subscriber matches `key` (so the message is not lost before routing)."""
        pub = self.session.declare_publisher(key)
        wait_for(lambda: pub.matching_status.matching, f"a subscriber on {key}", timeout)
        pub.put(payload)
        pub.undeclare()

    def close(self) -> None:
        self.session.close()


@contextmanager
def bus(port: int) -> Iterator[Bus]:
    b = Bus(port)
    try:
        yield b
    finally:
        b.close()


def stop_all(procs: list[Proc]) -> dict[str, int]:
    return {p.name: p.stop() for p in procs}


def dropped_in_summary(err: str, proc: str) -> int:
    """The bad messages `proc` says it dropped in its summary line on stderr `err` (its
    ``stopped ... dropped N bad messages``, one line per process, lifecycle.say)."""
    m = re.search(rf"^{proc}: stopped .* dropped (\d+) bad messages$", err, re.M)
    assert m is not None, f"no summary line from {proc}\n{err}"
    return int(m.group(1))


def elapsed(t0: float) -> float:
    return time.monotonic() - t0
