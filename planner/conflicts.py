"""The planner's active conflicts: detection, leader and follower, release (eqs 23-31).

Theory of operation
-------------------
A conflict is a pair of UAVs whose paths to their waypoints may bring them within r_a.
``detect`` tests a pair; ``start`` records it, ``release`` ends it (with a cool-down,
``released_at``); ``step`` is the planner step's deconfliction phase:

1. every conflict of a UAV that got a new waypoint this step is released first, so
   two UAVs that both got one are checked once, not started, released and started
   again;
2. while pairwise deconfliction is on (``pairwise``: a rule other than NONE and at
   most ``pairwise_max`` UAVs live) each new waypoint is checked against every other
   UAV (``deconflict``), as the paper does;
3. active conflicts are checked for release (``check_releases``);
4. HARDENED, pairwise: every conflict-free pair is re-checked every step
   (``monitor``), except in its release cool-down, so roles cannot flap.

The rules (``PlannerParams.deconfliction``, planner.deconfliction for the geometry):

``PAPER``: the phantom paths' intersection (eqs 23-28) is the conflict; the UAV nearer
  it leads (eq 29); the follower flies to the aft tangent point of the leader's r_a
  circle (eqs 30-31) until it has crossed the leader's path or the leader has passed
  the intersection (after eq 31). Undefined geometry (eqs 23-26 at r == r_wp, eq 31
  inside r_a) is counted in ``undefined_geometry``.
``HARDENED``: the conflict is a closest point of approach below r_a of straight flight
  at the UAVs' speeds; a hovering UAV (holding, or silent: planner.silence) leads; the
  follower's tangent point is clamped and kept right, then passed through a
  velocity-obstacle filter (``follower_target``). A follower of a hovering leader
  detours round the leader's r_a circle towards its own goal (eqs 30-31 on the goal's
  side, planner.deconfliction.detour_point): without this the paper's release tests
  never fire for a leader that does not move. Release also on ``conflict_timeout``,
  and only once straight flight to both waypoints keeps r_a.
``NONE``: no conflicts.

``quiet_until`` gives the batch harness the time before which the monitor and the
cool-downs provably change nothing (PlannerCore.quiet_until, whose other rules are the
arrivals').

Reads the planner's plans (waypoints, holds), nominal speeds and silences: the same
dicts the planner core updates. Times [s] of sim time, positions [m].
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Final

import msgspec

from patrol.geometry import QUIET_MARGIN, Vec, first_within
from patrol.wire import Conflict, Pose
from planner import deconfliction as dc
from planner.params import Deconfliction, PlannerParams
from planner.state import Plan, SavedConflict

# math's functions bound once, as patrol.geometry binds hypot (why: there)
_hypot: Final = math.hypot
_atan2: Final = math.atan2

# a mover (id, position, waypoint, velocity [m/s], V [m/s]) and a hovering UAV (id,
# position), as PlannerCore.quiet_until sees them
Mover = tuple[str, Vec, Vec, Vec, float]
Hover = tuple[str, Vec]


@dataclass(slots=True)
class ActiveConflict:
    leader: str
    follower: str
    r_int: Vec  # intersection (or CPA midpoint) [m]
    kind: str  # intersection | cpa
    started: float
    r_l0: Vec  # leader position at the start [m]
    r_f0: Vec  # follower position at the start [m]
    wp_l: Vec  # leader waypoint at the start [m]


_NO_CONFLICTS: Mapping[str, ActiveConflict] = {}  # read only: by_follower with none active


class Conflicts:
    """The active conflicts and release cool-downs of one planner (module docstring)."""

    def __init__(
        self,
        p: PlannerParams,
        plans: Mapping[str, Plan],
        speeds: Mapping[str, float],
        silent: Mapping[str, float],
    ) -> None:
        self.enabled = p.deconfliction is not Deconfliction.NONE
        self.paper = p.deconfliction is Deconfliction.PAPER
        self.hardened = p.deconfliction is Deconfliction.HARDENED
        self.r_a = p.r_a
        self.pairwise_max = p.pairwise_max
        self.conflict_timeout = p.conflict_timeout
        self.release_cooldown = p.release_cooldown
        self.plans = plans
        self.speeds = speeds
        self.silent = silent
        self.active: list[ActiveConflict] = []
        self.released_at: dict[tuple[str, str], float] = {}  # sorted pair -> release time
        self.started = 0  # conflicts started
        self.undefined_geometry = 0  # times a paper formula had no value

    # --- the phase decision -------------------------------------------------------
    def pairwise(self, n_live: int) -> bool:
        """Pairwise deconfliction on, for ``n_live`` live UAVs (PlannerParams.pairwise_max)."""
        return self.enabled and n_live <= self.pairwise_max

    # --- the planner step's deconfliction phase ------------------------------------
    def step(
        self,
        now: float,
        live: Sequence[str],
        pos: Mapping[str, Vec],
        fresh: Sequence[str],
    ) -> list[msgspec.Struct]:
        """Releases and starts at ``now`` (module docstring, steps 1-4); ``fresh``: the UAVs
        with a new waypoint this step, ``live`` in id order, ``pos`` their positions."""
        out: list[msgspec.Struct] = []
        pairwise = self.pairwise(len(live))
        if fresh and self.active:
            for c in [c for c in self.active if c.leader in fresh or c.follower in fresh]:
                out.append(self.release(c, now, "new waypoint"))
        if pairwise:
            for u in fresh:
                out.extend(self.deconflict(u, live, pos, now))
        if self.enabled:
            if self.active:
                out.extend(self.check_releases(now, pos))
            if pairwise and self.hardened:
                out.extend(self.monitor(now, live, pos))
        return out

    # --- what the deconfliction assumes of a UAV ------------------------------------
    def hovers(self, u: str) -> bool:
        """Holding (script end, operator) or silent: a hovering UAV to the deconfliction."""
        return self.plans[u].holding or (bool(self.silent) and u in self.silent)

    def speed(self, u: str) -> float:
        """[m/s] the speed straight flight is assumed at: 0 for a hovering UAV."""
        if self.hovers(u):
            return 0.0
        return self.speeds.get(u, 0.0)

    # --- detection --------------------------------------------------------------------
    def deconflict(
        self, u: str, live: Sequence[str], pos: Mapping[str, Vec], now: float
    ) -> list[msgspec.Struct]:
        """Eqs 23-29 at a new waypoint of u, against every other UAV."""
        out: list[msgspec.Struct] = []
        for v in live:
            if v == u or self.in_conflict(u, v):
                continue
            c = self.detect(u, v, pos, now)
            if c is not None:
                out.append(self.start(c, now))
        return out

    def detect(self, u: str, v: str, pos: Mapping[str, Vec], now: float) -> ActiveConflict | None:
        """The conflict of u and v at ``now``, or None (PAPER: eqs 23-29; HARDENED: CPA)."""
        a, b = (u, v) if u <= v else (v, u)  # sorted
        wa, wb = self.plans[a].waypoint, self.plans[b].waypoint
        if wa is None or wb is None:
            return None
        ra, rb = pos[a], pos[b]
        r_int: Vec | None
        r_a = self.r_a
        if self.paper:
            r_int = dc.intersect(ra, wa, rb, wb, r_a)
            if dc.phantom(ra, wa, r_a) is None or dc.phantom(rb, wb, r_a) is None:
                self.undefined_geometry += 1  # eqs 23-26 divide by ||r_wp - r|| = 0
            if r_int is None:
                return None
            kind = "intersection"
            leader, follower = dc.choose_leader((a, b), (ra, rb), r_int, tie_tol=0.0)
        else:
            sa, sb = self.speed(a), self.speed(b)
            apr = dc.straight_cpa(ra, wa, sa, rb, wb, sb, r_a)
            if apr.sep >= r_a:
                return None
            r_int = dc.intersect(ra, wa, rb, wb, r_a)  # only once in conflict (hot path)
            if r_int is None:
                r_int = ((apr.p1[0] + apr.p2[0]) / 2.0, (apr.p1[1] + apr.p2[1]) / 2.0)
                kind = "cpa"
            else:
                kind = "intersection"
            if sa == 0.0 or sb == 0.0:
                # a hovering UAV cannot be asked to pass behind anything: it leads
                leader, follower = (a, b) if sa == 0.0 else (b, a)
            else:
                leader, follower = dc.choose_leader((a, b), (ra, rb), r_int, tie_tol=1e-6)
        wl = self.plans[leader].waypoint
        assert wl is not None
        return ActiveConflict(leader, follower, r_int, kind, now, pos[leader], pos[follower], wl)

    def in_conflict(self, u: str, v: str) -> bool:
        return any({c.leader, c.follower} == {u, v} for c in self.active)

    def monitor(
        self, now: float, live: Sequence[str], pos: Mapping[str, Vec]
    ) -> list[msgspec.Struct]:
        """HARDENED: re-check conflict-free pairs every step (the paper checks only at new
        waypoints), a pair in its release cool-down aside."""
        out: list[msgspec.Struct] = []
        conflicts = self.active
        following = {c.follower for c in conflicts}
        released_at = self.released_at
        cooldown = self.release_cooldown
        for i, a in enumerate(live):
            for b in live[i + 1 :]:
                if a in following or b in following or (conflicts and self.in_conflict(a, b)):
                    continue
                if released_at and now - released_at.get((a, b), -math.inf) < cooldown:
                    continue
                c = self.detect(a, b, pos, now)
                if c is not None:
                    out.append(self.start(c, now))
                    following.add(c.follower)
        return out

    # --- start and release -------------------------------------------------------------
    def start(self, c: ActiveConflict, now: float) -> Conflict:
        self.active.append(c)
        self.started += 1
        return Conflict(
            stamp=now,
            leader=c.leader,
            follower=c.follower,
            intersection=c.r_int,
            event="start",
            kind=c.kind,
        )

    def release(self, c: ActiveConflict, now: float, reason: str) -> Conflict:
        """End ``c`` at ``now`` (NaN: the UAV left; no cool-down, stamped at its start)."""
        self.active.remove(c)
        if not math.isnan(now):
            self.released_at[tuple(sorted((c.leader, c.follower)))] = now  # type: ignore[index]
        return Conflict(
            stamp=now if not math.isnan(now) else c.started,
            leader=c.leader,
            follower=c.follower,
            intersection=c.r_int,
            event="release",
            kind=c.kind,
            reason=reason,
        )

    def release_all(self, u: str, now: float, reason: str) -> list[msgspec.Struct]:
        """Release every conflict of ``u``, in start order."""
        return [self.release(c, now, reason) for c in self.of(u)]

    def of(self, u: str) -> list[ActiveConflict]:
        return [c for c in self.active if u in (c.leader, c.follower)]

    def check_releases(self, now: float, pos: Mapping[str, Vec]) -> list[msgspec.Struct]:
        """The release tests after eq 31 (crossed path, leader passed), and HARDENED's."""
        out: list[msgspec.Struct] = []
        for c in list(self.active):
            if c.leader not in pos or c.follower not in pos:
                continue
            r_l, r_f = pos[c.leader], pos[c.follower]
            d = (c.wp_l[0] - c.r_l0[0], c.wp_l[1] - c.r_l0[1])
            crossed = dc.crossed_path(c.r_l0, c.wp_l, c.r_f0, r_f)
            passed = dc.passed_point(r_l, d, c.r_int)
            if self.paper:
                if crossed or passed:
                    out.append(self.release(c, now, "crossed path" if crossed else "leader passed"))
                continue
            if now - c.started > self.conflict_timeout:
                out.append(self.release(c, now, "timeout"))
                continue
            hovering = self.hovers(c.leader)  # no path to cross, no point to pass
            if not (crossed or passed or hovering):
                continue
            wf = self.plans[c.follower].waypoint
            wl = self.plans[c.leader].waypoint
            assert wf is not None and wl is not None
            apr = dc.straight_cpa(
                r_f, wf, self.speed(c.follower), r_l, wl, self.speed(c.leader), self.r_a
            )
            if apr.sep >= self.r_a:
                why = "crossed path" if crossed else "leader passed" if passed else "path clear"
                out.append(self.release(c, now, why))
        return out

    # --- the follower's target ---------------------------------------------------------
    def by_follower(self) -> Mapping[str, ActiveConflict]:
        return {c.follower: c for c in self.active} if self.active else _NO_CONFLICTS

    def follower_target(
        self, c: ActiveConflict, pos: Mapping[str, Vec], poses: Mapping[str, Pose]
    ) -> Vec:
        """[m] where ``c``'s follower yields to: eq 30's tangent point (module docstring)."""
        r_l, r_f = pos[c.leader], pos[c.follower]
        wl = self.plans[c.leader].waypoint
        assert wl is not None
        r_a = self.r_a
        if self.paper:
            tp = dc.tangent_point(r_l, wl, r_f, r_a, clamp=False, keep_right=False)
            if tp is None:  # eq 31 undefined inside r_a: fly on to the waypoint
                self.undefined_geometry += 1
                wf = self.plans[c.follower].waypoint
                assert wf is not None
                return wf
            return tp
        if self.hovers(c.leader):  # hovering leader: walk round its r_a circle
            wf = self.plans[c.follower].waypoint
            assert wf is not None
            return dc.detour_point(r_l, r_f, wf, r_a)
        tp = dc.tangent_point(r_l, wl, r_f, r_a, clamp=True, keep_right=True)
        assert tp is not None
        lp = poses[c.leader]
        v_l = (lp.speed * math.cos(lp.heading), lp.speed * math.sin(lp.heading))
        s_f = self.speeds.get(c.follower, 0.0)
        if s_f <= 0.0:
            return tp
        desired = _atan2(tp[1] - r_f[1], tp[0] - r_f[0])
        horizon = 3.0 * r_a / s_f  # [s] three r_a of the follower's flight
        psi = dc.safe_heading(r_f, s_f, desired, r_l, v_l, r_a, horizon)
        if psi == desired:
            return tp
        return (r_f[0] + r_a * math.cos(psi), r_f[1] + r_a * math.sin(psi))

    # --- quiet stretches (the batch harness's fast-forward) --------------------------
    def quiet_until(
        self, now: float, movers: Sequence[Mover], hovering: Sequence[Hover], until: float
    ) -> float:
        """HARDENED: ``until``, or earlier if the monitor or a cool-down may act before it.

        A pair of movers whose straight-flight CPA is >= r_a now stays so until an arrival
        (the CPA horizon ends at the first arrival plus r_a / V, a fixed time, so later
        checks see a sub-interval): not quiet otherwise. A mover and a hovering UAV are
        checked over a rolling horizon of r_a / V, which first fires r_a / V before the
        mover comes within r_a of it. Two hovering UAVs within r_a: not quiet. A release
        cool-down that ends lets a pair be detected again.
        """
        r_a = self.r_a
        for i, (_a, ra, wa, va, sa) in enumerate(movers):
            for _b, rb, wb, _vb, sb in movers[i + 1 :]:
                if dc.straight_cpa(ra, wa, sa, rb, wb, sb, r_a).sep < r_a + QUIET_MARGIN:
                    return now
            for _b, rb in hovering:
                d = (rb[0] - ra[0], rb[1] - ra[1])
                t = first_within(d, (-va[0], -va[1]), r_a + QUIET_MARGIN)
                until = min(until, now + t - r_a / sa)
        for i, (_a, ra) in enumerate(hovering):
            for _b, rb in hovering[i + 1 :]:
                if _hypot(rb[0] - ra[0], rb[1] - ra[1]) < r_a + QUIET_MARGIN:
                    return now
        for t_release in self.released_at.values():
            if now - t_release < self.release_cooldown:
                until = min(until, t_release + self.release_cooldown)
        return until

    # --- time and snapshots ------------------------------------------------------------
    def rebase(self, now: float) -> None:
        """Time went back to ``now``: cool-downs and timeouts cannot wait for a later time."""
        for pair, t in self.released_at.items():
            self.released_at[pair] = min(t, now)
        for c in self.active:
            c.started = min(c.started, now)

    def saved(self) -> tuple[SavedConflict, ...]:
        return tuple(
            SavedConflict(c.leader, c.follower, c.r_int, c.kind, c.started, c.r_l0, c.r_f0, c.wp_l)
            for c in self.active
        )

    def restore(
        self,
        active: Sequence[SavedConflict],
        released_at: Sequence[tuple[str, str, float]],
        started: int,
        undefined_geometry: int,
    ) -> None:
        self.active = [
            ActiveConflict(c.leader, c.follower, c.r_int, c.kind, c.started, c.r_l0, c.r_f0, c.wp_l)
            for c in active
        ]
        self.released_at = {(a, b): t for a, b, t in released_at}
        self.started = started
        self.undefined_geometry = undefined_geometry
