"""The planner core: team patrol (eqs 4-8) plus deconfliction (eqs 23-31) as a step function.

Theory of operation
-------------------
``step(now, poses)`` is called with the latest pose of every live UAV and runs these
phases in order:

1. time re-base: if time went back (a restarted sim, a forged tick), every saved time
   later than ``now`` becomes ``now``;
2. silences (planner.silence): a UAV whose onboard's poses stopped falls silent;
3. positions: the live UAVs (planned and with a pose) in id order, their positions
   and their nominal speeds in flight;
4. arrivals and draws: in id order, a UAV with no waypoint, or one that has reached
   its waypoint (within the tolerance, or near a hovering peer that occupies it), gets
   the next one: its scripted list first, then a draw of its strategy
   (planner.strategies: the paper's roulette over the shared weights, eqs 4-8, or
   another) from the seeded Generator, one ``random()`` a draw;
5. deconfliction (planner.conflicts): conflicts of the UAVs with new waypoints are
   released, their new paths checked against every other UAV's, active conflicts
   checked for release, and (HARDENED) every pair re-checked;
6. targets: a ``Target`` per UAV (sent when it changes and at least every
   ``target_period``): hold for a silent or holding UAV, yield for a follower,
   transit otherwise.

Outputs are wire messages: ``Assignment`` on every draw, ``Conflict`` on start and
release, then the Targets.

Silent UAVs (planner.silence; every mode but ``paper``): a UAV whose onboard stops keeps
its plan and its sector, is not re-assigned, is a hovering UAV at its last known
position for the deconfliction, and its Target is a hold at that position. It ends on
its onboard's pose again (``heard``), a status saying it landed (``landed``) or the
operator's removal (``forget``). In ``paper`` mode a UAV whose token goes is removed
(``remove_uav``).

The operator (planner.operator) changes plans out of turn through ``redirect`` and the
requests below it, and reads through the queries (``uavs``, ``plan_view`` ...). A
restarted planner process restores ``snapshot()`` (planner.checkpoint).

The deconfliction rule (``PlannerParams.deconfliction``) is decided once from the
scenario's mode (planner.params.params_from).

Deterministic: the only randomness is the seeded numpy Generator, drawn in
UAV id order; time comes in as ``now`` [s].
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Final

import msgspec
from numpy.random import PCG64, Generator  # at import: numpy loads numpy.random lazily

from patrol.geometry import QUIET_MARGIN, Vec, first_within
from patrol.wire import Assignment, Mode, Pose, Target
from planner import deconfliction as dc
from planner import roulette, strategies
from planner.conflicts import Conflicts, Hover, Mover
from planner.params import Deconfliction, PlannerParams, params_from
from planner.silence import Silences
from planner.state import Plan, PlanView, SavedPlan, Snapshot

# math's functions bound once, as patrol.geometry binds hypot (why: there)
_hypot: Final = math.hypot

__all__ = ["Deconfliction", "PlannerCore", "PlannerParams", "params_from"]


class PlannerCore:
    def __init__(self, uavs: Sequence[str], params: PlannerParams, seed: int) -> None:
        self.p = params
        self.rng = Generator(PCG64(seed))
        self.weights: list[float] = list(params.weights)
        # Read by the in-process harness and tests, written only by this core; never
        # rebound: planner.conflicts holds this dict (and ``speeds``) too.
        self.plans: dict[str, Plan] = {}
        for uav in uavs:
            self.add_uav(uav)
        # nominal speed V [m/s] per UAV: from the scenario, then from poses in flight
        self.speeds: dict[str, float] = dict(params.speeds)
        # operator in the loop (planner.operator): sectors never drawn, last known positions [m]
        self.excluded: set[int] = set()
        self.positions: dict[str, Vec] = {}
        self._hovering: list[str] = []  # the UAVs of positions at speed 0 (_positions)
        # any strategy but the paper's (planner.strategies): the operator's long-run shares
        self.share: list[float] = list(params.weights)
        self.strategy = strategies.make(params.strategy, params.sectors, params.detection_radius)
        # the hovering-peer arrival rule (_arrived) is HARDENED's, as its monitor is
        self.hardened = params.deconfliction is Deconfliction.HARDENED
        self.last_now = -math.inf  # [s] the previous step's time (a jump back re-bases timers)
        self.silences = Silences(params)
        self.conflicts = Conflicts(params, self.plans, self.speeds, self.silences.since)
        self._poses: Mapping[str, Pose] = {}  # the last step's poses (any source)

    # --- read-only views of the components (tests, the in-process harness) ------------
    @property
    def silent(self) -> Mapping[str, float]:
        """uav -> sim time [s] it fell silent (planner.silence)."""
        return self.silences.since

    @property
    def delay(self) -> Mapping[str, float]:
        """uav -> [s] its onboard's poses' delay (planner.silence)."""
        return self.silences.delay

    @property
    def conflicts_started(self) -> int:
        return self.conflicts.started

    @property
    def undefined_geometry(self) -> int:
        """Times a paper formula had no value (planner.conflicts)."""
        return self.conflicts.undefined_geometry

    # --- membership (liveliness) ------------------------------------------
    def add_uav(self, uav: str) -> None:
        if uav not in self.plans:
            self.plans[uav] = Plan(script=list(self.p.scripted.get(uav, ())))

    def remove_uav(self, uav: str) -> list[msgspec.Struct]:
        """A UAV left: free its sector and release its conflicts."""
        self.silences.forget(uav)
        if self.plans.pop(uav, None) is None:
            return []
        return self.conflicts.release_all(uav, math.nan, "uav left")

    # --- silent UAVs (planner.silence) --------------------------------------------
    def silence(self, uav: str, now: float) -> list[msgspec.Struct]:
        """`uav`'s onboard went quiet at sim time `now` [s] (its token went away, or its poses
        stopped): under the silent rule it stays, holding its sector; paper mode removes it."""
        if not self.silences.rule:
            return self.remove_uav(uav)
        plan = self.plans.get(uav)
        if plan is not None and self.silences.begin(uav, now):
            plan.last_sent = None  # its hold target goes out at the next step
        return []

    def heard(self, uav: str, stamp: float, now: float | None = None) -> bool:
        """A pose from `uav`'s onboard, stamped `stamp` [s], received at sim time `now` [s]
        (None: its delay is not measured); True if it ended its silence (one sent before the
        silence began does not). The silence threshold adds the delay poses arrive with
        (planner.silence)."""
        if uav not in self.plans:
            return False
        if not self.silences.heard(uav, stamp, now):
            return False
        self.plans[uav].last_sent = None  # its target again at the next step
        return True

    def heard_all(self, stamp: float) -> None:
        """Every planned UAV counts as heard at `stamp` [s] (a restored planner: one whose
        onboard died while the planner was down falls silent once its poses stay away)."""
        self.silences.heard_all(self.plans, stamp)

    def set_silent_after(self, seconds: float) -> None:
        """The silence threshold [s of sim time] if longer than peer_timeout
        (PlannerParams.silent_after)."""
        if seconds != self.silences.silent_after:
            self.p = replace(self.p, silent_after=seconds)
            self.silences.silent_after = seconds

    def landed(self, uav: str, now: float) -> list[msgspec.Struct]:
        """`uav` says it is on the ground: no longer an obstacle, its sector is free."""
        return self.remove_uav(uav)

    def forget(self, uav: str) -> list[msgspec.Struct]:
        """The operator removed `uav` (planner.operator): its sector is free."""
        return self.remove_uav(uav)

    def seen(self, u: str, now: float) -> Pose | None:
        """`u`'s last pose (its onboard's or its own telemetry) if it is fresh at `now` [s]."""
        pose = self._poses.get(u)
        if pose is None or now - pose.stamp > self.p.peer_timeout:
            return None
        return pose

    # --- step ---------------------------------------------------------------
    def step(self, now: float, poses: Mapping[str, Pose]) -> list[msgspec.Struct]:
        """One planner step at sim time `now` [s] (the module docstring's phases)."""
        self._rebase(now)
        self._silences(now)
        live, pos = self._positions(poses)
        out, fresh = self._arrivals(now, live, pos, poses)
        out.extend(self.conflicts.step(now, live, pos, fresh))
        out.extend(self._targets(now, live, pos, poses))
        return out

    def _rebase(self, now: float) -> None:
        """Time jumped back (a restarted sim, a forged clock tick): every saved time later than
        `now` becomes `now`, so heartbeats, cool-downs and timeouts cannot wait for it."""
        if now < self.last_now:
            for plan in self.plans.values():
                plan.last_sent_time = min(plan.last_sent_time, now)
            self.conflicts.rebase(now)
            self.silences.rebase(now)
            self.strategy.rebase(now)  # planner.strategies: visits and (predicted) sightings
        self.last_now = now

    def _silences(self, now: float) -> None:
        """Onboard poses that stopped: silent (planner.silence)."""
        if self.silences.heard_at:
            for u in self.silences.overdue(now):
                self.silence(u, now)

    def _positions(self, poses: Mapping[str, Pose]) -> tuple[list[str], dict[str, Vec]]:
        """The live UAVs in id order and their positions [m]; the speeds seen in flight."""
        self._poses = poses
        live = [u for u in self.plans if u in poses]
        live.sort()
        pos: dict[str, Vec] = {}
        speeds = self.speeds
        hovering: list[str] = []
        for u in live:
            pose = poses[u]
            pos[u] = (pose.x, pose.y)
            if pose.speed > 0.0:
                speeds[u] = pose.speed
            else:
                hovering.append(u)
        self.positions, self._hovering = pos, hovering
        return live, pos

    def _arrivals(
        self, now: float, live: Sequence[str], pos: Mapping[str, Vec], poses: Mapping[str, Pose]
    ) -> tuple[list[msgspec.Struct], list[str]]:
        """New waypoints for the UAVs without one or at theirs: (Assignments, those UAVs)."""
        out: list[msgspec.Struct] = []
        fresh: list[str] = []
        plans = self.plans
        silent = self.silences.since
        for u in live:
            plan = plans[u]
            if silent and u in silent:
                continue  # not re-assigned while silent: its sector stays reserved
            if plan.waypoint is None or (
                not plan.holding and self._arrived(u, plan, pos, poses, now)
            ):
                if plan.waypoint is not None:
                    plan.visits += 1
                msg = self._next_waypoint(u, now)
                if msg is not None:
                    out.append(msg)
                fresh.append(u)
        return out, fresh

    # --- patrol -------------------------------------------------------------
    def _next_waypoint(self, u: str, now: float) -> Assignment | None:
        plan = self.plans[u]
        if plan.operator == "home":  # arrived at its start: hold there (planner.operator)
            plan.holding = True
            return None
        if plan.script:
            plan.waypoint, plan.sector = plan.script.pop(0), None
            return None
        if u in self.p.scripted and self.p.after_script == "hold":
            plan.holding = True
            return None
        others = [p.sector for v, p in self.plans.items() if v != u]
        w = float(self.rng.random())
        before = list(self.weights)
        turn = strategies.Turn(
            w=w,
            now=now,
            uav=u,
            own=plan.sector,
            others=others,
            excluded=self.excluded,
            weights=before,
            share=self.share,
            position=self.positions.get(u),
            speed=self.speeds.get(u, 0.0),
            team=self.plans.keys(),
        )
        choice = self.strategy.choose(turn)
        sel, after = choice.sector, choice.weights
        self.weights = after
        plan.sector, plan.waypoint = sel, self.p.sectors[sel]
        return Assignment(
            stamp=now,
            uav=u,
            sector=sel,
            waypoint=plan.waypoint,
            draw=w,
            weights_before=before,
            weights_after=after,
            probabilities=choice.probabilities,
        )

    def _arrived(
        self,
        u: str,
        plan: Plan,
        pos: Mapping[str, Vec],
        poses: Mapping[str, Pose],
        now: float = 0.0,
    ) -> bool:
        wp = plan.waypoint
        assert wp is not None
        r = pos[u]
        p = self.p
        if _hypot(r[0] - wp[0], r[1] - wp[1]) <= p.waypoint_tolerance:
            return True
        # A silent peer (planner.silence) may cover the waypoint anywhere within r_a plus
        # its uncertainty radius: reached once this UAV is within that + tolerance of it
        # (the onboards keep that much more from it), in every mode.
        tol = p.waypoint_tolerance
        silences = self.silences
        for v in silences.since:
            rv = pos.get(v)
            if v == u or rv is None:
                continue
            reach = p.r_a + silences.radius(v, now, poses[v])
            if (
                _hypot(rv[0] - wp[0], rv[1] - wp[1]) < reach
                and _hypot(rv[0] - r[0], rv[1] - r[1]) <= reach + tol
            ):
                return True
        if not self.hardened:
            return False
        # HARDENED: a waypoint occupied by a hovering peer (within r_a of it) counts as
        # reached once this UAV is within r_a + tolerance of that peer; it cannot get
        # closer safely.
        for v in self._hovering:  # _positions: those of ``pos`` at speed 0, in its order
            if v == u:
                continue
            rv = pos[v]
            if (
                _hypot(rv[0] - wp[0], rv[1] - wp[1]) < self.p.r_a
                and _hypot(rv[0] - r[0], rv[1] - r[1]) <= self.p.r_a + self.p.waypoint_tolerance
            ):
                return True
        return False

    # --- targets ------------------------------------------------------------
    def _targets(
        self, now: float, live: Sequence[str], pos: Mapping[str, Vec], poses: Mapping[str, Pose]
    ) -> list[msgspec.Struct]:
        out: list[msgspec.Struct] = []
        conflicts = self.conflicts
        follow = conflicts.by_follower()
        period = self.p.target_period
        plans = self.plans
        silent = self.silences.since
        for u in live:
            plan = plans[u]
            if plan.waypoint is None:
                continue
            if silent and u in silent:  # hold where it is (if its onboard still hears us)
                point, mode, leader = pos[u], "hold", None
            elif plan.holding:
                point, mode, leader = plan.waypoint, "hold", None
            elif u in follow:
                c = follow[u]
                point, mode, leader = conflicts.follower_target(c, pos, poses), "yield", c.leader
            else:
                point, mode, leader = plan.waypoint, "transit", None
            last = plan.last_sent
            same = (
                last is not None
                and last.target == point
                and last.mode == mode
                and last.sector == plan.sector
                and last.leader == leader
            )
            # unchanged targets are re-sent every target_period as a heartbeat
            if not same or now - plan.last_sent_time >= period:
                tgt = Target(
                    stamp=now,
                    uav=u,
                    target=point,
                    sector=plan.sector,
                    mode=mode,  # type: ignore[arg-type]
                    leader=leader,
                )
                plan.last_sent, plan.last_sent_time = tgt, now
                out.append(tgt)
        return out

    # --- quiet stretches (the batch harness's fast-forward) -----------------
    def quiet_until(self, now: float, poses: Mapping[str, Pose]) -> float:
        """Sim time [s] before which ``step`` provably decides nothing new (heartbeats aside).

        Assumes every UAV keeps its present velocity: a mover flies straight at its
        waypoint at its speed, a holding UAV hovers (the onboard cores say so for
        themselves). The stretch ends at the first event of this core's rules:

        - an arrival (``_arrived``): within the waypoint tolerance, or, HARDENED,
          within r_a + tolerance of a hovering peer that occupies the waypoint
          (``_occupied_quiet_until``);
        - HARDENED's conflict monitor and release cool-downs
          (planner.conflicts.Conflicts.quiet_until).

        Returns ``now`` when not quiet (an active conflict, a silent UAV, whose radius
        grows every step, a UAV without a waypoint or pose). Conservative: an earlier
        time is always safe.
        """
        if self.conflicts.active or self.silences.since:
            return now
        p = self.p
        live = sorted(u for u in self.plans if u in poses)
        until = math.inf
        movers: list[Mover] = []
        hovering: list[Hover] = []
        for u in live:
            plan = self.plans[u]
            pose = poses[u]
            r = (pose.x, pose.y)
            if plan.waypoint is None:
                return now
            speed = self.conflicts.speed(u)
            if pose.speed != speed:
                return now  # not (yet) flying as this core assumes
            if plan.holding:
                hovering.append((u, r))
                continue
            dist = _hypot(plan.waypoint[0] - r[0], plan.waypoint[1] - r[1])
            if speed <= 0.0 or dist <= p.waypoint_tolerance:
                return now
            v = dc.velocity_to(r, plan.waypoint, speed)
            movers.append((u, r, plan.waypoint, v, speed))
            until = min(
                until, now + (dist - p.waypoint_tolerance - QUIET_MARGIN) / speed
            )  # arrival
        if not self.hardened:
            return until
        until = self._occupied_quiet_until(now, movers, hovering, until)
        return self.conflicts.quiet_until(now, movers, hovering, until)

    def _occupied_quiet_until(
        self, now: float, movers: Sequence[Mover], hovering: Sequence[Hover], until: float
    ) -> float:
        """HARDENED: ``until``, or the first time a mover may reach, at r_a + tolerance, a
        hovering peer that occupies its waypoint (``_arrived``)."""
        p = self.p
        for _, r, wp, v, _ in movers:
            for _h, rv in hovering:
                if _hypot(rv[0] - wp[0], rv[1] - wp[1]) >= p.r_a:
                    continue
                d = (rv[0] - r[0], rv[1] - r[1])
                t = first_within(d, (-v[0], -v[1]), p.r_a + p.waypoint_tolerance + QUIET_MARGIN)
                until = min(until, now + t)
        return until

    # --- operator hook (planner.operator) -------------------------------------
    def redirect(self, u: str, now: float, draw: bool = True) -> list[msgspec.Struct]:
        """u's plan was changed out of turn: treat it as step() treats a new waypoint, now.

        With ``draw`` the next waypoint is drawn first (script, home hold or roulette).
        Then u's conflicts are released, u is deconflicted against the others at their
        last known positions (eqs 23-29) and, unless it must yield, its Target is sent.
        """
        out: list[msgspec.Struct] = []
        plan = self.plans[u]
        if draw:
            msg = self._next_waypoint(u, now)
            if msg is not None:
                out.append(msg)
        out.extend(self.conflicts.release_all(u, now, "operator"))
        plan.last_sent = None  # the next step sends u's target whatever it is
        if plan.waypoint is None:
            return out
        live = sorted(v for v in self.plans if v in self.positions)
        if u in self.positions and self.conflicts.pairwise(len(live)):
            out.extend(self.conflicts.deconflict(u, live, self.positions, now))
        if all(c.follower != u for c in self.conflicts.active):
            mode: Mode = "hold" if plan.holding else "transit"
            tgt = Target(stamp=now, uav=u, target=plan.waypoint, sector=plan.sector, mode=mode)
            plan.last_sent, plan.last_sent_time = tgt, now
            out.append(tgt)
        return out

    # --- operator requests (planner.operator validates; these change the plan) --
    def set_weights(self, weights: Sequence[float]) -> None:
        """New sector weights (already checked: one per sector, >= 0, summing to 1, eq 8)."""
        self.weights = [float(w) for w in weights]
        self.share = list(self.weights)  # the long-run shares of any other strategy

    def exclude(self, s: int, now: float) -> tuple[list[str], list[msgspec.Struct]]:
        """Sector s is never drawn again: its weight is spread as a draw's is (eqs 5-6, over
        the other visitable sectors), and UAVs flying to it draw anew. (reassigned, messages)"""
        self.weights = roulette.update(self.weights, s, self.excluded)
        self.excluded.add(s)
        out: list[msgspec.Struct] = []
        moved = []
        for u in sorted(self.plans):
            plan = self.plans[u]
            if plan.sector != s:
                continue
            if plan.operator == "pause" or plan.holding or u in self.silences.since:
                plan.sector = None  # keeps holding (or silent); draws afresh when back
                continue
            moved.append(u)
            out.extend(self.redirect(u, now))
        return moved, out

    def include(self, s: int) -> None:
        """An excluded sector is visitable again, with weight 0: as if just visited (eq 6)."""
        self.excluded.discard(s)
        self.weights[s] = 0.0

    def set_region(
        self, sectors: Sequence[Vec], weights: Sequence[float], now: float
    ) -> tuple[list[str], list[msgspec.Struct]]:
        """A new sector list and weights; every patrolling UAV draws from it. (reassigned, out)"""
        self.p = replace(self.p, sectors=tuple(sectors), weights=tuple(weights))
        self.weights = list(weights)
        self.share = list(weights)
        self.strategy = self.strategy.for_region(sectors)  # its geometry is the sector list's
        self.excluded.clear()
        out: list[msgspec.Struct] = []
        moved = []
        for u in sorted(self.plans):
            plan = self.plans[u]
            if plan.sector is None:
                continue  # scripted, homing, paused: no sector of the old list to drop
            plan.sector = None
            if plan.holding or u in self.silences.since:
                continue  # a silent UAV draws afresh once heard again (its waypoint stays)
            plan.waypoint = None
            moved.append(u)
            out.extend(self.redirect(u, now))
        return moved, out

    def pause(self, u: str, at: Vec, now: float) -> list[msgspec.Struct]:
        """u hovers at `at` [m] and gives its sector up (the others may draw it)."""
        plan = self.plans[u]
        plan.operator, plan.holding = "pause", True
        plan.sector, plan.waypoint = None, (float(at[0]), float(at[1]))
        return self.redirect(u, now, draw=False)

    def resume(self, u: str, now: float) -> list[msgspec.Struct]:
        """u patrols again from a fresh draw (or its script)."""
        plan = self.plans[u]
        plan.operator, plan.holding, plan.sector = "", False, None
        return self.redirect(u, now)

    def home(self, u: str, home: Vec, now: float) -> list[msgspec.Struct]:
        """u flies to `home` [m] and hovers there (at once if it is there already)."""
        plan = self.plans[u]
        pos = self.positions.get(u)
        plan.operator = "home"
        plan.holding = pos is not None and math.dist(pos, home) <= self.p.waypoint_tolerance
        plan.sector, plan.waypoint = None, home
        return self.redirect(u, now, draw=False)

    # --- queries (planner.operator reads through these) ---------------------------
    def roles(self) -> dict[str, str]:
        r: dict[str, str] = {}
        for c in self.conflicts.active:
            r[c.leader] = "leader"
            r[c.follower] = "follower"
        return r

    def uavs(self) -> list[str]:
        """The planned UAVs, in id order."""
        return sorted(self.plans)

    def knows(self, u: str) -> bool:
        return u in self.plans

    def plan_view(self, u: str) -> PlanView:
        plan = self.plans[u]
        last = plan.last_sent
        return PlanView(
            sector=plan.sector,
            waypoint=plan.waypoint,
            holding=plan.holding,
            operator=plan.operator,
            visits=plan.visits,
            target_mode=last.mode if last is not None else None,
        )

    def sector_of(self, u: str) -> int | None:
        return self.plans[u].sector

    def position_of(self, u: str) -> Vec | None:
        """`u`'s position [m] at the last step, None if it had no pose."""
        return self.positions.get(u)

    def is_silent(self, u: str) -> bool:
        return u in self.silences.since

    def silent_since(self, u: str) -> float | None:
        """Sim time [s] `u` fell silent, None if it is not silent."""
        return self.silences.since.get(u)

    def sectors(self) -> tuple[Vec, ...]:
        """The sector list in force [m] (the scenario's, or the operator's region)."""
        return self.p.sectors

    def sector_weights(self) -> list[float]:
        """The shared weights now (a copy)."""
        return list(self.weights)

    def excluded_sectors(self) -> list[int]:
        """The operator's excluded sectors, sorted."""
        return sorted(self.excluded)

    def start_of(self, u: str) -> Vec | None:
        """`u`'s scenario start [m] (the operator's home), None if it has none."""
        return self.p.starts.get(u)

    def fleet(self) -> set[str]:
        """The UAVs a region must provide for: the known ones and the scenario's vehicles."""
        return set(self.plans) | set(self.p.starts)

    # --- snapshots (planner.checkpoint) ---------------------------------------------
    def snapshot(self) -> Snapshot:
        """Everything a restarted planner must not lose (planner.checkpoint)."""
        return Snapshot(
            sectors=self.p.sectors,
            initial_weights=self.p.weights,
            weights=tuple(self.weights),
            excluded=tuple(sorted(self.excluded)),
            plans=tuple(
                SavedPlan(u, p.sector, p.waypoint, tuple(p.script), p.holding, p.visits, p.operator)
                for u, p in sorted(self.plans.items())
            ),
            conflicts=self.conflicts.saved(),
            released_at=tuple(
                (a, b, t) for (a, b), t in sorted(self.conflicts.released_at.items())
            ),
            rng=self.rng.bit_generator.state,
            conflicts_started=self.conflicts.started,
            undefined_geometry=self.conflicts.undefined_geometry,
            speeds=dict(self.speeds),
            share=tuple(self.share),
            strategy=self.strategy.memory(),
            silent=dict(sorted(self.silences.since.items())),
        )

    def restore(self, s: Snapshot) -> None:
        """Take the state of `s` (a snapshot of a core of the same scenario). Targets go out
        afresh at the next step; heard times and delays are measured afresh (``heard_all``)."""
        self.p = replace(self.p, sectors=tuple(s.sectors), weights=tuple(s.initial_weights))
        self.weights = list(s.weights)
        self.excluded = set(s.excluded)
        self.plans.clear()
        for sp in s.plans:
            self.plans[sp.uav] = Plan(
                sector=sp.sector,
                waypoint=sp.waypoint,
                script=list(sp.script),
                holding=sp.holding,
                visits=sp.visits,
                operator=sp.operator,
            )
        self.conflicts.restore(
            s.conflicts, s.released_at, s.conflicts_started, s.undefined_geometry
        )
        self.rng.bit_generator.state = s.rng
        self.speeds.clear()
        self.speeds.update(s.speeds)
        if s.share is not None:
            self.share = list(s.share)
        # the geometry of the restored sector list (the operator's region, if any)
        self.strategy = self.strategy.restored(s.strategy, s.sectors)
        self.silences.restore({u: t for u, t in s.silent.items() if u in self.plans})
        self.last_now = -math.inf

    def fingerprint(self) -> tuple[object, ...]:
        """What ``snapshot`` holds, cheaply comparable: a change means a new checkpoint is due."""
        return (
            tuple(self.weights),
            tuple(self.share),
            self.p.sectors,
            frozenset(self.excluded),
            tuple(
                (u, p.sector, p.waypoint, len(p.script), p.holding, p.visits, p.operator)
                for u, p in self.plans.items()
            ),
            tuple((c.leader, c.follower, c.started) for c in self.conflicts.active),
            self.conflicts.started,
            tuple(sorted(self.silences.since)),
        )
