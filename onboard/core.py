"""The onboard core: one UAV's flight modes and guidance, as a pure step function.

Theory of operation
-------------------
Each control period the onboard process gives the core its own pose (from the
vehicle link) and the latest peer poses and planner target it has received.
The core picks a mode from the table below and returns the heading/speed
command for the vehicle and, when something changed (or once a second), a
status message.

    mode       entered when                                 flies
    ---------  -------------------------------------------  ---------------------------
    emergency  a known peer is within r_s (eq 18)            straight away (eqs 19-22);
                                                             default/emergency: the escape
                                                             search (onboard.escape)
    hold       no planner target for target_timeout, the     hovers in place (speed 0)
               planner says hold, or a peer pose is stale
    yield      the planner's target is a follower point      the planner's target point
    transit    otherwise                                     the planner's target (waypoint)

Velocity filter (default mode; onboard.orca): the transit, yield and hold commands
go through an ORCA filter against every fresh peer within its reach, extrapolated
to now from its stamp. It keeps ``orca_radius`` (0.8 m with the paper's radii:
between r_s and r_a) for ``orca_horizon`` seconds; it acts only when the command
would bring the UAV within that radius of a peer inside the horizon (at constant
velocities), so with two UAVs, whose deconfliction keeps r_a, it rarely does. When
it acts it replaces the command by the heading of the ORCA velocity and the speed
the unicycle can fly on its next heading (the mode stays what the table says;
``filtered`` counts these steps). It works with the planner dead: a hold then
still dodges a peer coming at it.

Emergency escape (default and ``emergency`` configurations): instead of the sum
of unit vectors away from the peers, the candidate (heading, speed) command that
maximises the predicted minimum separation from all known peers over
``escape_horizon`` seconds, with the turn-rate limit (onboard.escape); never less
than holding course predicts.

Reaction-time compensation (default; off in ``paper`` mode): eq 18 is tested
on the smallest separation over the next ``reaction_time`` seconds (plus the
age of the peer's pose), predicted from both UAVs' poses at constant
velocity. A command takes effect one control period after the pose it was
computed from, and a sampled separation can already be up to one period of
closing inside r_s when it is first seen; with 1 m/s closing at 10 Hz that is
0.2 m of the 0.2 m between r_s and the collision distance. Testing the
predicted separation starts the same escape those periods earlier.

Escape bias (default; 0 in ``paper`` mode): the escape heading of eqs 19-20
is turned 20 deg to the right. Straight away is perfectly symmetric: two UAVs
whose goals lie beyond each other escape, recover r_a, turn back and meet
again, over and over. Both turning right makes them circle past each other,
like aircraft that both give way to the right, while the separation still
opens at 2 V cos(20 deg) = 1.88 V.

Held (the deadlock rule; default mode): a UAV whose velocity filter has changed every
command for ``held_after`` seconds while it got no HELD_PROGRESS nearer its target is
held by its peers: the status reason says so, and where a half-plane binds its preferred
velocity is turned ``held_bias`` right instead of ``orca_bias``, a detour round the right
of what holds it, until it progresses or the filter lets it be. It reads only the UAV's
own steps (no planner, no message between UAVs) and makes no UAV wait: a held UAV flies
on, so two cannot hold each other by waiting for each other. It does not promise that
every UAV gets home: a target inside a ring of hovering peers is circled.

Priority is top to bottom. Emergency has hysteresis (Fig 5b): it starts at
separation <= r_s and holds until every known peer is back at >= r_a, and for
at least ``emergency_dwell`` seconds (0 in ``paper`` mode, the paper's plain
band), so the mode cannot chatter at the r_s boundary.

Step
----
``step`` is a pipeline of phases (as RVO2's Agent.cc: computeNeighbors,
computeNewVelocity, update), each a method:

1. ``_scan``: visit the peers (all, or with a team view only those within
   ``scan_radius``): each fresh, stale or silent; the present and the predicted
   smallest separation; the fresh and silent peers within the velocity filter's
   reach. Its result, a ``Scan``, is what the later phases read.
2. ``_emergency_rule``: eq 18 on the scan's separation, with the hysteresis band
   and the dwell; out of emergency ``_nominal_mode`` picks hold, yield or transit.
3. ``_escape_command`` (eqs 19-22, or the escape search) or ``_nominal_command``:
   heading, speed and the target point the status reports.
4. ``_filter``: the velocity filter on the nominal command.
5. ``_status``: a status when the mode, sector or target changed, or once a second.

Silent peers (default, ``emergency`` and ``none``: ``silent_cap`` > 0; the README's
"A vehicle is never forgotten"):
- a peer pose older than ``peer_timeout`` makes that peer *silent*: an obstacle
  hovering at its last known position, with an uncertainty radius
  ``min(peer_speed * age, silent_cap)`` [m] that grows with the age of its last pose
  (it may have flown on at up to the fastest vehicle's speed until its failsafe
  stopped it; ``silent_cap`` bounds that flight: patrol.geometry.SILENT_FLIGHT).
  Eq 18 is tested on the separation less that radius, the emergency holds until it is back
  at r_a, the escape search scores it (onboard.escape, ``radii``), and the velocity
  filter keeps ``orca_radius`` plus the radius from it, taking the whole avoiding
  change itself (a silent peer does not reciprocate). The UAV does not hold for
  it: it patrols on round it.
- it ends only on something positive: a pose of that peer again (``on_peer``), a
  status from it saying it has landed (``on_status``), or the operator's removal
  (``on_removed``, published by the planner). Its liveliness token going away
  (``on_peer_left``) ends nothing: a token also vanishes when the router crashes,
  the link drops or the onboard process dies, while the vehicle may still be
  flying close by.
- ``paper`` mode (``silent_cap`` = 0; the paper says nothing of lost poses) has
  a simpler rule: a stale peer is *unknown* and the UAV hovers (hold) until it
  is heard again; once its token went away it stays unknown for ``peer_forget``
  more seconds and is then forgotten. In emergency it keeps escaping from the
  last known position.
- no planner target for ``target_timeout`` means hold (hover in place): a
  miniature helicopter can hover, so hold is a zero-speed loiter.

Pure: time comes in as ``now`` [s]; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from onboard import escape, orca
from onboard.avoidance import (
    closest_separation,
    escape_heading,
    escape_target,
    trigger_separation,
)
from onboard.guard import peer_problem, target_problem
from onboard.neighbours import PeerTable, TeamView, table_of
from patrol.geometry import (
    NEAR,
    QUIET_MARGIN,
    SILENT_FLIGHT,
    Vec,
    beyond,
    first_within,
    next_heading,
    silent_radius,
    wrap,
)
from patrol.wire import Command, Mode, Pose, Status, Target
from patrol.wire.scenario import Scenario

# math's functions bound once, as patrol.geometry binds hypot (why: there)
_hypot: Final = math.hypot
_atan2: Final = math.atan2

STATUS_PERIOD: Final = 1.0  # [s] a status is re-sent at least this often
# [rad] default escape bias (module docstring): 20 deg to the right of straight away
ESCAPE_BIAS = math.radians(20.0)
# Velocity filter (default mode, onboard.orca): it keeps 0.8 m = (r_s + r_a) / 2 plus
# 0.05 m for latency and pose noise with the paper's radii, i.e. this fraction of
# r_s + r_a; between r_s (the emergency) and r_a (which the two-UAV deconfliction keeps,
# so with two UAVs the filter rarely acts).
ORCA_RADIUS_FRACTION = 0.8 / 1.5
ORCA_HORIZON = 2.0  # [s]
# [rad] side preference of the filter (onboard.orca): symmetric encounters of many UAVs
# circle one way, a roundabout, instead of meeting in the middle
ORCA_BIAS = math.radians(30.0)
ESCAPE_HORIZON = 1.5  # [s] emergency search look-ahead
# The deadlock rule (module docstring, Held): a UAV filtered for HELD_AFTER with no
# HELD_PROGRESS towards its target is held, and detours HELD_BIAS to the right
HELD_AFTER = 10.0  # [s]
HELD_PROGRESS: Final = 0.25  # [m]
HELD_BIAS = math.radians(90.0)
# a held UAV whose right detour leaves it less than this fraction of its speed tries the
# left one too (OnboardCore._detour)
HELD_STALL: Final = 0.02


@dataclass(frozen=True, slots=True)
class OnboardParams:
    r_a: float  # [m]
    r_s: float  # [m]
    speed: float  # V [m/s]
    peer_timeout: float = 0.5  # [s]
    target_timeout: float = 1.5  # [s]
    emergency_dwell: float = 0.5  # [s]
    emergency_enabled: bool = True  # False for the `none` configuration
    arrive_tolerance: float = 0.05  # [m] closer than this to the target: keep heading
    peer_forget: float = 5.0  # [s] paper rule: a peer whose token went away is forgotten after
    # [m] cap of a silent peer's uncertainty radius (module docstring); 0 = the paper's rule
    silent_cap: float = 0.0
    reaction_time: float = 0.0  # [s] eq 18 look-ahead (module docstring); 0 = the paper's test
    escape_bias: float = 0.0  # [rad] escape turned this much to the right; 0 = eqs 19-20
    control_period: float = 0.1  # [s] dt of the control loop
    turn_rate: float | None = None  # [rad/s] the vehicle's limit (eq 3); None = instantaneous
    # Velocity filter (onboard.orca; default mode): the separation it keeps [m]; 0 = off
    orca_radius: float = 0.0
    orca_horizon: float = 2.0  # [s] ORCA time horizon
    orca_bias: float = 0.0  # [rad] preferred velocity turned right when a constraint binds
    # the deadlock rule (module docstring, Held): filtered this long [s] with no PROGRESS
    # towards the target, a UAV is held and turns its preferred velocity held_bias [rad]
    # right instead of orca_bias; held_after = inf: off
    held_after: float = math.inf
    held_bias: float = 0.0
    escape_search: bool = False  # emergency heading by onboard.escape instead of eqs 19-20
    escape_horizon: float = 1.5  # [s] look-ahead of the escape search
    # input checks (onboard/guard.py)
    # [s] a stamp this far ahead of the UAV's own sim time is still accepted: a loaded onboard
    # reads peers some time after its own state (at speedup 10, 1 s of sim time is 100 ms)
    clock_skew: float = 1.0
    peer_speed: float = math.inf  # [m/s] fastest vehicle: a peer pose cannot jump farther
    jump_margin: float = 0.1  # [m] allowance for pose noise in that test


class Scan:
    """What the peer scan (step's first phase) found; the later phases read it.

    A plain class, not a dataclass: compiled by mypyc (patrol.runtime.native) its fields
    are native; the core keeps one, which each step's scan refills (_visit).
    """

    __slots__ = ("min_sep", "near", "order", "radii", "silent_near", "stale", "trigger")

    def __init__(
        self,
        order: list[str],
        stale: list[str],
        near: list[orca.Line],
        silent_near: list[orca.Line],
        radii: dict[str, float],
        min_sep: float,
        trigger: float,
    ) -> None:
        self.order = order  # every obstacle peer (known, not landed), in id order
        self.stale = stale  # peers visited whose pose is stale or from the future
        # the filter's fresh peers within its reach, at now: their records (x, y [m],
        # vx, vy [m/s]; the pool of OnboardCore._visit)
        self.near = near
        self.silent_near = silent_near  # its silent ones: x, y and the radius r [m]
        self.radii = radii  # [m] the uncertainty radius of every silent peer visited
        self.min_sep = min_sep  # [m] smallest present separation (a silent one's less its radius)
        self.trigger = trigger  # [m] eq 18's separation: min_sep, or less within the reaction time


class Own:
    """The UAV's own pose for one step, each field read once, with its velocity.

    A plain class: compiled by mypyc its fields are C doubles, while a Pose's (a msgspec
    Struct) are Python attribute lookups, and the phases of a step read them often. The
    core keeps one and refills it each step (``read``).
    """

    __slots__ = ("heading", "pose", "speed", "vx", "vy", "x", "y")

    def __init__(self) -> None:
        self.pose: Pose | None = None
        self.x = self.y = 0.0  # [m]
        self.heading = self.speed = 0.0  # [rad], [m/s]
        self.vx = self.vy = 0.0  # [m/s]

    def read(self, pose: Pose) -> Own:
        """This record, set to ``pose``."""
        self.pose = pose
        self.x, self.y = pose.x, pose.y
        self.heading, self.speed = pose.heading, pose.speed
        self.vx = self.speed * math.cos(self.heading)
        self.vy = self.speed * math.sin(self.heading)
        return self


def _visit_consts(
    p: OnboardParams, reach_sq: float
) -> tuple[float, float, float, float, float, float, float, float]:
    """The scan's constants (OnboardCore._visit), made once per core: the reaction time
    [s], the peer timeout [s], r_s and a rounding margin [m], the age [s] beyond which a
    peer is silent (inf: never, the paper's rule), the filter's reach squared [m^2] (-1:
    off) and its bounds NEAR inside and outside, and the factor 1 + NEAR."""
    near_up = 1.0 + NEAR
    silent_after = p.peer_timeout if p.silent_cap > 0.0 else math.inf
    return (
        p.reaction_time,
        p.peer_timeout,
        p.r_s + 1e-9,
        silent_after,
        reach_sq,
        reach_sq * (1.0 - NEAR),
        reach_sq * near_up,
        near_up,
    )


class OnboardCore:
    """State of one UAV's onboard logic; ``step`` is a deterministic function of the inputs."""

    def __init__(self, uav: str, params: OnboardParams) -> None:
        self.uav = uav
        self.p = params
        # peer -> its latest pose (``peers``); a team view (on_team) whose poses are newer
        # is held in _pending and written in only when something reads the dict, since the
        # scan reads the view's table instead
        self._peers: dict[str, Pose] = {}
        self._pending: TeamView | None = None
        # the ids of the last view on_team took while the peers were exactly its others:
        # a view of the same ids is then taken lazily (_pending); None: not so
        self._synced: tuple[str, ...] | None = None
        # the peers as flat columns for the scan (onboard.neighbours), written by on_peer;
        # dirty once the dict changed without it (a view), then rebuilt when next scanned
        self._table = PeerTable()
        self._table_dirty = False
        self._rows_for: list[str] | None = None  # the order _order_rows was made for
        self._order_rows: list[int] = []  # the table's row of each peer of that order
        # the obstacle peers' ids (not landed), sorted (the scan's order); None: redo
        self._order: list[str] | None = None
        self.departed: dict[str, float] = {}  # paper rule: peer -> sim time [s] its token went
        self.landed: set[str] = set()  # peers whose latest status says they landed: no obstacle
        # peer -> stamp [s] the operator removed it at: older poses do not bring it back
        self.removed: dict[str, float] = {}
        self.target: Target | None = None
        self.target_received = -math.inf  # [s] sim time the target arrived
        # the target's fields, read once when it arrives (compiled, a Struct's field read
        # is a generic lookup): its mode, point [m] as floats, sector and leader
        self._t_mode: Mode = "hold"
        self._t_xy: Vec = (0.0, 0.0)
        self._t_sector: int | None = None
        self._t_leader: str | None = None
        self.mode: Mode = "hold"
        self.reason = "no target yet"
        self.emergency_since = -math.inf
        self.last_status: Status | None = None
        self.last_status_time = -math.inf
        # the last status's mode, sector and target, kept as the target's fields are
        self._s_mode: Mode = "hold"
        self._s_sector: int | None = None
        self._s_target: Vec | None = None
        self.emergencies = 0  # number of emergency activations
        self.filtered = 0  # steps at which the velocity filter changed the command
        self.emergency_steps = 0  # steps flown in emergency
        self.rejected_targets = 0  # dropped by onboard/guard.py (stale or future stamp)
        self.rejected_peers = 0  # dropped by onboard/guard.py (future, out of order, jump)
        self.last_now = -math.inf  # [s] the latest time seen (a jump back re-bases timers)
        # peers last heard on a timeline that went back: their next pose is not compared
        # with the old one (onboard/guard.py's order and jump checks)
        self._old_timeline: set[str] = set()
        # the team view of on_team and this UAV's index in it, until the next step
        self._team: tuple[TeamView, int] | None = None
        # the scan's last scan_radius (speed_max, age) -> radius [m]
        self._scan_key: tuple[float, float] = (math.nan, math.nan)
        self._scan_r = math.inf
        # the deadlock rule (module docstring, Held): the start [s] of the present stretch
        # of filtered steps and the distance [m] to the target then; None: not filtered
        self._held_from: float | None = None
        self._held_dist = math.inf
        self.held = False  # held by its peers (the status reason says so)
        # the held reason's text _held_text, and what it was formatted from: the whole
        # seconds [s] held and the side of the detour
        self._held_key: tuple[int, str] = (-1, "")
        self._held_text = ""
        self._held_side = "right"  # the side of the held UAV's latest detour (_detour)
        # the velocity filter's records (orca.Line: a peer, then its half-plane), reused:
        # the scan fills the k-th with the k-th peer it finds within reach
        self._pool: list[orca.Line] = []
        # the step's own pose and scan, refilled each step (Own.read, _visit): no record
        # is made per step
        self._own = Own()
        self._scanned = Scan([], [], [], [], {}, math.inf, math.inf)
        # [m] the velocity filter's reach (the scan), and squared [m^2]; -1 = off
        r = params.orca_radius
        self._reach = r + params.orca_horizon * 2.0 * params.speed
        self._reach_sq = self._reach**2 if r > 0.0 else -1.0
        self._visit_consts = _visit_consts(params, self._reach_sq)

    # --- inputs -------------------------------------------------------------
    def on_peer(self, pose: Pose, now: float | None = None) -> str | None:
        """A peer's pose heard at sim time `now` [s]; the reason it was dropped, or None.

        The onboard process passes `now` and the pose is checked (onboard/guard.py); the
        in-process simulator passes none: its poses come from its own sim, not from a bus,
        and are not checked.
        """
        if pose.uav != self.uav:
            self._team = None
            peers = self.peers
            if now is not None:
                self._see(now)
                old = pose.uav in self._old_timeline
                last = None if old else peers.get(pose.uav)
                why = peer_problem(last, pose, now, self.p)
                if why is not None:
                    self.rejected_peers += 1
                    return why
                self._old_timeline.discard(pose.uav)
            if self.removed and pose.uav in self.removed:
                if pose.stamp <= self.removed[pose.uav]:
                    return None  # sent before the operator removed it
                del self.removed[pose.uav]  # a newer pose: it is there after all
            if pose.uav not in peers:
                self._order, self._synced = None, None  # re-sorted at the next step
            peers[pose.uav] = pose
            if not self._table_dirty:
                self._table.put(pose)
            self.departed.pop(pose.uav, None)  # heard again: it is back
        return None

    @property
    def peers(self) -> dict[str, Pose]:
        """Peer -> its latest pose (a pending team view written in first)."""
        view = self._pending
        if view is not None:
            self._pending = None
            peers = self._peers
            peers.update(view.poses)
            del peers[self.uav]
        return self._peers

    def on_peer_left(self, uav: str, now: float) -> None:
        """The peer's liveliness token went away at sim time `now` [s] (see module docstring):
        the paper's rule forgets it ``peer_forget`` later; a silent peer stays."""
        if uav in self.peers and self.p.silent_cap <= 0.0:
            self._team = None
            self.departed.setdefault(uav, now)

    def on_team(self, team: TeamView) -> None:
        """Every UAV's pose at once (the in-process simulator's bus): the same as
        ``on_peer(pose)`` for each peer's pose, unchecked; the next ``step``, if it is
        given this UAV's pose of the view, visits only the peers within ``scan_radius``
        (onboard.neighbours)."""
        if self.removed or self.landed:  # their rules: one pose at a time, every peer visited
            for pose in team.poses.values():
                self.on_peer(pose)
            return
        self._table_dirty = True
        synced = self._synced
        if synced is not None and (synced is team.ids or synced == team.ids):
            self._pending = team  # the same peers: written in when read (peers)
        else:
            peers = self.peers
            n = len(peers)
            peers.update(team.poses)
            del peers[self.uav]
            if len(peers) != n:
                self._order = None  # re-sorted at the next step
            # only while the peers are exactly the view's (none heard before and gone since)
            self._synced = team.ids if len(peers) + 1 == len(team.ids) else None
        if self.departed:
            for pid in team.ids:
                self.departed.pop(pid, None)  # heard again: it is back
        self._team = (team, team.index[self.uav]) if self._synced is not None else None

    def scan_radius(self, own_speed: float, age: float, speed_max: float) -> float:
        """[m] The farthest a fresh peer (not silent) can be and still change a decision of
        ``step``, for a UAV flying at ``own_speed`` [m/s] with every peer's pose ``age`` [s]
        old and none faster than ``speed_max`` [m/s]: r_a (the emergency's exit test; eq
        18's present separation is below r_s < r_a), the velocity filter's reach, and the
        reaction-time trigger's reach (the early ``continue`` in ``_scan``)."""
        p = self.p
        radius = p.r_a
        if p.orca_radius > 0.0:
            radius = max(radius, self._reach)
        if p.reaction_time > 0.0:
            horizon = p.reaction_time + max(age, 0.0)
            radius = max(radius, p.r_s + 1e-9 + (own_speed + speed_max) * horizon)
        return radius

    def on_status(self, status: Status) -> None:
        """A peer's status: one that says it landed takes it out of the obstacles until a
        status says it flies again (a positive end of a silent peer, module docstring)."""
        uav = status.uav
        if uav == self.uav:
            return
        self._team = None
        if status.landed and uav not in self.landed:
            self.landed.add(uav)
            self._order = None
        elif not status.landed and uav in self.landed:
            self.landed.discard(uav)
            self._order = None

    def on_removed(self, uav: str, stamp: float) -> None:
        """The operator removed peer `uav` (the planner's ``Removed`` stamped `stamp` [s]): it
        is no obstacle any more, until a pose newer than the removal brings it back."""
        if uav == self.uav:
            return
        self.removed[uav] = stamp
        self._team = None
        if self.peers.pop(uav, None) is not None:
            self._order, self._synced = None, None
        self.departed.pop(uav, None)

    def on_target(self, target: Target, now: float) -> str | None:
        """The planner's target at sim time `now` [s]; the reason it was dropped, or None."""
        if target.uav == self.uav:
            why = target_problem(target, now, self.p)
            if why is not None:
                self.rejected_targets += 1
                return why
            self.target = target
            self.target_received = now
            self._t_mode, self._t_sector, self._t_leader = target.mode, target.sector, target.leader
            point = target.target
            self._t_xy = (float(point[0]), float(point[1]))
        return None

    def silent(self, now: float) -> dict[str, float]:
        """The silent peers at sim time `now` [s] and their uncertainty radii [m] (module
        docstring); empty under the paper's rule."""
        p = self.p
        if p.silent_cap <= 0.0:
            return {}
        return {
            pid: silent_radius(now - q.stamp, p.peer_speed, p.silent_cap)
            for pid, q in sorted(self.peers.items())
            if pid not in self.landed and now - q.stamp > p.peer_timeout
        }

    # --- step: a pipeline of phases --------------------------------------------
    def step(self, now: float, own: Pose) -> tuple[Command, Status | None]:
        """One control period at sim time `now` [s] from the UAV's own pose `own`: the
        command for the vehicle and, when due, a status (module docstring, Step)."""
        self._see(now)
        if self.departed:
            self._forget_departed(now)
        me = self._own.read(own)
        scan = self._scan(now, me)
        target_xy: Vec | None  # the point the status reports
        if self._emergency_rule(now, scan):
            heading, speed, target_xy = self._escape_command(now, me, scan)
        else:
            heading, speed, target_xy = self._nominal_command(now, me, scan.stale)
            filtered = False
            if scan.near or scan.silent_near:  # both stay empty with the filter off
                nominal = (heading, speed)
                heading, speed = self._filter(me, heading, speed, scan)
                filtered = (heading, speed) != nominal
            if filtered or self._held_from is not None:  # else the rule has nothing to reset
                self._held_rule(now, me, target_xy, filtered)
        cmd = Command(stamp=now, uav=self.uav, heading=heading, speed=speed)
        return cmd, self._status(now, target_xy)

    # phase 1: the peer scan
    def _forget_departed(self, now: float) -> None:
        """The paper's rule: a peer whose token went ``peer_forget`` ago is forgotten."""
        for pid in [d for d, t in self.departed.items() if now - t >= self.p.peer_forget]:
            del self.departed[pid]
            self.peers.pop(pid, None)
            self._order, self._synced = None, None

    def _to_visit(self, now: float, own: Own, team: tuple[TeamView, int]) -> list[int] | None:
        """The rows of the team view's table (on_team, ``team``: it and this UAV's row) the
        scan visits: with a fresh view of this very pose those within scan_radius; None:
        every peer (the UAV's own table).

        Exact: every peer of a fresh view is fresh (one stamp: none silent, none stale);
        one beyond the radius adds no half-plane and no reaction-time trigger, and its
        separation, >= the radius >= r_a > r_s, can be the minimum only when that minimum
        neither fires eq 18 nor keeps the emergency (both compare it with r_s and r_a;
        the escape itself looks at every known peer, its nearest too: _escape_from).
        """
        view, i = team
        age = now - view.stamp
        timeout = self.p.peer_timeout
        if age > timeout or -age > timeout or self.landed or view.by_row[i] is not own.pose:
            return None
        # every row of the view asks with the fastest speed: one radius for the team (a
        # superset of this UAV's own, which is as exact)
        key = (view.speed_max, age)
        if key != self._scan_key:  # the same from tick to tick in a simulation
            self._scan_key, self._scan_r = key, self.scan_radius(key[0], age, key[0])
        return view.within(i, self._scan_r)

    def _own_rows(self, order: list[str]) -> list[int]:
        """The rows of the UAV's own table of the peers of ``order``, in its order; the
        table rebuilt from ``peers`` first if a team view changed them."""
        if self._table_dirty:
            self._table = table_of(list(self.peers.values()))
            self._table_dirty = False
            self._rows_for = None
        if self._rows_for is not order:
            rows = self._table.rows
            self._order_rows = [rows[pid] for pid in order]
            self._rows_for = order
        return self._order_rows

    def _scan(self, now: float, own: Own) -> Scan:
        """Visit the peers (``_visit``): those of the team view within reach, or every
        obstacle peer in id order (the UAV's own table)."""
        order = self._order  # the obstacle peers (known, not landed), in id order
        if order is None:  # a peer came, went or landed: sorted again
            landed = self.landed
            order = self._order = sorted(q for q in self.peers if q not in landed)
        team = self._team
        self._team = None  # a view is good for the step after it only
        if team is not None:
            rows = self._to_visit(now, own, team)
            if rows is not None:
                return self._visit(now, own, order, team[0].table, rows)
        rows = self._own_rows(order)  # first: it may rebuild the table
        return self._visit(now, own, order, self._table, rows)

    def _visit(
        self, now: float, own: Own, order: list[str], tab: PeerTable, rows: list[int]
    ) -> Scan:
        """The scan of the peers in ``rows`` of ``tab``: each is fresh, stale or silent
        (module docstring); the fresh ones within the velocity filter's reach, extrapolated
        to now from their stamps (latency compensation), and the silent ones within it go to
        the filter; eq 18 is tested on the smallest present separation or, with a reaction
        time, on the smallest predicted within it (trigger_separation)."""
        stale: list[str] = []
        near: list[orca.Line] = []
        silent_near: list[orca.Line] = []  # filled by _silent
        radii: dict[str, float] = {}
        # [m] smallest separation expected within the reaction time, smallest present one
        soon = min_sep = math.inf
        pool, k = self._pool, 0  # the filter's records, the next to fill
        if len(pool) < len(rows):  # a record per peer at most: grown once, then reused
            pool.extend(orca.Line() for _ in range(len(rows) - len(pool)))
        xs, ys, vxs, vys, stamps, speeds = tab.x, tab.y, tab.vx, tab.vy, tab.stamp, tab.speed
        own_x, own_y, own_speed, own_vx, own_vy = own.x, own.y, own.speed, own.vx, own.vy
        own_motion = (own_x, own_y, own.heading, own_speed)  # as trigger_separation takes it
        # the loop's constants (_visit_consts): math.hypot only where its value decides
        # (mypyc has no native hypot: a call costs as much as the rest of a peer's visit),
        # as a squared distance d2 beyond the margin NEAR of a bound is on the same side
        # of it as the hypot, so it decides alone
        reaction_time, timeout, r_s_eps, silent_after, reach_sq, reach_in, reach_out, near_up = (
            self._visit_consts
        )
        # [m^2] the smallest d2 of a peer not silent so far, and the margin above it: a peer
        # beyond that cannot have the smallest hypot (min_sep), so its hypot is not asked
        closest = closest_near = math.inf
        for j in rows:
            px, py = xs[j], ys[j]
            dx, dy = px - own_x, py - own_y
            d2 = dx * dx + dy * dy
            age = now - stamps[j]
            a = 0.0 if age < 0.0 else age  # max(age, 0.0): extrapolated by this [s]
            if age > silent_after:
                sep = _hypot(dx, dy)
                low, soon_j, k = self._silent(tab, j, sep, age, own_motion, radii, silent_near, k)
                min_sep, soon = min(min_sep, low), min(soon, soon_j)
                continue
            if d2 <= closest_near:
                sep = _hypot(dx, dy)
                if sep < min_sep:
                    min_sep = sep
                if d2 < closest:
                    closest, closest_near = d2, d2 * near_up
            vx, vy = vxs[j], vys[j]
            if age > timeout or -age > timeout:  # a pose from the future is suspect too
                stale.append(tab.ids[j])
                if reaction_time <= 0.0:
                    continue
            else:
                inside = d2 < reach_in
                if not inside and not d2 > reach_out:  # at the bound: as hypot has it
                    sep = _hypot(dx, dy)
                    inside = sep * sep < reach_sq
                if inside:
                    q = pool[k]
                    k += 1
                    q.x, q.y, q.vx, q.vy, q.r = px + vx * a, py + vy * a, vx, vy, 0.0
                    near.append(q)
                if reaction_time <= 0.0:
                    continue
            horizon = reaction_time + a
            bound = r_s_eps + (own_speed + speeds[j]) * horizon
            if bound >= 0.0 and d2 > bound * bound * near_up:
                continue  # cannot come within r_s in the horizon: same decision, cheaper
            if _hypot(dx, dy) - (own_speed + speeds[j]) * horizon > r_s_eps:
                continue
            # trigger_separation(own_motion, peer's, horizon), its velocities made once
            d = closest_separation(dx, dy, vx - own_vx, vy - own_vy, horizon)
            if d < soon:
                soon = d
        scan = self._scanned
        scan.order, scan.stale, scan.near, scan.silent_near = order, stale, near, silent_near
        scan.radii, scan.min_sep, scan.trigger = radii, min_sep, min(soon, min_sep)
        return scan

    def _silent(
        self,
        tab: PeerTable,
        j: int,
        sep: float,
        age: float,
        own_motion: tuple[float, float, float, float],
        radii: dict[str, float],
        silent_near: list[orca.Line],
        k: int,
    ) -> tuple[float, float, int]:
        """A silent peer of the scan, row j of ``tab``, ``sep`` [m] away, its pose ``age``
        [s] old: hovering at its last position, somewhere within r of it. Its radius goes
        into ``radii`` and, within the filter's reach, the pool's k-th record (_visit grows
        the pool to a record per peer) to ``silent_near``; returns eq 18's separation from
        the nearest point it may be at, the reaction time's (inf without one) [m], and the
        pool's next record."""
        p = self.p
        px, py = tab.x[j], tab.y[j]
        r = radii[tab.ids[j]] = silent_radius(age, p.peer_speed, p.silent_cap)
        if p.orca_radius > 0.0 and sep < self._reach + r:
            silent_near.append(self._pool[k].peer(px, py, 0.0, 0.0, r))
            k += 1
        if p.reaction_time <= 0.0:
            return sep - r, math.inf, k
        them = (px, py, tab.heading[j], 0.0)
        return sep - r, trigger_separation(own_motion, them, p.reaction_time) - r, k

    # phase 2: the mode (the module docstring's table, top to bottom)
    def _emergency_rule(self, now: float, scan: Scan) -> bool:
        """Eq 18 with the r_s / r_a hysteresis band (Fig 5b): True while in emergency.
        It starts at a separation <= r_s and holds until every known peer is back at
        >= r_a and ``emergency_dwell`` has passed."""
        p = self.p
        if not p.emergency_enabled:
            return False
        if self.mode != "emergency":
            if not scan.trigger <= p.r_s:
                return False
            self.mode, self.reason = "emergency", f"separation {scan.trigger:.3f} m <= r_s"
            self.emergency_since = now
            self.emergencies += 1
            return True
        return not (scan.min_sep >= p.r_a and now - self.emergency_since >= p.emergency_dwell)

    def _nominal_mode(self, now: float, stale: list[str]) -> tuple[Mode, str]:
        """The rest of the table, out of emergency: (mode, the reason a status gives)."""
        if self.target is None:
            return "hold", "no target yet"
        if now - self.target_received > self.p.target_timeout:
            return "hold", "planner silent"
        if stale:
            return "hold", f"peer pose stale: {','.join(stale)}"
        mode = self._t_mode
        if mode == "hold":
            return "hold", "planner hold"
        if mode == "yield":
            return "yield", f"yielding to {self._t_leader}"
        return "transit", ""

    # phase 3: the command of the mode
    def _escape_command(self, now: float, own: Own, scan: Scan) -> tuple[float, float, Vec]:
        """Emergency (heading [rad], speed [m/s], target point [m]): straight away from the
        peers _escape_from gives (eqs 19-20), turned escape_bias to the right (+ is
        clockwise in NED), or with ``escape_search`` the maximin command from there
        (onboard.escape); the target point r_a ahead (eqs 21-22)."""
        p = self.p
        own_xy = (own.x, own.y)
        heading = escape_heading(self.uav, own_xy, self._escape_from(own_xy, scan)) + p.escape_bias
        speed = p.speed
        if p.escape_search:
            heading, speed = self._escape_search(now, own, heading, scan)
        self.emergency_steps += 1
        return heading, speed, escape_target(own_xy, heading, p.r_a)

    def _escape_from(self, own_xy: Vec, scan: Scan) -> list[tuple[str, float, float]]:
        """(id, x, y) of every known peer inside r_a (a silent one less its radius), else
        of the nearest, in id order. Every known peer, not only those the scan visited
        (within scan_radius): the emergency's dwell can outlast r_a."""
        peers, radii = self.peers, scan.radii
        own_x, own_y = own_xy
        known: list[tuple[str, float, float, float]] = []  # (id, x, y, separation [m])
        nearest = math.inf
        for pid in scan.order:
            q = peers[pid]
            sep = _hypot(q.x - own_x, q.y - own_y) - (radii.get(pid, 0.0) if radii else 0.0)
            if not known or sep < nearest:  # as min() takes it: the first, then each smaller
                nearest = sep
            known.append((pid, q.x, q.y, sep))
        r_a = self.p.r_a
        return [(k[0], k[1], k[2]) for k in known if k[3] < r_a] or [
            (k[0], k[1], k[2]) for k in known if k[3] == nearest
        ]

    def _escape_search(self, now: float, own: Own, away: float, scan: Scan) -> tuple[float, float]:
        """Emergency (heading [rad], speed [m/s]) by the maximin search (onboard.escape)
        from the heading ``away``, against every known peer extrapolated to now, a silent
        one scored less its radius."""
        p = self.p
        rows: list[float] = []  # x, y, vx, vy of each peer, flat (one np.array call)
        peers, timeout, cos, sin = self.peers, p.peer_timeout, math.cos, math.sin
        for pid in scan.order:
            peer = peers[pid]
            age = now - peer.stamp
            # stale, or from the future (suspect, as in _scan): unknown motion, its last position
            if age > timeout or -age > timeout:
                rows += (peer.x, peer.y, 0.0, 0.0)
                continue
            vx = peer.speed * cos(peer.heading)
            vy = peer.speed * sin(peer.heading)
            a = age if age > 0.0 else 0.0
            rows += (peer.x + vx * a, peer.y + vy * a, vx, vy)
        radii = scan.radii
        heading, speed, _, _ = escape.choose(
            (own.x, own.y, own.heading, own.speed),
            np.array(rows, dtype=np.float64).reshape(-1, 4),
            p.speed,
            away,
            p.turn_rate,
            p.control_period,
            p.escape_horizon,
            radii=np.array([radii.get(q, 0.0) for q in scan.order]) if radii else None,
        )
        return heading, speed

    def _nominal_command(
        self, now: float, own: Own, stale: list[str]
    ) -> tuple[float, float, Vec | None]:
        """Out of emergency (heading [rad], speed [m/s], target point [m] or None): a hold
        hovers on the present heading; yield and transit fly at V towards the planner's
        target (track_heading)."""
        self.mode, self.reason = self._nominal_mode(now, stale)
        if self.mode == "hold":
            return own.heading, 0.0, None
        target_xy = self._t_xy  # a mode but hold has a target (_nominal_mode)
        heading = track_heading(own.x, own.y, own.heading, target_xy, self.p.arrive_tolerance)
        return heading, self.p.speed, target_xy

    # phase 4: the velocity filter
    def _filter(self, own: Own, heading: float, speed: float, scan: Scan) -> tuple[float, float]:
        """The velocity filter (onboard.orca) on the nominal command (heading [rad], speed
        [m/s]) against the scan's peers within its reach, the silent ones hovering
        obstacles kept ``orca_radius`` plus their radius away that take no part of the
        change (module docstring): the command, unchanged if it is on no collision course."""
        p = self.p
        near, silent = scan.near, scan.silent_near
        pref = (speed * math.cos(heading), speed * math.sin(heading))
        # the velocity the nominal command flies next period (heading after the turn limit)
        psi_next = next_heading(own.heading, heading, p.turn_rate, p.control_period)
        # (pref itself when the turn is done; not at 0, where sin(-0.0) would keep the sign)
        if psi_next == heading and psi_next != 0.0:
            flown = pref
        else:
            flown = (speed * math.cos(psi_next), speed * math.sin(psi_next))
        own_xy = (own.x, own.y)
        r, tau, dt = p.orca_radius, p.orca_horizon, p.control_period
        if not (
            orca.in_obstacle(pref, near, own_xy, r, tau)
            or (psi_next != heading and orca.in_obstacle(flown, near, own_xy, r, tau))
            or (silent and orca.in_static(pref, flown, silent, own_xy, r, tau))
        ):
            return heading, speed  # on no collision course at the filter's radius
        own_v = (own.vx, own.vy)
        lines = orca.orca_lines(near, own_xy, own_v, r, tau, dt)
        if silent:
            lines = lines + orca.static_lines(silent, own_xy, own_v, r, tau, dt)
        pref_ok = orca.satisfies(lines, pref)
        if pref_ok and orca.satisfies(lines, flown):
            return heading, speed  # inside every half-plane: the nominal command, unchanged
        if not pref_ok and self.held:
            v = self._detour(lines, pref)
        else:
            if not pref_ok:
                pref = orca.rotate(pref, p.orca_bias)  # side preference (module docstring)
            v = orca.solve(lines, p.speed, pref)
        self.filtered += 1
        return orca.track(lines, v, own.heading, p.speed, p.turn_rate, dt, heading)

    def _detour(self, lines: list[orca.Line], pref: Vec) -> Vec:
        """A held UAV's velocity (module docstring, Held): ``pref`` turned ``held_bias`` to
        the right; if the half-planes leave that detour less than HELD_STALL of the speed
        (a UAV squeezed between two hovering peers, whose free side is its left), the
        faster of it and the same turn to the left."""
        p = self.p
        v = orca.solve(lines, p.speed, orca.rotate(pref, p.held_bias))
        speed = _hypot(v[0], v[1])
        self._held_side = "right"
        if speed >= HELD_STALL * p.speed:
            return v
        left = orca.solve(lines, p.speed, orca.rotate(pref, -p.held_bias))
        if _hypot(left[0], left[1]) > speed:
            self._held_side = "left"
            return left
        return v

    def _held_rule(self, now: float, own: Own, target_xy: Vec | None, filtered: bool) -> None:
        """The deadlock rule's test (module docstring, Held): held once the filter has changed
        every command for ``held_after`` [s] without the UAV getting HELD_PROGRESS [m] nearer
        its target. Reads only this UAV's own steps: a quiet stretch (unfiltered) ends it."""
        p = self.p
        if not filtered or target_xy is None or p.held_after == math.inf:
            self._held_from, self.held = None, False
            return
        dist = _hypot(target_xy[0] - own.x, target_xy[1] - own.y)
        if self._held_from is None or dist < self._held_dist - HELD_PROGRESS:
            self._held_from, self._held_dist = now, dist  # a stretch starts, or progress
        held_for = now - self._held_from
        self.held = held_for >= p.held_after
        if self.held:
            # the reason's text changes once a second or with the side: formatted then only
            key = (round(held_for), self._held_side)
            if key != self._held_key:
                self._held_key = key
                self._held_text = f"held by peers {held_for:.0f} s: detour {key[1]}"
            self.reason = self._held_text

    # phase 5: the status
    def _status(self, now: float, target_xy: Vec | None) -> Status | None:
        """The status, when due: the mode, sector or transit target changed, or
        STATUS_PERIOD passed since the last one."""
        sector = self._t_sector if self.target is not None else None
        if not (
            self.last_status is None
            or self._s_mode != self.mode
            or self._s_sector != sector
            or (self.mode == "transit" and self._s_target != target_xy)
            or now - self.last_status_time >= STATUS_PERIOD
        ):
            return None
        status = Status(
            stamp=now,
            uav=self.uav,
            mode=self.mode,
            target=target_xy,
            sector=sector,
            reason=self.reason,
        )
        self.last_status, self.last_status_time = status, now
        self._s_mode, self._s_sector, self._s_target = self.mode, sector, target_xy
        return status

    # --- time ---------------------------------------------------------------
    def _see(self, now: float) -> None:
        """The UAV's time [s] as the latest input or step gives it; a jump back re-bases."""
        if now < self.last_now:
            self._time_went_back(now)
        self.last_now = now

    def _time_went_back(self, now: float) -> None:
        """Time jumped back (a restarted sim, or a forged stamp got in): no timer may wait for
        the old time to come back, so every saved time later than `now` becomes `now`. A peer
        pose stamped later than `now` stays (hold: it counts as stale) until that peer's
        next pose, which is then not checked against it: a restarted sim's poses are all
        "older than the last" and may be far from the old positions."""
        self.target_received = min(self.target_received, now)
        self.emergency_since = min(self.emergency_since, now)
        self.last_status_time = min(self.last_status_time, now)
        for pid, t in self.departed.items():
            self.departed[pid] = min(t, now)
        for pid, t in self.removed.items():  # a removal cannot hide the new timeline's poses
            self.removed[pid] = min(t, now)
        self._old_timeline.update(pid for pid, q in self.peers.items() if q.stamp > now)

    # --- quiet stretches (the batch harness's fast-forward) -----------------
    def steady_control(self, x: float, y: float, heading: float) -> tuple[float, float]:
        """(heading [rad], speed [m/s]) that ``step`` commands from the pose (x, y [m],
        heading) in a quiet stretch (``quiet_until``), without its bookkeeping."""
        if self.mode == "hold":
            return heading, 0.0
        assert self.target is not None
        return track_heading(
            x, y, heading, self.target.target, self.p.arrive_tolerance
        ), self.p.speed

    def quiet_until(self, now: float, own: Pose) -> float:
        """Sim time [s] before which ``step`` provably commands ``steady_control``.

        Assumes every UAV keeps its present velocity (the harness checks that each
        core says so). Quiet means: hovering on the planner's hold, or in transit on
        the line to the target at speed V (not turning, not yet within the arrive
        tolerance, where ``track_heading`` changes rule); and eq 18 cannot fire: the
        first time any known peer could come within r_s, less the look-ahead the
        trigger uses (``trigger_separation``). Returns ``now`` when not quiet.
        Conservative: an earlier time is always safe.
        """
        p = self.p
        t = self.target
        if t is None or self.mode != t.mode:
            return now
        if self.mode == "hold":
            if own.speed != 0.0 or self.reason != "planner hold":
                return now
            until = math.inf
        elif self.mode == "transit" and own.speed == p.speed:
            tx, ty = float(t.target[0]), float(t.target[1])
            dist = _hypot(tx - own.x, ty - own.y)
            if dist <= p.arrive_tolerance:
                return now
            heading = _atan2(ty - own.y, tx - own.x)
            if abs(wrap(heading - own.heading)) > 1e-9:
                return now  # still turning (turn-rate limit)
            until = now + (dist - p.arrive_tolerance - QUIET_MARGIN) / own.speed
        else:
            return now
        if not p.emergency_enabled:
            return until
        vx, vy = own.speed * math.cos(own.heading), own.speed * math.sin(own.heading)
        for peer in self.peers.values():
            if p.silent_cap > 0.0 and now - peer.stamp > p.peer_timeout:
                return now  # a silent peer: its radius grows every step (module docstring)
            age = max(0.0, now - peer.stamp)
            lookahead = p.reaction_time + age if p.reaction_time > 0.0 else 0.0
            d = (peer.x - own.x, peer.y - own.y)
            w = (peer.speed * math.cos(peer.heading) - vx, peer.speed * math.sin(peer.heading) - vy)
            # r_s plus a margin: a pass that grazes r_s must not be called quiet by rounding
            until = min(until, now + first_within(d, w, p.r_s + QUIET_MARGIN) - lookahead)
            if p.orca_radius > 0.0:
                # the velocity filter acts once the pair is predicted within its radius
                # inside its horizon (orca.in_obstacle; the peer extrapolated by its age)
                reach = p.orca_radius + QUIET_MARGIN + peer.speed * age
                until = min(until, now + first_within(d, w, reach) - p.orca_horizon)
        return until


def track_heading(x: float, y: float, heading: float, target: Vec, tolerance: float) -> float:
    """Transit guidance from (x, y) [m]: head straight at the target; within the tolerance
    keep the heading (the planner reassigns at its waypoint tolerance, which is larger)."""
    dx, dy = target[0] - x, target[1] - y
    if beyond(dx, dy, tolerance):
        return _atan2(dy, dx)
    return heading


def params_from(sc: Scenario, uav: str, mode: str) -> OnboardParams:
    """Onboard parameters of vehicle `uav` under one avoidance configuration.

    ``none`` disables the emergency layer; ``paper`` uses the paper's plain
    r_s / r_a band with no minimum dwell and no reaction-time look-ahead; the
    others look two control periods ahead (module docstring).
    """
    veh = next(v for v in sc.vehicles if v.id == uav)
    return OnboardParams(
        r_a=sc.r_a,
        r_s=sc.r_s,
        speed=veh.speed,
        peer_timeout=sc.peer_timeout,
        peer_forget=sc.peer_forget,
        target_timeout=sc.target_timeout,
        emergency_dwell=0.0 if mode == "paper" else sc.emergency_dwell,
        emergency_enabled=mode != "none",
        reaction_time=0.0 if mode == "paper" else 2.0 / sc.control_rate,
        escape_bias=0.0 if mode == "paper" else ESCAPE_BIAS,
        control_period=sc.dt,
        turn_rate=veh.turn_rate,
        orca_radius=ORCA_RADIUS_FRACTION * (sc.r_s + sc.r_a) if mode == "default" else 0.0,
        orca_horizon=ORCA_HORIZON,
        orca_bias=ORCA_BIAS,
        held_after=HELD_AFTER if mode == "default" else math.inf,
        held_bias=HELD_BIAS,
        escape_search=mode in ("default", "emergency"),
        escape_horizon=ESCAPE_HORIZON,
        peer_speed=max(v.speed for v in sc.vehicles),
        # paper: the paper says nothing of lost poses, so the simple rule (stale -> hold,
        # forget after peer_forget once the token went); else a silent peer stays an obstacle
        silent_cap=0.0 if mode == "paper" else max(v.speed for v in sc.vehicles) * SILENT_FLIGHT,
    )
