"""Operator requests (planner.operator): every accepted and rejected case, no network."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from patrol import wire
from patrol.harness.inprocess import InProcess
from patrol.wire import Assignment, Pose, Target, scenario
from patrol.wire.operator import (
    Exclude,
    GetStatus,
    Home,
    Include,
    OperatorEvent,
    Pause,
    Remove,
    Request,
    RequestError,
    Resume,
    SetRegion,
    SetWeights,
    decode_request,
)
from planner import operator, roulette
from planner.core import PlannerCore, params_from
from tests.strategies import unit_draw

T0 = 1.7e9  # an operator's wall-clock stamp [s]


def req(kind: type[Request], **kw: object) -> Request:
    return kind(operator="alice", stamp=T0, **kw)  # type: ignore[call-arg]


def pose(u: str, x: float, y: float, speed: float = 0.5) -> Pose:
    return Pose(stamp=0.0, uav=u, x=x, y=y, heading=0.0, speed=speed)


def paper_core() -> PlannerCore:
    sc = scenario.load("paper")
    core = PlannerCore(sc.vehicle_ids(), params_from(sc, sc.mode), sc.seed)
    core.step(0.0, {"uav1": pose("uav1", 0.2, 0.2), "uav2": pose("uav2", 5.8, 5.8)})
    return core


def visitable_sum(core: PlannerCore) -> float:
    return math.fsum(w for i, w in enumerate(core.weights) if i not in core.excluded)


def check_invariants(core: PlannerCore) -> None:
    assert abs(visitable_sum(core) - 1.0) <= 1e-9  # eq 8 over the visitable sectors
    assert all(w >= 0.0 for w in core.weights)
    assert all(core.weights[s] == 0.0 for s in core.excluded)
    assert all(p.sector not in core.excluded for p in core.plans.values())
    assert len(core.p.sectors) - len(core.excluded) >= len(core.plans)


def plan_tuple(core: PlannerCore) -> dict[str, tuple[object, ...]]:
    return {u: (p.sector, p.waypoint, p.holding, p.operator) for u, p in core.plans.items()}


def rejected(core: PlannerCore, request: Request, reason: str) -> None:
    before = (list(core.weights), set(core.excluded), core.p.sectors)
    plans = plan_tuple(core)
    rep, out = operator.apply(core, request, 1.0)
    assert not rep.accepted
    assert reason in rep.reason
    assert "\n" not in rep.reason
    assert out == []
    assert (list(core.weights), set(core.excluded), core.p.sectors) == before  # nothing changed
    assert plans == {
        u: (p.sector, p.waypoint, p.holding, p.operator) for u, p in core.plans.items()
    }


# --- status ---------------------------------------------------------------------


def test_status_reports_sectors_weights_and_uavs() -> None:
    core = paper_core()
    rep, out = operator.apply(core, req(GetStatus), 0.5)
    assert rep.accepted and out == []
    st_ = rep.state
    assert st_ is not None and st_.stamp == 0.5
    assert len(st_.sectors) == 8 and st_.excluded == []
    assert math.fsum(st_.weights) == pytest.approx(1.0, abs=1e-12)
    assert [u.uav for u in st_.uavs] == ["uav1", "uav2"]
    for u in st_.uavs:
        assert u.mode == "patrol" and u.sector is not None and u.target_mode == "transit"
    assert st_.uavs[0].position == (0.2, 0.2)


# --- set_weights ------------------------------------------------------------------


def test_set_weights_accepted_exactly_as_given() -> None:
    core = paper_core()
    w = [0.3, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
    rep, out = operator.apply(core, req(SetWeights, weights=w), 1.0)
    assert rep.accepted, rep.reason
    assert core.weights == w and out == []
    assert rep.state is not None and rep.state.weights == w


@pytest.mark.parametrize(
    ("weights", "reason"),
    [
        ([0.5, 0.5], "2 weights for 8 sectors"),
        ([-0.1, 0.3, 0.1, 0.1, 0.1, 0.2, 0.2, 0.1], "weights[0]"),
        ([math.nan, 0.3, 0.1, 0.1, 0.1, 0.2, 0.2, 0.0], "not a finite number"),
        ([math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "not a finite number"),
        ([0.125] * 7 + [0.1], "not 1"),  # sums to 0.975: rejected, never renormalised
        ([0.125] * 7 + [0.125 + 2e-9], "not 1"),
    ],
)
def test_set_weights_rejected(weights: list[float], reason: str) -> None:
    rejected(paper_core(), req(SetWeights, weights=weights), reason)


def test_set_weights_within_1e9_accepted() -> None:
    core = paper_core()
    rep, _ = operator.apply(core, req(SetWeights, weights=[0.125] * 7 + [0.125 + 5e-10]), 1.0)
    assert rep.accepted


def test_set_weights_must_leave_excluded_sectors_at_zero() -> None:
    core = paper_core()
    free = next(s for s in range(8) if s not in {p.sector for p in core.plans.values()})
    assert operator.apply(core, req(Exclude, sector=free), 1.0)[0].accepted
    rejected(core, req(SetWeights, weights=[0.125] * 8), f"sector {free} is excluded")
    w = [0.0 if i == free else 1.0 / 7 for i in range(8)]
    w[(free + 1) % 8] += 1.0 - math.fsum(w)
    assert operator.apply(core, req(SetWeights, weights=w), 1.0)[0].accepted


# --- exclude / include ------------------------------------------------------------


def test_exclude_spreads_weight_equally_over_remaining_sectors() -> None:
    core = paper_core()
    busy = {p.sector for p in core.plans.values()}
    s = next(i for i in range(8) if i not in busy)
    before = list(core.weights)
    rep, out = operator.apply(core, req(Exclude, sector=s), 1.0)
    assert rep.accepted, rep.reason
    assert out == []  # nobody was assigned s
    assert core.weights[s] == 0.0  # eq 6
    for i in range(8):
        if i != s:
            assert core.weights[i] == pytest.approx(before[i] + before[s] / 7, abs=1e-15)  # eq 5
    assert core.excluded == {s} and rep.state is not None and rep.state.excluded == [s]
    check_invariants(core)


def test_exclude_assigned_sector_reassigns_the_uav_at_once() -> None:
    core = paper_core()
    s = core.plans["uav1"].sector
    assert s is not None
    rep, out = operator.apply(core, req(Exclude, sector=s), 1.0)
    assert rep.accepted and "reassigned uav1" in rep.reason
    new = [m for m in out if isinstance(m, Assignment)]
    assert len(new) == 1 and new[0].uav == "uav1" and new[0].sector != s
    assert abs(math.fsum(new[0].weights_after) - 1.0) <= 1e-9
    assert new[0].weights_after[s] == 0.0
    targets = [m for m in out if isinstance(m, Target)]
    assert targets and targets[-1].uav == "uav1" and targets[-1].sector == new[0].sector
    check_invariants(core)


@pytest.mark.parametrize(("sector", "reason"), [(8, "sector 8 does not exist"), (99, "0-7")])
def test_exclude_unknown_sector_rejected(sector: int, reason: str) -> None:
    rejected(paper_core(), req(Exclude, sector=sector), reason)


def test_exclude_twice_and_too_many_rejected() -> None:
    core = paper_core()
    for s in range(6):
        rep, _ = operator.apply(core, req(Exclude, sector=s), 1.0)
        assert rep.accepted, rep.reason
        check_invariants(core)
    rejected(core, req(Exclude, sector=0), "already excluded")
    rejected(core, req(Exclude, sector=6), "leaves 1 visitable sectors for 2 UAVs")
    assert {p.sector for p in core.plans.values()} == {6, 7}


def test_include_returns_with_weight_zero() -> None:
    core = paper_core()
    rejected(core, req(Include, sector=3), "sector 3 is not excluded")
    rejected(core, req(Include, sector=12), "does not exist")
    assert operator.apply(core, req(Exclude, sector=3), 1.0)[0].accepted
    rep, out = operator.apply(core, req(Include, sector=3), 2.0)
    assert rep.accepted and out == []
    assert core.weights[3] == 0.0 and core.excluded == set()
    assert math.fsum(core.weights) == pytest.approx(1.0, abs=1e-12)


# --- set_region -------------------------------------------------------------------


def test_set_region_resets_weights_and_reassigns() -> None:
    core = paper_core()
    operator.apply(core, req(Exclude, sector=5), 1.0)
    sectors = [(1.0, 1.0), (1.0, 5.0), (5.0, 1.0), (5.0, 5.0)]
    rep, out = operator.apply(core, req(SetRegion, sectors=sectors), 2.0)
    assert rep.accepted, rep.reason
    assert core.p.sectors == tuple(sectors) and core.excluded == set()
    assigned = [m for m in out if isinstance(m, Assignment)]
    assert [m.uav for m in assigned] == ["uav1", "uav2"]  # id order
    assert {core.plans[u].waypoint for u in ("uav1", "uav2")} <= set(sectors)
    assert assigned[0].weights_before == [0.25] * 4  # eq 4 for the new region
    check_invariants(core)


def test_set_region_with_weights() -> None:
    core = paper_core()
    sectors = [(1.0, 1.0), (1.0, 5.0), (5.0, 5.0)]
    rep, _ = operator.apply(core, req(SetRegion, sectors=sectors, weights=[0.5, 0.25, 0.25]), 1.0)
    assert rep.accepted, rep.reason
    check_invariants(core)


@pytest.mark.parametrize(
    ("sectors", "weights", "reason"),
    [
        ([(1.0, 1.0)], None, "1 sectors for 2 UAVs"),
        ([(1.0, 1.0), (1.0, 1.0), (2.0, 2.0)], None, "sectors 0 and 1 are the same point"),
        ([(1.0, 1.0), (2.0, 2.0)], [0.5], "1 weights for 2 sectors"),
        ([(1.0, 1.0), (2.0, 2.0)], [0.7, 0.7], "not 1"),
        ([(1.0, 1.0), (2.0, 2.0)], [1.5, -0.5], "weights[1]"),
    ],
)
def test_set_region_rejected(
    sectors: list[tuple[float, float]], weights: list[float] | None, reason: str
) -> None:
    rejected(paper_core(), req(SetRegion, sectors=sectors, weights=weights), reason)


# --- pause / resume / home ----------------------------------------------------------


def test_pause_holds_in_place_and_resume_continues() -> None:
    core = paper_core()
    core.step(0.1, {"uav1": pose("uav1", 0.3, 0.4), "uav2": pose("uav2", 5.7, 5.7)})
    rep, out = operator.apply(core, req(Pause, uav="uav1"), 0.2)
    assert rep.accepted, rep.reason
    hold = [m for m in out if isinstance(m, Target) and m.uav == "uav1"]
    assert hold and hold[-1].mode == "hold" and hold[-1].target == (0.3, 0.4)
    assert core.plans["uav1"].sector is None  # its sector is free for the others
    # while paused, steps keep it holding at the same point
    msgs = core.step(1.0, {"uav1": pose("uav1", 0.3, 0.4, 0.0), "uav2": pose("uav2", 5.6, 5.6)})
    assert all(m.mode == "hold" for m in msgs if isinstance(m, Target) and m.uav == "uav1")
    assert not any(isinstance(m, Assignment) and m.uav == "uav1" for m in msgs)
    rejected(core, req(Pause, uav="uav1"), "already paused")
    assert rep.state is not None and rep.state.uavs[0].mode == "paused"
    rep, out = operator.apply(core, req(Resume, uav="uav1"), 1.1)
    assert rep.accepted, rep.reason
    new = [m for m in out if isinstance(m, Assignment)]
    assert len(new) == 1 and new[0].uav == "uav1"
    assert core.plans["uav1"].operator == "" and not core.plans["uav1"].holding
    check_invariants(core)


def test_pause_resume_rejected() -> None:
    core = paper_core()
    rejected(core, req(Pause, uav="uav9"), "unknown UAV 'uav9' (known: uav1, uav2)")
    rejected(core, req(Resume, uav="uav9"), "unknown UAV")
    rejected(core, req(Resume, uav="uav1"), "neither paused nor sent home")
    sc = scenario.load("paper")
    fresh = PlannerCore(sc.vehicle_ids(), params_from(sc, sc.mode), sc.seed)  # no pose yet
    rejected(fresh, req(Pause, uav="uav1"), "no known position")


def test_remove_frees_a_silent_uavs_sector_and_tells_the_onboards() -> None:
    core = paper_core()
    rejected(core, req(Remove, uav="uav1"), "not silent")  # heard: land it first
    reserved = core.plans["uav1"].sector
    core.silence("uav1", 0.1)  # its onboard's token went
    # its own telemetry still shows it (fresh at t = 1, when `rejected` asks): not gone
    p1 = Pose(stamp=0.9, uav="uav1", x=0.2, y=0.2, heading=0.0, speed=0.0)
    core.step(0.9, {"uav1": p1, "uav2": pose("uav2", 5.8, 5.8)})
    rejected(core, req(Remove, uav="uav1"), "not gone")
    for verb in (Pause, Resume, Home):  # a silent UAV is not re-assigned
        rejected(core, req(verb, uav="uav1"), "is silent")
    rep, _ = operator.apply(core, req(GetStatus), 0.2)
    assert rep.state is not None and rep.state.uavs[0].mode == "silent"
    rep, out = operator.apply(core, req(Remove, uav="uav1"), 5.0)  # no pose of it for 5 s
    assert rep.accepted, rep.reason
    assert "uav1" not in core.plans and core.silent == {}
    gone = [m for m in out if isinstance(m, wire.Removed)]
    assert gone == [wire.Removed(stamp=5.0, uav="uav1", operator="alice")]
    # its sector may be drawn again
    assert reserved not in [p.sector for p in core.plans.values()] or reserved is None
    check_invariants(core)


def test_home_flies_to_start_then_holds_until_resumed() -> None:
    core = paper_core()
    core.step(0.1, {"uav1": pose("uav1", 1.0, 1.0), "uav2": pose("uav2", 5.7, 5.7)})
    rep, out = operator.apply(core, req(Home, uav="uav1"), 0.2)
    assert rep.accepted, rep.reason
    go = [m for m in out if isinstance(m, Target) and m.uav == "uav1"]
    assert go and go[-1].target == (0.2, 0.2) and go[-1].mode == "transit"
    assert rep.state is not None and rep.state.uavs[0].mode == "homing"
    msgs = core.step(5.0, {"uav1": pose("uav1", 0.2, 0.2), "uav2": pose("uav2", 5.6, 5.6)})
    held = [m for m in msgs if isinstance(m, Target) and m.uav == "uav1"]
    assert held and held[-1].mode == "hold" and held[-1].target == (0.2, 0.2)
    assert operator.state(core, 5.0).uavs[0].mode == "home"
    msgs = core.step(9.0, {"uav1": pose("uav1", 0.2, 0.2, 0.0), "uav2": pose("uav2", 5.5, 5.5)})
    assert not any(isinstance(m, Assignment) and m.uav == "uav1" for m in msgs)
    rep, out = operator.apply(core, req(Resume, uav="uav1"), 9.1)
    assert rep.accepted and any(isinstance(m, Assignment) and m.uav == "uav1" for m in out)


def test_home_rejected() -> None:
    core = paper_core()
    rejected(core, req(Home, uav="ghost"), "unknown UAV")
    sc = scenario.load("paper")
    p = dataclasses.replace(params_from(sc, sc.mode), starts={})  # no start positions known
    nostart = PlannerCore(["uav1", "uav2"], p, 1)
    rejected(nostart, req(Home, uav="uav1"), "no start position")


# --- decoding at the edge -----------------------------------------------------------


def test_requests_round_trip_and_bad_payloads_are_one_line_errors() -> None:
    r = req(SetWeights, weights=[0.5, 0.5])
    assert decode_request(wire.encode(r)) == r
    for bad, reason in [
        (b"{", "malformed"),
        (b'{"op": "launch", "operator": "a", "stamp": 1}', "invalid request"),
        (b'{"op": "exclude", "operator": "a", "stamp": 1, "sector": -1}', ">= 0"),
        (b'{"op": "pause", "operator": "", "stamp": 1, "uav": "uav1"}', "length"),
    ]:
        with pytest.raises(RequestError, match=reason):
            decode_request(bad)


def test_operator_event_is_in_the_log_contract() -> None:
    assert wire.type_of_key(wire.OPERATOR_LOG_KEY) is OperatorEvent
    core = paper_core()
    request = req(Exclude, sector=2)
    rep, _ = operator.apply(core, request, 1.0)
    ev = OperatorEvent(stamp=1.0, operator="alice", querier="abc", request=request, reply=rep)
    assert wire.decode(wire.OPERATOR_LOG_KEY, wire.encode(ev)) == ev
    assert wire.json_schema(OperatorEvent)["type"] == "object"


# --- patrol with exclusion (planner.patrol) ------------------------------------------


def test_patrol_functions_unchanged_without_exclusion() -> None:
    w = [0.1, 0.2, 0.3, 0.4]
    assert roulette.update(w, 2) == roulette.update(w, 2, frozenset())
    assert roulette.eligible_for(4, 1, [2]) == roulette.eligible_for(4, 1, [2], set())
    assert roulette.eligible_for(2, 0, [1], set()) == [False, True]


def test_excluded_sector_never_eligible_even_in_fallback() -> None:
    # visitable {0, 1}; own 0, other 1 -> fallback to the other's sector, never 2 or 3
    assert roulette.eligible_for(4, 0, [1], {2, 3}) == [False, True, False, False]
    assert roulette.eligible_for(3, 0, [None], {1, 2}) == [True, False, False]
    assert roulette.update([0.0, 1.0, 0.0], 1, {2}) == [1.0, 0.0, 0.0]
    assert roulette.update([1.0, 0.0], 0, {1}) == [1.0, 0.0]


@settings(max_examples=80, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.tuples(st.sampled_from(["exclude", "include"]), st.integers(0, 7)),
            st.tuples(
                st.sampled_from(["pause", "resume", "home"]), st.sampled_from(["uav1", "uav2"])
            ),
            st.tuples(st.just("draw"), unit_draw),
        ),
        max_size=40,
    )
)
def test_invariants_hold_under_any_request_sequence(ops: list[tuple[str, object]]) -> None:
    core = paper_core()
    t = 1.0
    kinds: dict[str, type[Request]] = {
        "exclude": Exclude,
        "include": Include,
        "pause": Pause,
        "resume": Resume,
        "home": Home,
    }
    for kind, arg in ops:
        t += 0.1
        if kind == "draw":  # a UAV on patrol reaches its waypoint
            u = "uav1" if float(arg) < 0.5 else "uav2"  # type: ignore[arg-type]
            if core.plans[u].operator:
                continue
            out = core.redirect(u, t)
        elif kind in ("exclude", "include"):
            _, out = operator.apply(core, req(kinds[kind], sector=arg), t)
        else:
            _, out = operator.apply(core, req(kinds[kind], uav=arg), t)
        for m in out:
            if isinstance(m, Assignment):
                assert m.sector not in core.excluded
                assert abs(math.fsum(m.weights_after) - 1.0) <= 1e-9
        check_invariants(core)
        for u, plan in core.plans.items():
            mode = operator.uav_mode(core, u)
            assert (plan.sector is None) == (mode != "patrol")


# --- a patrol in which the operator excludes a sector mid-way ------------------------


class _Assignments:
    """A log (InProcess's LogSink) that keeps the planner's assignments of every tick."""

    def __init__(self, log: list[Assignment]) -> None:
        self.log = log

    def write(self, key: str, msg: msgspec.Struct, stamp: float | None = None) -> None:
        if isinstance(msg, Assignment):
            self.log.append(msg)

    def write_all(self, keys: Sequence[str], msgs: Sequence[msgspec.Struct], stamp: float) -> None:
        pass


def test_excluded_mid_patrol_is_never_assigned_until_included() -> None:
    sc = scenario.load("paper")
    log: list[Assignment] = []
    proc = InProcess(sc, log=_Assignments(log))

    def operate(request: Request) -> None:
        rep, out = operator.apply(proc.planner, request, proc.now)
        assert rep.accepted, rep.reason
        for m in out:
            if isinstance(m, Target):
                proc.onboard[m.uav].on_target(m, proc.now)
            if isinstance(m, Assignment):
                log.append(m)

    while proc.now < 60.0:
        proc.tick()
    assert {a.sector for a in log} == set(range(8))  # every sector visited before
    operate(req(Exclude, sector=3))
    n_before = len(log)
    while proc.now < 400.0:
        proc.tick()
    after = log[n_before:]
    assert len(after) >= 40
    assert all(a.sector != 3 for a in after)
    assert {a.sector for a in after} == set(range(8)) - {3}  # the others are still covered
    for a in after:
        assert a.weights_after[3] == 0.0 and abs(math.fsum(a.weights_after) - 1.0) <= 1e-9
    operate(req(Include, sector=3))
    n_inc = len(log)
    while proc.now < 600.0:
        proc.tick()
    assert 3 in {a.sector for a in log[n_inc:]}  # visitable again
    assert proc.stats.min_sep > sc.d_collision
