"""The recorder process: everything on ``patrol/**`` and every liveliness change, into MCAP.

``python -m recorder --scenario S --log PATH`` writes the log contract of
patrol.log.writer (channel = key, JSON messages, jsonschema schemas, the
resolved scenario as metadata); log_time is the message's sim-time stamp.
Liveliness changes go on their own key (``patrol/alive/{role}/{name}``) as
``Liveliness`` messages stamped with the latest sim time of the clock.

Intake (recorder.intake): Zenoh's callback puts each sample into a bounded
queue of its key and returns; a flood on one key fills that queue only, and
what does not fit is dropped and counted per key and per publisher. The main
loop takes from the queues in turn, the clock first, decodes and writes.

Time: every stamp is checked against the sim clock (patrol.runtime.clock) as it was
when the message arrived (the callback takes the time, the intake queues it with it);
a message stamped too far from it, or a clock tick that is not the run's
clock, is rejected and counted, never written: the log's end and the
Foxglove scene stay where the clock is. A sector index must be one of the
current sector list (the scenario's, or the operator's latest region).

What the recorder promises (docs/reliability.md):

- It never stops recording a live run. Frozen or starved (SIGSTOP, a suspended
  machine, a lost link, past Zenoh's lease), it hears the run again when it runs again
  (Zenoh reconnects; the clock follower takes the backlog and then the present clock);
  it says how long it was stalled, and the span of the run it did not hear, from the
  last tick before to the first after (recorder.gaps), and keeps recording.
- A restart with the same ``--log`` never truncates the log: it writes the next free
  part beside it (patrol.log.rotate).
- A log that cannot be written (a full disk) is one line: the file is closed as a valid
  log of what it holds, the flight goes on, what arrives meanwhile is counted, and a new
  part is tried every ``RETRY`` seconds; the span not written is said and kept.
- Every message it does not write, for any reason, is counted by reason and by key
  and said at exit (recorder.drops); the spans it missed are said at exit and written
  into the log (``patrol.missing`` metadata, which ``patrol report`` prints).

Durability: the open chunk is flushed to the file at least once per second of wall
time and once per second of sim time (at any speed-up, SIGKILL loses at most about the
last second of sim time); SIGTERM or SIGINT drains what is queued and what is still in
flight (it listens on until the bus is quiet for ``QUIET``, at most ``LINGER``) and
finalises the file (summary, index). ``--rotate-size MB`` / ``--rotate-time S`` split
the log into self-contained parts (patrol.log.rotate). Payloads that fail to decode are
dropped and counted, not recorded.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import msgspec

from patrol import wire
from patrol.errors import UserError
from patrol.log import rotate
from patrol.log.rotate import RotatingLog
from patrol.log.writer import MISSING_METADATA
from patrol.runtime import cli_args, edge, lifecycle, runs, zenoh_config
from patrol.runtime.lifecycle import Shell
from patrol.wire import scenario as scen
from patrol.wire.operator import OperatorEvent
from recorder.drops import Drops
from recorder.gaps import Gaps, Span
from recorder.intake import Intake

NAME = "recorder"
FLUSH_PERIOD = 1.0  # [s] wall, and [s] sim
POLL = 0.005  # [s] wall sleep when every queue is empty
STALL = 2.0  # [s] wall between two rounds of the main loop that is a stall, said
LINGER = 1.0  # [s] wall a stopping recorder listens on for messages in flight, at most
QUIET = 0.1  # [s] wall of nothing heard that ends that sooner
RETRY = 5.0  # [s] wall between two attempts at a new part after a write failed
REJECTED = "rejected (decode, clock or sector check)"
UNWRITTEN = "not written: the log could not be written"


def build_parser() -> argparse.ArgumentParser:
    p = cli_args.parser("python -m recorder", __doc__)
    cli_args.scenario_args(p)
    cli_args.run_args(p)
    p.add_argument("--duration", type=float, help="as given to the sim (kept in the metadata)")
    p.add_argument("--log", required=True, help="MCAP file to write (never overwritten)")
    p.add_argument(
        "--rotate-size", type=float, metavar="MB", help="start a new part after this many MB"
    )
    p.add_argument(
        "--rotate-time", type=float, metavar="S", help="start a new part every S s of sim time"
    )
    zenoh_config.add_args(p)
    return p


def _limits(args: argparse.Namespace) -> tuple[int | None, float | None]:
    """(part size [bytes], part span [s sim]) of --rotate-size / --rotate-time; UserError
    for a value that is not a finite number > 0."""
    size, span = args.rotate_size, args.rotate_time
    for flag, v in (("--rotate-size", size), ("--rotate-time", span)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise UserError(f"{flag} {v} is not a finite number > 0")
    return (None if size is None else int(size * 1e6)), span


def main(argv: list[str] | None = None) -> int:
    return lifecycle.run(NAME, serve, argv)


def serve(shell: Shell, argv: list[str] | None) -> None:
    """Set up, open the log, record until stopped; the log is finalised in any case."""
    args = build_parser().parse_args(argv)
    # a recorder started by hand joins the run on this machine (patrol.runtime.runs): its
    # hub, and its scenario when none is given (a replay's is the log's)
    bus, run = runs.join(zenoh_config.from_args(args), args.run, named=False)
    sc = cli_args.scenario_from_args(args, run.scenario_json if run else "")
    limits = _limits(args)
    shell.stop_on_signals()
    recorder = Recorder(sc, args.log, limits, args.run)
    shell.on_close(recorder.close)  # an empty, valid log if the session never opens
    cfg = zenoh_config.config(bus, identity="recorder")
    session = shell.open_session(cfg)
    recorder.opened = True
    recorder.declare(session)
    token = session.liveliness().declare_token(wire.alive_key("recorder", "recorder"))
    shell.on_close(token.undeclare)
    recorder.record()


def known_keys(sc: scen.Scenario) -> list[str]:
    """Every key the scenario's run publishes on (the intake's queues from the start)."""
    keys = [wire.CLOCK_KEY, wire.ASSIGNMENT_KEY, wire.CONFLICT_KEY, wire.REMOVED_KEY]
    keys.append(wire.OPERATOR_LOG_KEY)
    for u in sc.vehicle_ids():
        keys += [wire.pose_key(u), wire.status_key(u), wire.target_key(u)]
        keys += [wire.state_key(u), wire.command_key(u)]
    return keys


class Recorder:
    """The bus into the log (module docstring): intake, checks, writer."""

    def __init__(
        self, sc: scen.Scenario, path: str, limits: tuple[int | None, float | None], run: str
    ) -> None:
        self.path = path
        self.clock = edge.follower(NAME, sc, run)
        self.inbox = edge.Inbox(NAME, sc.vehicle_ids(), self.clock, sectors=len(sc.sectors()))
        self.drops = Drops()
        self.intake = Intake(known_keys(sc), drops=self.drops)
        self.gaps = Gaps(period=1.0 / sc.control_rate)
        rotate.check_writable(Path(path))  # UserError: a directory, a folder not writable
        try:
            self.log = RotatingLog(path, scen.to_json(sc), *limits, run=run)
        except OSError as exc:  # a directory that cannot be made, a file that cannot be written
            raise UserError(f"--log {path}: {exc.strerror or exc}") from None
        if self.log.restarted and not self.log.rotating:
            lifecycle.say(
                NAME,
                f"{path} exists (a log is never overwritten): writing {self.log.current}",
            )
        self.writing = True  # False after a write failed, until a new part opens
        self.unwritten: tuple[float, int] | None = None  # (since [s] sim, messages)
        self.retry_at = 0.0  # [s] wall
        self.round = time.monotonic()  # [s] wall: the main loop's last round
        self.opened = False  # the session opened: a summary line at the close

    def declare(self, session: Any) -> None:
        import zenoh

        put = zenoh.SampleKind.PUT
        monotonic = time.monotonic  # the clock check's wall (patrol.runtime.clock)
        intake = self.intake

        def on_sample(s: Any) -> None:  # Zenoh's thread: hand over, never block
            if s.kind == put:
                # with its arrival time: its stamp is checked against the clock as it was then
                intake.offer(str(s.key_expr), s.payload.to_bytes(), wall=monotonic())

        self.data = session.declare_subscriber(wire.ALL_KEYS, on_sample)
        self.alive = session.liveliness().declare_subscriber(
            wire.ALL_ALIVE, zenoh.handlers.FifoChannel(1024), history=True
        )

    def record(self) -> None:
        """Write what arrives, flushing at least once per second of wall and of sim time,
        until stopped; then what is still queued and in flight. A stop signal sets a flag
        the loop reads (lifecycle.stop_flag): it never lands in the middle of a write."""
        stop = lifecycle.stop_flag()
        flushed, flushed_t = time.monotonic(), 0.0
        last = self.round = flushed
        while not stop.is_set():
            if self.take() == 0:
                time.sleep(POLL)
            now = time.monotonic()
            if now - last >= STALL:
                lifecycle.say(
                    NAME,
                    f"stalled for {now - last:.1f} s of wall time (frozen, suspended or "
                    "starved): recording on; what the run sent meanwhile is said below",
                )
            last = self.round = now
            if not self.writing and now >= self.retry_at:
                self._reopen(now)
            latest = self.clock.latest
            due = now - flushed >= FLUSH_PERIOD or latest - flushed_t >= FLUSH_PERIOD
            if due and self.writing:
                self._guard(self.log.flush, wire.CLOCK_KEY)
                flushed, flushed_t = now, latest
        lifecycle.quiet_stop()
        stalled = time.monotonic() - self.round
        self._linger()
        self.data.undeclare()
        while self.take():
            pass
        if stalled >= STALL:  # stopped while frozen: the run went on without it
            self._stopped_stalled(stalled)

    def _stopped_stalled(self, stalled: float) -> None:
        """Stopped while frozen for `stalled` [s] of wall: what came after it is missing."""
        t = self.clock.latest
        why = f"the recorder was stalled for {stalled:.1f} s of wall time until it was stopped"
        self.gaps.spans.append(Span(t, None, why))
        lifecycle.say(NAME, f"{why}: what the run sent after t={t:.2f} s meanwhile is missing")

    def _linger(self) -> None:
        """After a stop: take what is still in flight, until the bus is quiet for QUIET
        [s] or LINGER [s] have passed (both wall)."""
        start = quiet = time.monotonic()
        while True:
            now = time.monotonic()
            if self.take():
                quiet = now
            elif now - quiet >= QUIET or now - start >= LINGER:
                return
            else:
                time.sleep(POLL)

    def take(self) -> int:
        """Decode, check and write every queued sample and liveliness change; how many."""
        inbox = self.inbox
        n = 0
        for key, payload, wall in self.intake.take():
            n += 1
            before = inbox.dropped
            msg = inbox.decode_payload(key, payload, wall)
            if msg is None:
                if inbox.dropped > before:
                    self.drops.add(REJECTED, key)
                continue
            if isinstance(msg, wire.Clock):
                self._heard(self.gaps.on_tick(msg.stamp))
            elif isinstance(msg, OperatorEvent) and msg.reply.accepted and msg.reply.state:
                inbox.sectors = len(msg.reply.state.sectors)  # the operator's region
            self._write(key, msg)
        for role, name, is_alive in lifecycle.liveliness_events(self.alive):
            n += 1
            key = wire.alive_key(role, name)
            ev = wire.Liveliness(
                stamp=self.clock.latest, key=key, role=role, name=name, alive=is_alive
            )
            self._write(key, ev)
        return n

    def _heard(self, span: Span | None) -> None:
        if span is not None and span.end is not None:
            lifecycle.say(NAME, f"missed {span.end - span.start:.2f} s of the run: {span.text()}")

    def _write(self, key: str, msg: msgspec.Struct) -> None:
        if not self.writing:
            self.drops.add(UNWRITTEN, key)
            if self.unwritten is not None:
                self.unwritten = (self.unwritten[0], self.unwritten[1] + 1)
            return
        self._guard(lambda: self.log.write(key, msg), key)

    def _guard(self, write: Any, key: str) -> None:
        """Run `write`; a write that fails (a full disk) ends the part (module docstring)."""
        try:
            write()
        except OSError as exc:
            self._failed(exc, key)

    def _failed(self, exc: OSError, key: str) -> None:
        part = self.log.current
        ended = self.log.abandon()
        t = self.clock.latest
        self.writing = False
        self.unwritten = (t, 1)
        self.drops.add(UNWRITTEN, key)
        self.retry_at = time.monotonic() + RETRY
        how = "a valid log of what it holds" if ended else "at its last whole chunk"
        lifecycle.say(
            NAME,
            f"cannot write {part}: {exc.strerror or exc}: stopped writing at t={t:.2f} s; "
            f"{part} is closed, {how}; the flight goes on; trying a new part every {RETRY:g} s",
        )

    def _reopen(self, now: float) -> None:
        """A new part after a write failed, if one can be made now."""
        try:
            part = self.log.reopen()
        except OSError:
            self.retry_at = now + RETRY
            return
        since, lost = self.unwritten or (self.clock.latest, 0)
        span = self.gaps.unwritten(since, self.clock.latest, lost)
        self.writing, self.unwritten = True, None
        lifecycle.say(NAME, f"writing again, in {part}; {span.text()}")

    def close(self) -> None:
        """Finalise the log (summary, index); once the session had opened, say what it holds."""
        if self.unwritten is not None:  # not written to the end
            self.gaps.unwritten(self.unwritten[0], None, self.unwritten[1])
        if self.gaps.spans and self.writing:
            entries = json.dumps([s.entry() for s in self.gaps.spans])
            self._guard(lambda: self.log.metadata(MISSING_METADATA, {"json": entries}), "")
        if self.writing:
            self._guard(self.log.close, "")
        if self.opened:
            self._summary()

    def _summary(self) -> None:
        log = self.log
        several = log.rotating or len(log.parts) > 1
        where = f"{self.path} in {len(log.parts)} parts" if several else str(log.current)
        lifecycle.say(
            NAME,
            f"stopped at t={self.clock.latest:.2f} s; wrote {log.count} messages to {where}; "
            f"dropped {self._bad()} bad messages",
        )
        for line in self.drops.lines():
            lifecycle.say(NAME, line)
        if self.intake.summary():
            lifecycle.say(NAME, self.intake.summary())
        if self.gaps.spans:
            n, missed = len(self.gaps.spans), self.gaps.missed()
            spans = "; ".join(s.text() for s in self.gaps.spans)
            lifecycle.say(
                NAME, f"missed {n} spans of the run ({missed:.2f} s of sim time): {spans}"
            )

    def _bad(self) -> int:
        """Messages that were not the run's: rejected at the edge, or of no message type."""
        return self.drops.total(REJECTED) + self.drops.total("no message type")


if __name__ == "__main__":
    sys.exit(main())
