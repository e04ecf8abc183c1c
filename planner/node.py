"""The planner process: PlannerCore on the bus, stepped by the sim clock.

On every clock tick (``patrol/sim/clock``, the control rate of sim time) the
planner applies liveliness changes (an onboard token appearing ->
``add_uav``, disappearing -> ``silence``: the UAV may still fly, so it keeps its
sector; in ``paper`` mode ``remove_uav``, whose conflict releases are
published), takes the latest pose of every UAV it plans for (the freshest of its
onboard's ``patrol/uav/{id}/pose``, which also tells the core the onboard is heard,
and the vehicle's own telemetry ``patrol/sim/{id}/state``, which does not die with
the onboard), applies statuses saying a UAV landed (``landed``), steps the core at the
clock's stamp and publishes what it returns: ``Target`` on
``patrol/uav/{id}/target``, ``Assignment`` on ``patrol/planner/assignment``,
``Conflict`` on ``patrol/planner/conflict``, ``Removed`` (the operator's ``remove``)
on ``patrol/planner/removed``.

A planner that falls behind steps once, at the newest accepted clock tick:
it never replays missed ticks. The ticks and the operator's queries wake one queue: a
query that waits ``IDLE_ANSWER`` without a tick (no sim yet, its run over, a stalled
clock) is answered at the last tick's time, so ``patrol op`` always hears the planner.

With ``--state FILE`` the planner's state (weights, exclusions, sector list,
plans, conflicts, the Generator) is checkpointed atomically at every change,
before anything that follows from it is published or confirmed to the
operator (planner.checkpoint), and restored at start: a planner killed and
restarted goes on with exactly the weights and operator changes it had.
Without it, a restarted planner begins afresh from the scenario.

``--wait ROLE/NAME`` (``patrol up`` gives ``recorder/recorder``): the planner declares
its own liveliness token only once it sees these, and, for a recorder, once its event
publisher matches a subscriber. The sim starts the clock when it sees the planner's
token, so the planner's first draws (t = 0) reach the recorder: in the peer mesh the
hub does not route between peers, and a recorder the sim already hears may not be
linked to the planner yet (its token then reaches the planner with its subscriptions,
over their own link). A planner's one-shot events (assignments, conflicts) are the ones
a late link loses for good; the other streams repeat.
"""

from __future__ import annotations

import argparse
import contextlib
import queue
from pathlib import Path
from typing import Any

from patrol import wire
from patrol.errors import UserError
from patrol.runtime import cli_args, edge, lifecycle, zenoh_config
from patrol.runtime.clock import WALL_JITTER
from patrol.runtime.lifecycle import Shell, drain, liveliness_events
from patrol.wire import Pose
from patrol.wire import scenario as scen
from planner import checkpoint, operator_node
from planner.core import PlannerCore, params_from

NAME = "planner"
TICKS = 1024  # clock ticks queued between two steps (more are dropped and counted)
IDLE_ANSWER = 0.2  # [s] wall an operator query waits for a clock tick before it is answered


def build_parser() -> argparse.ArgumentParser:
    p = cli_args.parser("python -m planner", __doc__)
    cli_args.scenario_args(p)
    cli_args.run_args(p)
    p.add_argument(
        "--state",
        metavar="FILE",
        help="checkpoint file: restored at start, rewritten atomically at every change",
    )
    cli_args.wait_args(p, "declaring the planner's own")
    zenoh_config.add_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    return lifecycle.run(NAME, serve, argv)


def serve(shell: Shell, argv: list[str] | None) -> None:
    """Set up, join the bus once the --wait tokens are seen, step at every clock tick."""
    args = build_parser().parse_args(argv)
    cli_args.non_negative("--wait-timeout", args.wait_timeout)
    sc = cli_args.scenario_from_args(args)
    shell.stop_on_signals()
    planner = Planner(sc, args.run, Path(args.state) if args.state else None)
    cfg = zenoh_config.config(zenoh_config.from_args(args), identity="planner")
    session = shell.open_session(cfg, then=planner.summary)
    planner.declare(session)
    planner.join(session, args.wait, args.wait_timeout)
    token = session.liveliness().declare_token(wire.alive_key("planner", "planner"))
    shell.on_close(token.undeclare)
    while True:
        now = planner.next_tick()
        if now is not None:
            planner.step(now)


class Planner:
    """PlannerCore on the bus: its inputs, checkpoint and publishers (module docstring)."""

    def __init__(self, sc: scen.Scenario, run: str, state: Path | None) -> None:
        self.ids = sc.vehicle_ids()
        self.run = run
        self.clock = edge.follower(NAME, sc, run)
        self.inbox = edge.Inbox(NAME, self.ids, self.clock)
        self.core = PlannerCore([], params_from(sc, sc.mode), sc.seed)
        self.state = state
        self.sc_hash = checkpoint.scenario_hash(scen.to_json(sc))
        self.restored_at = 0.0  # [s] sim time of the checkpoint restored
        if state is not None:
            self._restore(state, sc.vehicle_ids())
            self._writable(state)
        self.saved = checkpoint.fingerprint(self.core)
        self.live: set[str] = set()  # onboards whose token is there
        self.poses: dict[str, Pose] = {}
        self.gone: dict[str, float] = {}  # uav -> sim time [s] the operator removed it
        self.on_ground: set[str] = set()  # its latest status says it landed
        self.now = 0.0  # [s] sim time of the last tick
        self.steps = 0
        self.ticks_dropped = 0  # clock ticks that found the queue full
        self.unsaved: str | None = None  # why the last checkpoint save failed
        self.wake: queue.Queue[Any] = queue.Queue(TICKS)

    def _restore(self, state: Path, uavs: list[str]) -> None:
        """Go on from the checkpoint in `state`, if it is this scenario's and run's and it
        is one this scenario's planner can have (checkpoint.validate)."""
        cp = checkpoint.load(state)  # CheckpointError: a UserError, one line
        if cp is None:
            return
        if cp.scenario != self.sc_hash:
            raise checkpoint.CheckpointError(f"{state}: checkpoint of another scenario; remove it")
        if cp.run != self.run:
            lifecycle.say(NAME, f"{state}: checkpoint of run {cp.run!r}, not {self.run!r}: ignored")
            return
        try:
            checkpoint.validate(cp, uavs)
        except checkpoint.CheckpointError as exc:
            raise checkpoint.CheckpointError(
                f"{state}: not a checkpoint this scenario's planner can have: {exc}"
            ) from None
        core = self.core
        checkpoint.restore(core, cp)
        self.restored_at = cp.stamp
        # every planned UAV counts as heard at the checkpoint: one whose onboard died
        # while the planner was down (no token left to lose) falls silent (planner.core)
        # once its onboard's poses stay away
        core.heard_all(cp.stamp)
        lifecycle.say(
            NAME,
            f"restored {state} (t={cp.stamp:.2f} s): weights {cp.weights}, "
            f"excluded {cp.excluded}, {len(cp.plans)} plans, {len(cp.conflicts)} conflicts",
        )

    def _writable(self, state: Path) -> None:
        """Save the state at start: a --state that cannot be written (a missing or read-only
        folder, a full disk) is one line now, before the planner joins the run."""
        cp = checkpoint.snapshot(self.core, self.restored_at, self.sc_hash, self.run)
        try:
            checkpoint.save(state, cp)
        except OSError as exc:
            why = exc.strerror or exc
            raise UserError(f"--state {state}: cannot write the checkpoint: {why}") from None

    def commit(self, at: float) -> str | None:
        """Checkpoint the core if it changed (before what follows from it goes out); None
        when it is on disk, else why not. A save that fails (a full disk) is one line, said
        once until a save succeeds again: the patrol goes on (what the core decided is
        published all the same), and the operator's changes are refused meanwhile
        (operator_node.answer)."""
        if self.state is None:
            return None
        now_fp = checkpoint.fingerprint(self.core)
        if now_fp == self.saved:
            return None
        cp = checkpoint.snapshot(self.core, at, self.sc_hash, self.run)
        try:
            checkpoint.save(self.state, cp)
        except OSError as exc:
            why = f"{self.state}: {exc.strerror or exc}"
            if self.unsaved is None:
                lifecycle.say(
                    NAME,
                    f"cannot save the checkpoint {why} at t={at:.2f} s: the patrol goes on, "
                    "not durable; the operator's changes are refused until a save succeeds",
                )
            self.unsaved = why
            return why
        if self.unsaved is not None:
            lifecycle.say(NAME, f"saved the checkpoint {self.state} again at t={at:.2f} s")
            self.unsaved = None
        self.saved = now_fp
        return None

    def declare(self, session: Any) -> None:
        """The subscribers, publishers and operator port on `session`."""
        import zenoh

        n = len(self.ids)
        # a FIFO, not a ring of one: every tick goes through the clock check (a forged tick
        # cannot hide a real one); the planner steps once, at the newest accepted tick. The
        # operator port's queries wake the same queue (None), so a planner with no clock
        # still answers (next_tick)
        wake = self.wake

        def on_tick(s: Any) -> None:  # Zenoh's thread: hand over, never block
            try:
                wake.put_nowait(s)
            except queue.Full:
                self.ticks_dropped += 1

        self.ticks = session.declare_subscriber(wire.CLOCK_KEY, on_tick)
        self.pose_sub = session.declare_subscriber(
            wire.ALL_POSES, zenoh.handlers.RingChannel(8 * n)
        )
        # silent UAVs (planner.core): their own telemetry, and statuses saying they landed
        self.telemetry = session.declare_subscriber(
            wire.ALL_STATES, zenoh.handlers.RingChannel(8 * n)
        )
        # a ring: a flood on a status key must not block Zenoh's thread (a full FIFO does)
        self.status_sub = session.declare_subscriber(
            wire.ALL_STATUS, zenoh.handlers.RingChannel(64 * n)
        )
        self.alive = session.liveliness().declare_subscriber(
            wire.alive_key("onboard", "*"), zenoh.handlers.FifoChannel(1024), history=True
        )
        self.pubs: dict[str, Any] = {
            key: session.declare_publisher(key, **zenoh_config.record_qos())
            for key in (wire.ASSIGNMENT_KEY, wire.CONFLICT_KEY, wire.REMOVED_KEY)
        }
        for u in self.ids:
            self.pubs[wire.target_key(u)] = session.declare_publisher(
                wire.target_key(u), **zenoh_config.stream_qos()
            )
        self.port = operator_node.declare(session, self._woken)  # operator requests
        self.port.commit = self.commit
        self.port.stamp = self.clock.now

    def join(self, session: Any, wait: list[str], timeout: float) -> None:
        """Wait for the `wait` tokens and, for a recorder, a subscriber of the events
        (module docstring); NotReady after `timeout` [s] wall."""
        if wait:
            lifecycle.say(NAME, f"waiting for {', '.join(wait)} before joining")
        events = self.pubs[wire.ASSIGNMENT_KEY]
        recorder = any(w.startswith("recorder/") for w in wait)
        lifecycle.wait_for_tokens(
            session,
            wait,
            timeout,
            (lambda: bool(events.matching_status.matching)) if recorder else None,
            "a subscriber of the planner's events",
        )

    def publish(self, msgs: list[Any]) -> None:
        for m in msgs:
            self.pubs[wire.planner_key(m)].put(wire.encode(m))

    def _woken(self) -> None:
        """An operator query arrived (Zenoh's thread): wake the main loop."""
        with contextlib.suppress(queue.Full):  # full: ticks are waiting, the loop wakes anyway
            self.wake.put_nowait(None)

    def next_tick(self) -> float | None:
        """The stamp [s] of the newest accepted clock tick (blocks for one); None if none of
        the ticks waiting was accepted, or once operator queries waited ``IDLE_ANSWER`` [s] of
        wall time for a tick: they are answered then, at the last tick's time."""
        while True:
            waited = self.port.waited()
            timeout = None if waited is None else max(0.0, IDLE_ANSWER - waited)
            try:
                item = self.wake.get(timeout=timeout)
            except queue.Empty:
                self._operator(self.now)
                return None
            ticks, tick = 0, None
            while True:
                if item is not None:
                    ticks += 1
                    tick = self.inbox.decode(item) or tick
                try:
                    item = self.wake.get_nowait()
                except queue.Empty:
                    break
            if ticks:
                return tick.stamp if isinstance(tick, wire.Clock) else None

    def step(self, now: float) -> None:
        """One planner period at the clock's stamp `now` [s]."""
        self.now = now
        core = self.core
        after = WALL_JITTER * self.clock.speedup  # [s] sim (planner.core)
        core.set_silent_after(after)
        self._joins_and_leaves(now)
        self._landings(now)
        self._read_poses(now)
        self._operator(now)
        out = core.step(now, self.poses)
        self.commit(now)
        self.publish(out)
        self.steps += 1

    def _joins_and_leaves(self, now: float) -> None:
        """An onboard's token appearing adds its UAV; its going silences it (paper: removes)."""
        core = self.core
        for _role, uav, is_alive in liveliness_events(self.alive):
            if uav not in self.inbox.known:
                self.inbox.reject(wire.alive_key("onboard", uav), "unknown UAV token")
            elif is_alive and uav not in self.live:
                self.live.add(uav)
                core.add_uav(uav)
                lifecycle.say(NAME, f"{uav} joined at t={now:.2f} s")
            elif not is_alive and uav in self.live:
                self.live.discard(uav)
                out = core.silence(uav, now)  # paper mode: removed
                self.commit(now)
                self.publish(out)
                if core.knows(uav):
                    lifecycle.say(NAME, f"{uav} left at t={now:.2f} s: silent, sector kept")
                else:
                    self.poses.pop(uav, None)
                    lifecycle.say(NAME, f"{uav} left at t={now:.2f} s")

    def _landings(self, now: float) -> None:
        """A status saying a planned UAV landed frees its sector."""
        core = self.core
        for s in drain(self.status_sub):
            st = self.inbox.decode(s)
            if not isinstance(st, wire.Status):
                continue
            if not st.landed:
                self.on_ground.discard(st.uav)  # flies (again): its poses bring it back
                continue
            self.on_ground.add(st.uav)
            if core.knows(st.uav):
                self.poses.pop(st.uav, None)
                self.publish(core.landed(st.uav, now))
                self.commit(now)
                lifecycle.say(NAME, f"{st.uav} landed at t={now:.2f} s: sector free")

    def _read_poses(self, now: float) -> None:
        """The freshest pose of every planned UAV from both sources; an onboard's own pose also
        says it is heard (ends a silence), and brings back a UAV that took off again or was
        removed if its token is there (a pose sent after the removal)."""
        core, poses = self.core, self.poses
        for sub, onboard in ((self.pose_sub, True), (self.telemetry, False)):
            for s in drain(sub):
                msg = self.inbox.decode(s)
                if not isinstance(msg, Pose):
                    continue
                u = msg.uav
                if not core.knows(u):
                    back = onboard and u in self.live and u not in self.on_ground
                    if not (back and msg.stamp > self.gone.get(u, -1.0)):
                        continue
                    core.add_uav(u)
                    self.gone.pop(u, None)
                    lifecycle.say(NAME, f"{u} heard again at t={now:.2f} s")
                # `now`, the tick these poses are read at, as their arrival: a pose that came
                # during the period counts up to one period late (a silence a period later)
                if onboard and core.heard(u, msg.stamp, now):
                    lifecycle.say(NAME, f"{u} heard again at t={now:.2f} s: patrols on")
                last = poses.get(u)
                if last is None or msg.stamp >= last.stamp:
                    poses[u] = msg

    def _operator(self, now: float) -> None:
        """The operator's requests (planner/operator_node.py), before the step."""
        ops = self.port.drain(self.core, now)
        for m in ops:
            if isinstance(m, wire.Removed):
                self.gone[m.uav] = now
                self.poses.pop(m.uav, None)
                lifecycle.say(NAME, f"{m.uav} removed by {m.operator} at t={now:.2f} s")
        self.publish(ops)

    def summary(self) -> None:
        """The line said when the planner stops, and where its rejections came from."""
        lifecycle.say(
            NAME,
            f"stopped at t={self.now:.2f} s after {self.steps} steps; "
            f"{self.core.conflicts_started} conflicts; dropped {self.inbox.dropped} bad messages",
        )
        edge.say_drops(NAME, self.inbox)
        port = getattr(self, "port", None)  # absent if the session never opened
        refused = port.refused if port is not None else 0
        if self.ticks_dropped or refused:
            lifecycle.say(
                NAME,
                f"also dropped: {self.ticks_dropped} clock ticks (queue full), "
                f"{refused} operator requests (busy)",
            )
