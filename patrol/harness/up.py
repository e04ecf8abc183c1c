"""``patrol up``: recorder, sim, planner and one onboard per UAV as separate OS processes.

Each process is ``sys.executable -m MODULE ...`` (a fresh interpreter, never a
fork: Zenoh sessions are not fork-safe). The sim listens on the hub endpoint
(``--hub``; by default a free loopback port of this run's own, so runs on one machine
never meet) and every other process connects to it; the first line names the run and
its hub, and the run is registered on this machine (patrol.runtime.runs) while it
flies, so ``patrol op``, ``python -m live`` and ``python -m recorder`` find it. The sim
starts its clock only when it sees every other process's liveliness token (and a
subscriber on every vehicle state key). While the run goes, ``patrol up`` watches the
bus from its own session and shows one status line: sim time, each UAV's mode, the
minimum separation so far; the processes' own lines go above it, never onto it.

``--link mavlink``: each onboard flies its own simulated autopilot over
MAVLink on a free loopback UDP port (``python -m sim --mavlink``,
sim/mavlink_vehicle.py, which also runs the clock); every onboard is started
with ``--takeoff``, since ``patrol up`` itself is the operator's request to fly.

At the end of the sim's duration (or on Ctrl-C / SIGTERM) it stops the
onboard and planner processes, then the recorder (so the log holds
everything), each with SIGTERM, then waits, then kills what is left. Exit
status: 0 after a complete run, 1 if any process died or had to be killed
(or the run could not start), 130 after Ctrl-C.

The log: ``--log`` is checked before anything starts (a directory, a folder that cannot
be made or written: one line, exit 2), and a log that exists is never overwritten: the
run writes the next free part beside it (patrol.log.rotate), named in the first line.
The recorder does not fly: if it exits, ``patrol up`` says so and the flight goes on
unrecorded (exit status 1 at the end).

``--secure DIR`` (a profile of ``patrol secure init DIR``) runs the secure
profile instead: a Zenoh router process (patrol.runtime.router, with the
profile's TLS listener, mTLS and access control) on the hub endpoint (a free
``tls/127.0.0.1`` port by default), and every process as a TLS client of it with its own
identity; the status watcher uses the recorder's (read-only) identity. The
router is stopped last. Without it, ``patrol up`` says in one line at start
that it runs the insecure development profile.
"""

from __future__ import annotations

import argparse
import math
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from patrol.errors import UserError
from patrol.runtime import zenoh_config

STOP_WAIT = 10.0  # [s] wall, per process, after SIGTERM before SIGKILL
INSECURE_NOTE = (
    "insecure development profile: plain TCP on loopback, no authentication, "
    "no access control (use --secure DIR, after `patrol secure init DIR`, for a deployment)"
)


@dataclass
class Watch:
    """What the status line and the summary show, from the bus."""

    ids: list[str]
    t: float = 0.0
    modes: dict[str, str] = field(default_factory=dict)
    states: dict[str, Any] = field(default_factory=dict)
    min_sep: float = math.inf
    min_sep_t: float = 0.0
    emergencies: int = 0
    assignments: int = 0
    conflicts: int = 0

    def on_state(self, pose: Any) -> None:
        self.states[pose.uav] = pose
        self.t = max(self.t, pose.stamp)
        for v, other in self.states.items():
            if v != pose.uav and other.stamp == pose.stamp:
                d = math.hypot(other.x - pose.x, other.y - pose.y)
                if d < self.min_sep:
                    self.min_sep, self.min_sep_t = d, pose.stamp

    def on_status(self, st: Any) -> None:
        if st.mode == "emergency" and self.modes.get(st.uav) != "emergency":
            self.emergencies += 1
        self.modes[st.uav] = st.mode

    def line(self) -> str:
        modes = " ".join(f"{u} {self.modes.get(u, '-')}" for u in self.ids)
        sep = "-" if math.isinf(self.min_sep) else f"{self.min_sep:.2f} m"
        return f"t={self.t:7.1f} s  {modes}  min sep {sep}"


class Console:
    """`patrol up`'s terminal: the processes' lines and the status line, never on one line.

    Each child's stderr comes through a pipe, a line at a time (``forward``); on a terminal
    the status line is cleared before a child's line is written and drawn again after it.
    """

    def __init__(self, tty: bool) -> None:
        self.tty = tty
        self._lock = threading.Lock()
        self._status = ""
        self._readers: list[threading.Thread] = []

    def forward(self, pipe: Any) -> None:
        """Copy `pipe` (a child's stderr) to ours, line by line, on a thread of its own."""

        def copy() -> None:
            for raw in pipe:
                self.line(raw.decode(errors="replace"))
            pipe.close()

        t = threading.Thread(target=copy, daemon=True)
        t.start()
        self._readers.append(t)

    def line(self, text: str) -> None:
        with self._lock:
            if self._status:
                sys.stdout.write("\r\x1b[K")
                sys.stdout.flush()
            sys.stderr.write(text if text.endswith("\n") else text + "\n")
            sys.stderr.flush()
            if self._status:
                sys.stdout.write(self._status)
                sys.stdout.flush()

    def status(self, text: str) -> None:
        """The status line: drawn in place on a terminal, else printed as a line."""
        with self._lock:
            if self.tty:
                self._status = text
                sys.stdout.write("\r" + text + "\x1b[K")
            else:
                sys.stdout.write(text + "\n")
            sys.stdout.flush()

    def done(self, timeout: float = STOP_WAIT) -> None:
        """After the processes ended: their last lines out, and the status line left as is."""
        for t in self._readers:
            t.join(timeout)
        with self._lock:
            if self._status:
                sys.stdout.write("\n")
                sys.stdout.flush()
            self._status = ""


def cmd_up(args: argparse.Namespace) -> int:
    """``patrol up``: check, start every process, watch the run, stop them (module docstring)."""
    from patrol.runtime import runs
    from patrol.wire import scenario as scen

    sc, hub = _check(args)
    run = secrets.token_hex(4)  # every process of this run shares it (patrol.runtime.clock)
    if args.log is None:
        args.log = f"logs/up-{run}.mcap"  # two runs in one folder never share a log
    given = args.log
    args.log = _log_path(Path(args.log))
    profile = f"secure profile {args.secure}" if args.secure else INSECURE_NOTE
    print(f"patrol up: run {run} on hub {hub}; {profile}", file=sys.stderr, flush=True)
    if args.log != given:
        print(
            f"patrol up: {given} exists (a log is never overwritten): this run's log is {args.log}",
            file=sys.stderr,
            flush=True,
        )
    router_cfg = _profile(args, hub, sc.vehicle_ids())
    specs = _specs(args, sc, hub, router_cfg, run)
    entry = runs.Run(
        run=run,
        hub=hub,
        pid=os.getpid(),
        scenario=sc.name,
        scenario_json=scen.to_json(sc).decode(),
        secure=bool(args.secure),
        started=time.time(),
    )
    with runs.registered(entry):
        return _fly(args, sc, hub, specs)


def _check(args: argparse.Namespace) -> tuple[Any, str]:
    """The scenario and the hub endpoint; UserError for a flag out of range, a scenario the
    machine cannot fly in real time, or a hub another run listens on."""
    from patrol.harness import capacity
    from patrol.runtime import cli_args

    sc = cli_args.scenario_from_args(args)
    if not (math.isfinite(args.speedup) and 0 < args.speedup <= 1e6):
        raise UserError(f"--speedup: {args.speedup} is not in (0, 1e6]")
    if not (math.isfinite(args.start_timeout) and 0 < args.start_timeout <= 86400):
        raise UserError(f"--start-timeout: {args.start_timeout} is not in (0, 86400] s")
    hub = args.hub or _free_hub("tls" if args.secure else "tcp")
    if not hub.startswith(("tcp/", "udp/", "quic/", "tls/", "unixsock-stream/")):
        raise UserError(f"--hub: {hub!r} is not a Zenoh endpoint such as tcp/127.0.0.1:7447")
    too_many = capacity.check_realtime(len(sc.vehicles), sc.control_rate, args.speedup)
    if too_many is not None:
        raise UserError(f"scenario {sc.name!r}: {too_many}")
    _check_hub_free(hub)
    return sc, hub


def _log_path(path: Path) -> str:
    """The log this run writes: `path`, or its next free part if a log is there; UserError
    (before anything starts) if none can be written there (patrol.log.rotate)."""
    from patrol.log import rotate

    rotate.check_writable(path)
    return str(rotate.fresh_path(path))


def _free_hub(proto: str) -> str:
    """A hub endpoint of this run's own: a loopback port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"{proto}/127.0.0.1:{s.getsockname()[1]}"


def _profile(args: argparse.Namespace, hub: str, ids: list[str]) -> Path | None:
    """With --secure: the router's config, once every identity the run needs is found in the
    profile (a missing one: UserError, now). Without: the insecure profile's note, None."""
    if not args.secure:
        return None
    from patrol.runtime import secure
    from patrol.runtime.secure.profile import identity_config

    if not hub.startswith("tls/"):
        raise UserError(f"--hub: {hub!r} is not a TLS endpoint (tls/HOST:PORT) for --secure")
    router_cfg = identity_config(args.secure, secure.ROUTER)
    live = [secure.LIVE] if args.foxglove is not None else []
    for who in [secure.SIM, secure.PLANNER, secure.RECORDER, *live, *ids]:
        identity_config(args.secure, who)
    return router_cfg


def _specs(
    args: argparse.Namespace, sc: Any, hub: str, router_cfg: Path | None, run: str
) -> list[tuple[str, list[str]]]:
    """(name, module and arguments) of every process of the run `run`, in start order."""
    ids = sc.vehicle_ids()
    common = ["--scenario", args.scenario, "--run", run]
    if args.seed is not None:
        common += ["--seed", str(args.seed)]
    if args.strategy is not None:
        common += ["--strategy", args.strategy]
    waits = [f"onboard/{u}" for u in ids] + ["planner/planner", "recorder/recorder"]
    sim_link, onboard_link = _links(args.link, ids)
    if args.foxglove is not None:
        if not 0 <= args.foxglove <= 65535:
            raise UserError(f"--foxglove: {args.foxglove} is not a port in 0..65535")
        _need_live_extra()
        waits.append("live/live")  # the clock starts once the bridge listens: it misses nothing
    duration = ["--duration", repr(sc.duration)]
    timeout = ["--wait-timeout", repr(args.start_timeout)]
    sim = ["sim", *common, *duration, "--speedup", repr(args.speedup)]
    sim += [*(["--listen", hub] if router_cfg is None else []), *timeout]
    sim += [*[a for w in waits for a in ("--wait", w)], *sim_link]
    specs: list[tuple[str, list[str]]] = [
        ("sim", sim),
        ("recorder", ["recorder", *common, *duration, "--log", args.log]),
        # the planner declares its token once the recorder's subscription reached it, so the
        # clock's first draws are in the log (planner/node.py)
        ("planner", ["planner", *common, "--wait", "recorder/recorder", *timeout]),
        *[(f"onboard {u}", ["onboard", "--uav", u, *common, *onboard_link[u]]) for u in ids],
    ]
    if args.foxglove is not None:
        live = ["live", *common, "--port", str(args.foxglove), "--host", args.foxglove_host]
        specs.append(("live", live))
    if router_cfg is not None:
        specs.insert(0, ("router", ["patrol.runtime.router", str(router_cfg), "--listen", hub]))
    return specs


def _links(link: str, ids: list[str]) -> tuple[list[str], dict[str, list[str]]]:
    """The vehicle link arguments of the sim and of each onboard (``--link mavlink``: each
    onboard its autopilot on a free loopback UDP port, and asked to take off)."""
    if link != "mavlink":
        return [], {u: [] for u in ids}
    try:
        import pymavlink  # noqa: F401
    except ImportError:
        raise UserError("--link mavlink needs pymavlink: pip install 'patrol[mavlink]'") from None
    ports = _free_udp_ports(len(ids))
    sim = ["--mavlink", *[a for p in ports for a in ("--mavlink-port", str(p))]]
    onboard = {
        u: ["--link", "mavlink", "--device", f"udpin:127.0.0.1:{port}", "--takeoff"]
        for u, port in zip(ids, ports, strict=True)
    }
    return sim, onboard


def _fly(args: argparse.Namespace, sc: Any, hub: str, specs: list[tuple[str, list[str]]]) -> int:
    """Start the processes, watch the run until the sim ends (or Ctrl-C / SIGTERM), stop
    them, print the summary; the exit status (module docstring)."""
    watch = Watch(sc.vehicle_ids())
    procs: dict[str, subprocess.Popen[bytes]] = {}
    interrupted = False
    failed: list[str] = []
    console = Console(sys.stdout.isatty() and not args.no_status)

    def on_term(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)  # also when started with SIGINT ignored (`cmd &`)
    session = None
    try:
        _start(procs, specs, args.secure, hub, console)
        session = _open_watcher(args.secure, hub)
        failed = _watch(session, procs, watch, sc, console, args.no_status)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        failed += _stop(procs)
        if session is not None:
            session.close()
        console.done()
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    _summary(args.log, watch, sc, failed, interrupted)
    if failed:
        return 1
    return 130 if interrupted else 0


def _start(
    procs: dict[str, subprocess.Popen[bytes]],
    specs: list[tuple[str, list[str]]],
    secure: str | None,
    hub: str,
    console: Console,
) -> None:
    """Each process as ``python -m MODULE ...`` into `procs`, before this process has a Zenoh
    session (and its threads). Each gets its own session id, so Ctrl-C reaches only `patrol
    up`, which stops them in order (recorder last); they get SIGTERM if `patrol up` dies.
    Their stderr comes through `console`."""
    for name, argv in specs:
        cmd = [sys.executable, "-m", argv[0], *argv[1:]]
        if name != "router" and secure:
            cmd += ["--secure", secure, "--connect", hub]
        elif name not in ("sim", "router"):
            cmd += ["--connect", hub]
        procs[name] = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        console.forward(procs[name].stderr)


def _open_watcher(secure: str | None, hub: str) -> Any:
    """The status watcher's session on the hub (with --secure the recorder's read-only
    identity, a client of the router)."""
    from patrol.runtime import lifecycle

    bus = zenoh_config.BusConfig(mode="client" if secure else "peer", connect=(hub,), secure=secure)
    cfg = zenoh_config.config(bus, identity="recorder")
    try:
        return lifecycle.open_session("patrol up", cfg)
    except lifecycle.SessionError as exc:
        raise UserError(f"patrol up: {exc}") from None


def _free_udp_ports(n: int) -> list[int]:
    """n distinct loopback UDP ports that were free a moment ago (the OS's ephemeral picks)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


def _need_live_extra() -> None:
    """UserError naming the extra when foxglove-sdk is not installed (before anything starts)."""
    import importlib.util

    if importlib.util.find_spec("foxglove") is None:
        raise UserError("--foxglove needs the live extra: pip install 'patrol[live]'")


def _check_hub_free(hub: str) -> None:
    """Refuse to start a run on a hub another run (or anything) already listens on: its
    processes would join the other run (two runs must never exchange traffic)."""
    proto, _, addr = hub.partition("/")
    host, _, port = addr.rpartition(":")
    if proto != "tcp" or not port.isdigit():
        return
    host = host.strip("[]")
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is no listener
            s.bind((host, int(port)))
    except OSError as exc:
        raise UserError(
            f"--hub {hub}: cannot listen there ({exc.strerror}); another run is probably "
            "using it: give this run its own --hub (e.g. tcp/127.0.0.1:7448)"
        ) from None


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the parent dies (Linux prctl PR_SET_PDEATHSIG)."""
    try:
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass  # not Linux: children outlive a killed `patrol up`


def _watch(
    session: Any,
    procs: dict[str, subprocess.Popen[bytes]],
    watch: Watch,
    sc: Any,
    console: Console,
    quiet: bool,
) -> list[str]:
    """Follow the run until the sim exits; the names of processes that died."""
    import zenoh

    from patrol import wire
    from patrol.runtime.edge import Inbox
    from patrol.runtime.lifecycle import drain

    inbox = Inbox("patrol up", sc.vehicle_ids(), report=lambda t: console.line(f"patrol up: {t}"))
    n = len(watch.ids)
    states = session.declare_subscriber(wire.state_key("*"), zenoh.handlers.RingChannel(64 * n))
    status = session.declare_subscriber(wire.ALL_STATUS, zenoh.handlers.FifoChannel(1 << 12))
    events = [
        session.declare_subscriber(k, zenoh.handlers.FifoChannel(1 << 12))
        for k in (wire.ASSIGNMENT_KEY, wire.CONFLICT_KEY)
    ]
    last_print = time.monotonic()
    unrecorded: list[str] = []
    while True:
        for s in drain(states):
            msg = inbox.decode(s)
            if isinstance(msg, wire.Pose):
                watch.on_state(msg)
        for s in drain(status):
            msg = inbox.decode(s)
            if isinstance(msg, wire.Status):
                watch.on_status(msg)
        for _s in drain(events[0]):
            watch.assignments += 1
        for s in drain(events[1]):
            msg = inbox.decode(s)
            if isinstance(msg, wire.Conflict) and msg.event == "start":
                watch.conflicts += 1
        if console.tty or (not quiet and time.monotonic() - last_print >= 5.0):
            console.status(watch.line())
            last_print = time.monotonic()
        dead = [name for name, p in procs.items() if p.poll() is not None]
        if "recorder" in dead and not unrecorded:
            # the recorder does not fly: the flight goes on (its exit is a failure at the end)
            unrecorded.append(f"recorder (exited at t={watch.t:.1f} s)")
            rc = procs["recorder"].returncode
            console.line(
                f"patrol up: the recorder exited (status {rc}) at t={watch.t:.1f} s: "
                "the flight goes on unrecorded"
            )
        dead = [d for d in dead if d != "recorder"]
        if "router" in dead:
            return dead + unrecorded
        if "sim" in dead:
            others = [d for d in dead if d != "sim"]
            return others + unrecorded + (["sim"] if procs["sim"].returncode != 0 else [])
        if dead:
            return dead + unrecorded
        time.sleep(0.05)


def _stop(procs: dict[str, subprocess.Popen[bytes]]) -> list[str]:
    """SIGTERM, wait, SIGKILL: onboards and planner first, then the sim, the recorder last."""
    failed: list[str] = []
    last = ("sim", "recorder", "router")
    order = [n for n in procs if n not in last]
    for group in (order, ["sim"], ["recorder"], ["router"]):
        live = [n for n in group if n in procs]
        for n in live:
            if procs[n].poll() is None:
                procs[n].send_signal(signal.SIGTERM)
        for n in live:
            try:
                rc = procs[n].wait(STOP_WAIT)
            except subprocess.TimeoutExpired:
                procs[n].kill()
                procs[n].wait()
                failed.append(f"{n} (killed after {STOP_WAIT:.0f} s)")
                continue
            if rc != 0:
                failed.append(f"{n} (exit status {rc})")
    return failed


def _summary(path: str, watch: Watch, sc: Any, failed: list[str], interrupted: bool) -> None:
    """The run's outcome, then the report of its log (the log is the authority: the live
    watcher may have joined the bus a moment after the first messages)."""
    from patrol.analysis import report

    print(
        f"patrol up: scenario {sc.name!r} seed {sc.seed}: reached t={watch.t:.1f} s "
        f"of {sc.duration:.1f} s{' (interrupted)' if interrupted else ''}"
    )
    for name in dict.fromkeys(failed):
        print(f"patrol up: process died: {name}", file=sys.stderr)
    print(f"log: {path}")
    try:
        report.print_report(path)
    except Exception as exc:  # no usable log: fall back to what was seen live
        print(f"patrol up: no report: {type(exc).__name__}: {exc}", file=sys.stderr)
        sep = "n/a" if math.isinf(watch.min_sep) else f"{watch.min_sep:.3f} m"
        print(
            f"seen live: min separation {sep}; emergencies {watch.emergencies}; "
            f"assignments {watch.assignments}; conflicts {watch.conflicts}"
        )
