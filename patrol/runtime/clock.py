"""Following the sim clock, and checking every stamp against it.

Every process but the sim follows the sim clock (``patrol/sim/clock``); the
sim is its own clock. ``ClockFollower`` keeps the clock's timeline and answers two
questions:

- ``on_tick(tick)``: is this tick the clock we follow? A tick is accepted when it is of
  our run (``Clock.run``; the first run heard is locked in when the process was given
  none), has the timeline's speed-up, is at most ``tolerance`` behind the newest accepted
  tick, and is not ahead of the timeline's *reference* by more than its *credit*.
- ``check(stamp)``: is a message's stamp within ``tolerance`` of the clock as it was when
  the message arrived? Before the first tick there is no reference and every stamp
  passes (the cores take care of a jump: their timers are re-based when time goes back).

``tolerance`` is the scenario's ``max_skew`` [s of sim time] plus ``WALL_JITTER`` [s of
wall time] at the speed-up: scheduling delays on a loaded machine are wall time, and at
1000x real time 10 ms of wall is 10 s of sim.

The reference and the credit (bounded jumps)
--------------------------------------------
The reference says where sim time is now: ``offset + wall x speedup``. A sim never runs
faster than its speed-up (it re-bases its schedule when late, sim/node.py), so a real tick
is never ahead of the reference but for the jitter of its delivery. A tick ahead of it
raises the reference by as much and spends that much *credit*; a tick behind it (late, or
a sim that fell behind) lowers the reference by at most the sim time it advanced and
earns that back, up to ``JUMP_SHARE`` x ``tolerance`` (and comes back no further than
that: a reader starved for a while, whose ticks were late because it was, would otherwise
lag the present clock by more than its credit and refuse it). So a ratchet of forged ticks, each
just inside the tolerance, moves time by the credit once, and then only as fast as the
real clock: never more than half a tolerance ahead of it (real stamps still pass). A tick
that is not newer than the newest changes nothing, and a late tick does not drag the
reference back by more than it advanced: after a stall (a frozen or starved receiver, a
lost link) the backlog of old ticks that arrives at once does not hide the present clock
that follows it.

``check`` judges a message against the timeline as it was when the message arrived: the
follower keeps the recent accepted ticks with their arrival times (``HISTORY``).

A restarted sim starts its clock again at 0, which is far behind the last tick: those
ticks are rejected, counted and watched as a *candidate* timeline. ``RESYNC_TICKS``
consecutive ticks that agree with each other (and none of the old timeline in between),
spread over at least half the wall time that many periods of the old clock take, make the
candidate the clock: the process says once that the clock went back (or jumped) and
follows it. A single forged tick cannot do that, nor a burst of forged ticks between two
real ones; a forged first tick is outvoted the same way by the real clock.

``wall`` is injected (``time.monotonic`` by default) so the tests drive it. A receiver
that queues messages before it checks them (the recorder) passes each message's arrival
time as ``wall`` to ``on_tick`` and ``check``.
"""

from __future__ import annotations

import bisect
import statistics
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from patrol.wire import Clock

WALL_JITTER = 0.5  # [s] of wall time a process may be late reading a message
RESYNC_TICKS = 10  # consecutive agreeing ticks of a new timeline that make it the clock
JUMP_SHARE = 0.5  # the credit: this share of the tolerance [s of sim time]
HISTORY = 4096  # accepted ticks kept for the arrival-time check of queued messages


@dataclass(slots=True)
class _Timeline:
    stamp: float  # [s] sim time of the newest accepted tick
    wall: float  # [s] wall time it arrived
    speedup: float
    offset: float  # [s] the reference: sim time is offset + wall x speedup
    credit: float  # [s] of sim time the clock may still jump ahead of the reference
    ticks: int = 1
    first_wall: float = 0.0  # [s] wall time of the first tick
    advances: deque[float] = field(default_factory=lambda: deque(maxlen=16))  # [s] sim
    walls: list[float] = field(default_factory=list)  # arrival [s] of the ticks kept
    states: list[tuple[float, float]] = field(default_factory=list)  # (stamp, offset) [s]

    @classmethod
    def start(cls, tick: Clock, wall: float, credit: float) -> _Timeline:
        t = cls(tick.stamp, wall, tick.speedup, tick.stamp - wall * tick.speedup, credit)
        t.first_wall = wall
        t._keep()
        return t

    def reference(self, wall: float) -> float:
        """[s] where sim time is at `wall` [s], as the timeline has it."""
        return self.offset + wall * self.speedup

    def refuses(self, tick: Clock, wall: float, tol: float) -> str | None:
        """Why `tick` arriving at `wall` is not of this timeline (None: it is)."""
        if tick.speedup != self.speedup:
            return f"clock speed-up {tick.speedup:g} is not the clock's {self.speedup:g}"
        if tick.stamp < self.stamp - tol:
            behind = self.stamp - tick.stamp
            return f"clock stamp {tick.stamp:.6g} s is {behind:.6g} s behind the clock"
        ahead = tick.stamp - self.reference(wall)
        if tick.stamp > self.stamp and ahead > self.credit:
            return (
                f"clock stamp {tick.stamp:.6g} s is {ahead:.6g} s ahead of the clock "
                f"(more than the {self.credit:.3g} s it may jump)"
            )
        return None

    def advance(self, tick: Clock, wall: float, cap: float) -> None:
        """Take an accepted `tick` (module docstring: the reference and the credit)."""
        if tick.stamp <= self.stamp:
            return  # not newer: nothing to learn from it
        rise = tick.stamp - self.reference(wall)
        moved = tick.stamp - self.stamp
        if rise > 0.0:
            self.credit -= rise
            self.offset += rise
        else:  # late: the reference comes back by at most the sim time the clock moved,
            # and by no more credit than it can earn: a reader that was starved (its ticks
            # late because it was) must not lag the present clock by more than its credit
            elapsed = max(0.0, wall - self.wall) * self.speedup  # [s] sim, since the newest
            back = min(-rise, moved, elapsed, cap - self.credit)
            self.offset -= back
            self.credit = min(cap, self.credit + back)
        self.advances.append(moved)
        self.stamp, self.wall = tick.stamp, max(self.wall, wall)
        self.ticks += 1
        self._keep()

    def _keep(self) -> None:
        self.walls.append(self.wall)
        self.states.append((self.stamp, self.offset))
        if len(self.walls) > 2 * HISTORY:
            del self.walls[:HISTORY], self.states[:HISTORY]

    def at(self, wall: float) -> tuple[float, float]:
        """(newest stamp, reference) [s] as they were at `wall` [s]."""
        if wall >= self.wall:
            return self.stamp, self.reference(wall)
        i = bisect.bisect_right(self.walls, wall) - 1
        if i < 0:  # before the ticks kept: the oldest, taken back to `wall`
            stamp, offset = self.states[0]
            back = (self.walls[0] - wall) * self.speedup
            return stamp - back, offset + wall * self.speedup
        stamp, offset = self.states[i]
        return stamp, offset + wall * self.speedup

    def period(self) -> float:
        """[s] the typical sim time between two ticks (0 before two were heard)."""
        return statistics.median(self.advances) if self.advances else 0.0


class ClockFollower:
    """The sim clock as one process sees it (module docstring)."""

    def __init__(
        self,
        max_skew: float,
        run: str | None = None,
        wall: Callable[[], float] = time.monotonic,
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.max_skew = max_skew
        self.run = run or None  # None: lock in the first run heard
        self._wall = wall
        self._say = say
        self._t: _Timeline | None = None
        self._candidate: _Timeline | None = None
        self.resyncs = 0
        self.foreign = 0  # ticks of another run

    @property
    def latest(self) -> float:
        """The newest accepted tick's stamp [s] (0 before the first)."""
        return self._t.stamp if self._t is not None else 0.0

    @property
    def speedup(self) -> float:
        return self._t.speedup if self._t is not None else 1.0

    @property
    def started(self) -> bool:
        return self._t is not None

    def tolerance(self, speedup: float | None = None) -> float:
        """[s] of sim time a stamp may be off the clock."""
        return self.max_skew + WALL_JITTER * (self.speedup if speedup is None else speedup)

    def now(self, wall: float | None = None) -> float:
        """[s] where sim time is at `wall` (default now), never before the newest tick; 0
        before the first tick."""
        t = self._t
        if t is None:
            return 0.0
        w = self._wall() if wall is None else wall
        return max(t.stamp, min(t.reference(w), t.stamp + self.tolerance(t.speedup)))

    def on_tick(self, tick: Clock, wall: float | None = None) -> str | None:
        """None if `tick` is the clock (it moves the timeline), else why it is rejected;
        `wall` [s]: when it arrived (default now)."""
        if self.run is None and tick.run:
            self.run = tick.run
        if tick.run != (self.run or ""):
            self.foreign += 1
            if self.foreign == 1 and self._say is not None:
                self._say(f"refusing a foreign clock: run {tick.run!r}, this run is {self.run!r}")
            return f"foreign clock of run {tick.run!r} (this run is {self.run!r})"
        w = self._wall() if wall is None else wall
        t = self._t
        if t is None:
            self._t = _Timeline.start(tick, w, self._cap(tick.speedup))
            return None
        why = t.refuses(tick, w, self.tolerance(t.speedup))
        if why is None:
            t.advance(tick, w, self._cap(t.speedup))
            self._candidate = None
            return None
        return self._watch(tick, w, t, why)

    def _cap(self, speedup: float) -> float:
        return JUMP_SHARE * self.tolerance(speedup)

    def _watch(self, tick: Clock, w: float, t: _Timeline, why: str) -> str | None:
        """A rejected tick: it starts or extends the candidate timeline, which becomes the
        clock once it has shown itself a clock (module docstring); why it was rejected."""
        c = self._candidate
        cap = self._cap(tick.speedup)
        if (
            c is not None
            and tick.stamp > c.stamp
            and c.refuses(tick, w, self.tolerance(c.speedup)) is None
        ):
            c.advance(tick, w, cap)
        else:
            c = self._candidate = _Timeline.start(tick, w, cap)
        spread = (RESYNC_TICKS - 1) * t.period() / t.speedup / 2.0  # [s] wall
        if c.ticks < RESYNC_TICKS or c.wall - c.first_wall < spread:
            return why
        self.resyncs += 1
        if self._say is not None:
            went = "went back" if c.stamp < t.stamp else "jumped"
            self._say(
                f"the sim clock {went} from t={t.stamp:.2f} s to t={c.stamp:.2f} s "
                f"(speed-up {c.speedup:g}; a restarted sim?): following it"
            )
        self._t, self._candidate = c, None
        return None

    def check(self, stamp: float, wall: float | None = None) -> str | None:
        """None if a message stamped `stamp` [s] is within the tolerance of the clock as it
        was when the message arrived, at `wall` [s] (default now; module docstring)."""
        t = self._t
        if t is None:
            return None
        tol = self.tolerance(t.speedup)
        newest, ref = t.at(self._wall() if wall is None else wall)
        if stamp < newest - tol:
            behind = newest - stamp
            return f"stamp {stamp:.6g} s is {behind:.6g} s behind the clock (t={newest:.2f} s)"
        hi = max(newest, ref)
        if stamp > hi + tol:
            return (
                f"stamp {stamp:.6g} s is {stamp - hi:.6g} s ahead of the clock (t={newest:.2f} s)"
            )
        return None


class OwnClock:
    """The sim's stamp check: its own time is the clock (no wall-time extrapolation needed).

    A clock tick of another run heard by the sim is another sim on the same bus: refused,
    counted, said once (through `say`), and nothing else; this run goes on.
    """

    def __init__(
        self, max_skew: float, speedup: float, run: str, say: Callable[[str], None] | None = None
    ) -> None:
        self.now = 0.0
        self.speedup = speedup
        self.run = run
        self.tol = max_skew + WALL_JITTER * speedup
        self.foreign = 0
        self._say = say

    def on_tick(self, tick: Clock, wall: float | None = None) -> str | None:
        if tick.run == self.run:
            return None  # our own tick (a session hears its own publications)
        self.foreign += 1
        if self.foreign == 1 and self._say is not None:
            self._say(
                f"refusing a foreign clock: run {tick.run!r} is on this bus too (this run is "
                f"{self.run!r}); its ticks are dropped and counted, this run goes on"
            )
        return f"foreign clock of run {tick.run!r} (this run is {self.run!r})"

    def check(self, stamp: float, wall: float | None = None) -> str | None:
        if abs(stamp - self.now) <= self.tol:
            return None
        side = "ahead of" if stamp > self.now else "behind"
        off = abs(stamp - self.now)
        return f"stamp {stamp:.6g} s is {off:.6g} s {side} the clock (t={self.now:.2f} s)"
