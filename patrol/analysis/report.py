"""``patrol report LOG``: what happened in a run, computed from its MCAP log alone.

Pure analysis of a :class:`patrol.reader.Log` (no clock, no I/O) into a
msgspec :class:`Report`; the CLI handler and :func:`print_report` are the
shell. Works on logs of ``patrol simulate`` and of the distributed system.

Definitions (times are sim time [s], distances [m]):

- *separation*: the distance between two UAVs at one sample time. Positions
  come from the sim's vehicle states (``patrol/sim/{uav}/state``) when the log
  has them, otherwise from the pose broadcasts (``patrol/uav/{uav}/pose``).
  At every distinct stamp the latest position of each UAV is used, so a log
  whose UAVs publish at the same stamps (``patrol simulate``, the sim) gives
  the exact separation; others are off by at most one publishing period.
- *time below r*: sum of the sample intervals that start with the minimum
  pair separation < r (left Riemann sum; the last sample adds nothing).
- *emergency activation*: a status that enters mode ``emergency`` (the first
  status of a UAV counts if it is already an emergency).
- *conflict*: a planner ``Conflict`` start, paired with the next release of
  the same leader/follower pair; one still open at the end has no release.
- *visit*: a UAV's waypoint is its latest non-yield planner ``Target`` point.
  A waypoint counts as visited when the planner replaces it (it does so only
  on arrival) or, for the last one, when the UAV comes within the scenario's
  waypoint tolerance of it. Sector visits are the visits of sector waypoints.
- *revisit gap*: the time between successive visits of one sector (by any
  UAV), pooled over sectors; p99 uses linear interpolation.
- *idle time*: time spent in mode ``hold`` per UAV, from the statuses (a mode
  lasts until the UAV's next status, the last one until the end of the log).
- *patrol*: whether the patrol defends the base (idleness, intruder capture,
  decision entropy over pose samples in [warmup, end]), defined in
  patrol.analysis.defense.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Final

import msgspec

from patrol import wire
from patrol.analysis import defense
from patrol.analysis.series import Series, Vec, series
from patrol.analysis.stats import percentile
from patrol.errors import UserError
from patrol.log import contract, reader
from patrol.log.reader import Log, LogError
from patrol.wire.operator import OperatorEvent
from patrol.wire.scenario import LogScenario

# --- the report ---------------------------------------------------------------


class ConflictEpisode(msgspec.Struct, kw_only=True):
    leader: str
    follower: str
    kind: str
    start: float  # [s]
    release: float | None  # [s]; None: still open at the end of the log
    reason: str  # why it was released ("crossed path", "leader passed", "timeout", ...)
    duration: float  # [s] (to the end of the log if still open)
    intersection: tuple[float, float]  # [m]


class EmergencyEpisode(msgspec.Struct, kw_only=True):
    uav: str
    start: float  # [s]
    end: float | None  # [s] the next non-emergency status; None: still in emergency
    reason: str


class UavSummary(msgspec.Struct, kw_only=True):
    waypoints_visited: int
    sector_visits: int
    emergency_activations: int
    idle_time: float  # [s] in mode hold
    time_in_mode: dict[str, float]  # [s] per mode
    path_length: float  # [m] along the logged positions


class Report(msgspec.Struct, kw_only=True):
    log: str
    scenario: str
    mode: str
    seed: int
    uavs: list[str]
    start: float  # [s] first message
    end: float  # [s] last message
    duration: float  # [s]
    r_s: float
    r_a: float
    d_collision: float
    position_source: str  # topic pattern the separation comes from
    min_separation: float | None  # [m]; None with fewer than two UAVs
    min_separation_time: float | None  # [s]
    min_separation_pair: list[str] | None
    time_below_r_s: float  # [s]
    time_below_r_a: float  # [s]
    time_below_d_collision: float  # [s]
    emergency_activations: int  # summed over UAVs
    emergencies: list[EmergencyEpisode]
    conflicts_started: int
    conflicts: list[ConflictEpisode]
    conflict_releases: dict[str, int]  # reason -> count ("open" for unreleased)
    assignments: int
    waypoints_visited: dict[str, int]
    visits_per_sector: list[int]
    revisit_gaps: int  # number of gaps measured
    revisit_gap_mean: float | None  # [s]
    revisit_gap_p99: float | None  # [s]
    revisit_gap_max: float | None  # [s]
    idle_time: dict[str, float]  # [s] per UAV
    per_uav: dict[str, UavSummary]
    bad_records: int  # records that failed to decode
    strategy: str = "paper"  # how the planner drew sectors (planner.strategies)
    detection_radius: float = 1.0  # rho [m]: a sector is seen within it (default r_a)
    warmup: float = defense.WARMUP  # [s] the patrol figures start here
    taus: list[float] = []  # [s] the capture figures' attack durations
    patrol: dict[str, float | None] = {}  # patrol.analysis.defense.figures
    # what the log says it lacks (a recorder's stall, chunks recover left out)
    missing: list[reader.Missing] = []
    # how the log breaks the contract so that the figures are not the flight's (a UAV's
    # channel carrying another UAV's messages: patrol.log.contract)
    contract: list[str] = []


def require_contract(log: Log, path: str | Path = "log") -> None:
    """Raise LogError unless the log has pose records of the contract."""
    if not any(isinstance(r.msg, wire.Pose) for r in log.records):
        raise LogError(
            f"{path}: no channels of the log contract (no {wire.PREFIX}/uav/*/pose or "
            f"{wire.PREFIX}/sim/*/state messages); not a patrol run log"
        )


def _time_below(times: Sequence[float], values: Sequence[float], limit: float) -> float:
    total = 0.0
    for i in range(len(times) - 1):
        if values[i] < limit:
            total += times[i + 1] - times[i]
    return total


def _visits(s: Series, tolerance: float) -> tuple[dict[str, int], list[tuple[float, int, str]]]:
    """Waypoints visited per UAV and the sector visits (t, sector, uav), in time order."""
    visited: dict[str, int] = {}
    sector_visits: list[tuple[float, int, str]] = []
    for u in s.uavs:
        changes = s.waypoint_changes.get(u, [])
        n = 0
        for i, (_t, _wp, sector) in enumerate(changes):
            if i + 1 < len(changes):
                t_visit: float | None = changes[i + 1][0]
            else:
                t_visit = _arrival(s, u, changes[i], tolerance)
            if t_visit is None:
                continue
            n += 1
            if sector is not None:
                sector_visits.append((t_visit, sector, u))
        visited[u] = n
    sector_visits.sort()
    return visited, sector_visits


def _arrival(
    s: Series, u: str, change: tuple[float, Vec, int | None], tolerance: float
) -> float | None:
    t0, wp, _sector = change
    for t, p in zip(s.times, s.positions[u], strict=True):
        if t >= t0 and p is not None and math.hypot(p[0] - wp[0], p[1] - wp[1]) <= tolerance:
            return t
    return None


def patrol_figures(
    log: Log,
    s: Series,
    sc: LogScenario,
    warmup: float = defense.WARMUP,
    taus: Sequence[float] = defense.TAUS,
) -> dict[str, float | None]:
    """The ``patrol`` object: defense figures of the log's pose samples and draws."""
    sectors = [(float(p[0]), float(p[1])) for p in sc.sectors()]
    rho = sc.rho
    events = [r.msg for r in log.records if isinstance(r.msg, (wire.Assignment, OperatorEvent))]
    return defense.figures(
        s.times,
        s.positions,
        sectors,
        rho,
        defense.draw_distributions(events, warmup),
        warmup,
        taus,
    )


def _min_separation(s: Series) -> tuple[float | None, float | None, list[str] | None]:
    """(minimum separation [m], its time [s], its pair), or Nones with no finite sample."""
    finite = [(d, i) for i, d in enumerate(s.separation) if math.isfinite(d)]
    if not finite:
        return None, None, None
    d_min, i_min = min(finite)
    pair = s.min_pair[i_min]
    return d_min, s.times[i_min], list(pair) if pair is not None else None


def _statuses(log: Log, uavs: list[str]) -> dict[str, list[wire.Status]]:
    """Each UAV's statuses in log order: the series' UAVs first, then any others."""
    statuses: dict[str, list[wire.Status]] = {u: [] for u in uavs}
    for r in log.records:
        if isinstance(r.msg, wire.Status):
            statuses.setdefault(r.msg.uav, []).append(r.msg)
    return statuses


# [s] how long a status vouches for its mode: an onboard re-sends its status at least
# once a second (onboard.core.STATUS_PERIOD), so past this the log does not know the mode
# (the statuses were lost or came too late to be recorded: a stalled link), and the time
# counts in no mode rather than in the last one heard
STATUS_VOUCHES: Final = 3.0


def _modes(
    u: str, seq: list[wire.Status], t_end: float
) -> tuple[dict[str, float], list[EmergencyEpisode]]:
    """One UAV's time in each mode [s] and its emergency episodes, from its statuses: each
    status's mode until the next status, for at most STATUS_VOUCHES."""
    modes = dict.fromkeys(wire.MODES, 0.0)
    episodes: list[EmergencyEpisode] = []
    open_ep: EmergencyEpisode | None = None
    for i, st in enumerate(seq):
        t_next = float(seq[i + 1].stamp) if i + 1 < len(seq) else t_end
        span = min(t_next - float(st.stamp), STATUS_VOUCHES)
        modes[st.mode] = modes.get(st.mode, 0.0) + max(0.0, span)
        if st.mode == "emergency" and open_ep is None:
            open_ep = EmergencyEpisode(uav=u, start=float(st.stamp), end=None, reason=st.reason)
            episodes.append(open_ep)
        elif st.mode != "emergency" and open_ep is not None:
            open_ep.end = float(st.stamp)
            open_ep = None
    return modes, episodes


def _all_modes(
    uavs: list[str], statuses: dict[str, list[wire.Status]], t_end: float
) -> tuple[dict[str, dict[str, float]], list[EmergencyEpisode]]:
    """Each UAV's time in each mode [s], and every emergency episode in time order."""
    emergencies: list[EmergencyEpisode] = []
    time_in_mode: dict[str, dict[str, float]] = {}
    for u in uavs:
        time_in_mode[u], episodes = _modes(u, statuses.get(u, []), t_end)
        emergencies += episodes
    emergencies.sort(key=lambda e: (e.start, e.uav))
    return time_in_mode, emergencies


def _conflicts(log: Log, t_end: float) -> list[ConflictEpisode]:
    """The planner's conflicts, each start paired with the next release of its pair."""
    conflicts: list[ConflictEpisode] = []
    open_c: dict[tuple[str, str], ConflictEpisode] = {}
    for r in log.records:
        c = r.msg
        if not isinstance(c, wire.Conflict):
            continue
        key = (c.leader, c.follower)
        if c.event == "start":
            ep = ConflictEpisode(
                leader=c.leader,
                follower=c.follower,
                kind=c.kind,
                start=float(c.stamp),
                release=None,
                reason="open",
                duration=0.0,
                intersection=(float(c.intersection[0]), float(c.intersection[1])),
            )
            conflicts.append(ep)
            open_c[key] = ep
        else:
            ep_or_none = open_c.pop(key, None)
            if ep_or_none is not None:
                ep_or_none.release = float(c.stamp)
                ep_or_none.reason = c.reason or "released"
    for ep in conflicts:
        ep.duration = (ep.release if ep.release is not None else t_end) - ep.start
    return conflicts


def _releases(conflicts: list[ConflictEpisode]) -> dict[str, int]:
    """Conflicts per release reason ("open" for one not released)."""
    releases: dict[str, int] = {}
    for ep in conflicts:
        releases[ep.reason] = releases.get(ep.reason, 0) + 1
    return releases


def _revisits(
    sector_visits: list[tuple[float, int, str]], n_sectors: int
) -> tuple[list[int], list[float]]:
    """Visits per sector and the revisit gaps [s] (time-ordered visits (t, sector, uav))."""
    for _t, k, _u in sector_visits:
        n_sectors = max(n_sectors, k + 1)
    per_sector = [0] * n_sectors
    last_visit: dict[int, float] = {}
    gaps: list[float] = []
    for t, k, _u in sector_visits:
        per_sector[k] += 1
        if k in last_visit:
            gaps.append(t - last_visit[k])
        last_visit[k] = t
    return per_sector, gaps


def _path_length(positions: Sequence[Vec | None]) -> float:
    """[m] along the positions, skipping missing samples."""
    path_len = 0.0
    prev: Vec | None = None
    for p in positions:
        if p is not None and prev is not None:
            path_len += math.hypot(p[0] - prev[0], p[1] - prev[1])
        if p is not None:
            prev = p
    return path_len


def analyse(
    log: Log,
    path: str | Path = "log",
    warmup: float | None = None,
    taus: Sequence[float] | None = None,
) -> Report:
    """The report of one log (pure: the log in, the report out); the patrol figures after
    `warmup` [s] for the attack durations `taus` [s], by default what the run can answer
    (defense.fit_window)."""
    require_contract(log, path)
    sc = log.scenario
    s = series(log)
    span = s.times[-1] - s.times[0] if s.times else 0.0
    warmup, taus = defense.fit_window(span, warmup, taus)
    r_s, r_a, d_col = sc.r_s, sc.r_a, sc.d_collision
    t_start = min((r.log_time for r in log.records), default=0.0)
    t_end = max((r.log_time for r in log.records), default=0.0)
    min_sep, min_time, min_pair = _min_separation(s)

    statuses = _statuses(log, s.uavs)
    uavs = s.uavs + sorted(u for u in statuses if u not in s.uavs)
    time_in_mode, emergencies = _all_modes(uavs, statuses, t_end)
    conflicts = _conflicts(log, t_end)
    visited, sector_visits = _visits(s, sc.waypoint_tolerance)
    per_sector, gaps = _revisits(sector_visits, len(sc.sectors()))
    per_uav = {
        u: UavSummary(
            waypoints_visited=visited.get(u, 0),
            sector_visits=sum(1 for _t, _k, v in sector_visits if v == u),
            emergency_activations=sum(1 for e in emergencies if e.uav == u),
            idle_time=time_in_mode[u]["hold"],
            time_in_mode=time_in_mode[u],
            path_length=_path_length(s.positions.get(u, [])),
        )
        for u in uavs
    }
    return Report(
        log=str(path),
        scenario=sc.name,
        mode=sc.mode,
        seed=sc.seed,
        uavs=uavs,
        start=t_start,
        end=t_end,
        duration=t_end - t_start,
        r_s=r_s,
        r_a=r_a,
        d_collision=d_col,
        position_source=s.source,
        min_separation=min_sep,
        min_separation_time=min_time,
        min_separation_pair=min_pair,
        time_below_r_s=_time_below(s.times, s.separation, r_s),
        time_below_r_a=_time_below(s.times, s.separation, r_a),
        time_below_d_collision=_time_below(s.times, s.separation, d_col),
        emergency_activations=len(emergencies),
        emergencies=emergencies,
        conflicts_started=len(conflicts),
        conflicts=conflicts,
        conflict_releases=_releases(conflicts),
        assignments=sum(1 for r in log.records if isinstance(r.msg, wire.Assignment)),
        waypoints_visited={u: visited.get(u, 0) for u in uavs},
        visits_per_sector=per_sector,
        revisit_gaps=len(gaps),
        revisit_gap_mean=math.fsum(gaps) / len(gaps) if gaps else None,
        revisit_gap_p99=percentile(gaps, 99.0) if gaps else None,
        revisit_gap_max=max(gaps) if gaps else None,
        idle_time={u: time_in_mode[u]["hold"] for u in uavs},
        per_uav=per_uav,
        bad_records=log.bad,
        strategy=sc.strategy,
        detection_radius=sc.rho,
        warmup=warmup,
        taus=list(taus),
        patrol=patrol_figures(log, s, sc, warmup, taus),
        missing=list(log.missing),
        contract=contract.mismatched_uavs(log),
    )


def load(path: str | Path) -> Log:
    """Read a run log, raising LogError (one line) unless it has the contract's channels."""
    log = reader.read(path)
    require_contract(log, path)
    return log


# --- text output ----------------------------------------------------------------


def _f(x: float | None, unit: str = "", digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}{unit}"


def _span(m: reader.Missing) -> str:
    """One stretch the log lacks: when, how many messages, why."""
    when = f"t={_f(m.start, '', 2)}..{_f(m.end, '', 2)} s"
    n = "" if m.messages is None else f", {m.messages} messages"
    return f"{when}{n}: {m.why}"


def format_report(rep: Report) -> str:
    lines = [
        f"log {rep.log}: scenario {rep.scenario!r}, mode {rep.mode}, seed {rep.seed}, "
        f"{len(rep.uavs)} UAVs, t = {rep.start:.1f} .. {rep.end:.1f} s",
        *[f"CONTRACT BROKEN    {p}: the figures below are not the flight's" for p in rep.contract],
        *[f"missing            {_span(m)}" for m in rep.missing],
        f"min separation     {_f(rep.min_separation, ' m')} "
        f"at t={_f(rep.min_separation_time, ' s', 1)}"
        + (f" ({' / '.join(rep.min_separation_pair)})" if rep.min_separation_pair else ""),
        f"time below r_s     {rep.time_below_r_s:.2f} s (r_s = {rep.r_s} m); below r_a "
        f"{rep.time_below_r_a:.2f} s (r_a = {rep.r_a} m); below d_collision "
        f"{rep.time_below_d_collision:.2f} s",
        f"emergencies        {rep.emergency_activations}"
        + "".join(f"\n  {e.uav} at t={e.start:.1f} s ({e.reason})" for e in rep.emergencies[:10]),
        f"conflicts          {rep.conflicts_started}"
        + (
            " (" + ", ".join(f"{k}: {v}" for k, v in sorted(rep.conflict_releases.items())) + ")"
            if rep.conflicts
            else ""
        )
        + "".join(
            f"\n  t={c.start:.1f} s leader {c.leader}, follower {c.follower} ({c.kind}): "
            + (f"released at t={c.release:.1f} s, {c.reason}" if c.release is not None else "open")
            for c in rep.conflicts[:10]
        ),
        "waypoints visited  "
        + ", ".join(f"{u}: {n}" for u, n in rep.waypoints_visited.items())
        + f"; assignments {rep.assignments}",
        f"visits per sector  {rep.visits_per_sector}",
        f"revisit gap        mean {_f(rep.revisit_gap_mean, ' s', 1)}, "
        f"p99 {_f(rep.revisit_gap_p99, ' s', 1)}, max {_f(rep.revisit_gap_max, ' s', 1)} "
        f"({rep.revisit_gaps} gaps)",
        "idle (hold)        " + ", ".join(f"{u}: {t:.1f} s" for u, t in rep.idle_time.items()),
        f"patrol             strategy {rep.strategy}, detection radius {rep.detection_radius} m, "
        f"from t={rep.warmup:g} s: idleness mean {_f(rep.patrol.get('average_idleness'), ' s', 1)}"
        f", worst {_f(rep.patrol.get('worst_idleness'), ' s', 1)}; "
        f"entropy {_f(rep.patrol.get('decision_entropy_bits'), ' bits', 2)}, "
        f"guess {_f(rep.patrol.get('guess_probability'), '', 3)}",
    ]
    caps = sorted(
        {k.rsplit("_", 1)[1] for k in rep.patrol if k.startswith("capture_random_")}, key=float
    )
    if all(rep.patrol.get("capture_random_" + t) is None for t in caps):
        caps = []  # no start time: one line says so, not a table of n/a
        lines.append(
            f"  capture            n/a: no start time in [{rep.warmup:g} s, end - tau] "
            "(a longer run, or --warmup / --taus)"
        )
    for t in caps:
        lines.append(
            f"  capture tau={t:>3} s  random {_f(rep.patrol.get('capture_random_' + t))}, "
            f"worst sector {_f(rep.patrol.get('capture_worst_sector_' + t))}; watcher "
            f"{_f(rep.patrol.get('capture_watcher_' + t))}, "
            f"worst sector {_f(rep.patrol.get('capture_watcher_worst_sector_' + t))}"
        )
    if rep.bad_records:
        lines.append(f"bad records        {rep.bad_records} failed to decode and were skipped")
    return "\n".join(lines)


def print_report(path: str | Path) -> None:
    """Read the log at `path` and print its report (what ``patrol up`` calls at the end).

    Raises LogError (one line) for a missing, non-MCAP or non-patrol file.
    """
    log = load(path)
    rep = analyse(log, path)
    print(format_report(rep))


# --- CLI --------------------------------------------------------------------------


def parse_taus(text: str) -> list[float]:
    """``--taus 10,20,30``: attack durations [s], each finite and > 0 (else UserError)."""
    try:
        taus = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"--taus: {text!r} is not a comma-separated list of numbers") from None
    if not taus or any(not math.isfinite(t) or t <= 0.0 for t in taus):
        raise UserError(f"--taus: {text!r}: need one or more durations > 0 [s]")
    return taus


def check_warmup(warmup: float | None) -> float | None:
    if warmup is None:
        return None
    if not math.isfinite(warmup) or warmup < 0.0:
        raise UserError(f"--warmup: {warmup} is not a time >= 0 [s]")
    return warmup


def cmd_report(args: argparse.Namespace) -> int:
    taus = None if args.taus is None else parse_taus(args.taus)
    warmup = check_warmup(args.warmup)
    if args.plots:
        from patrol.analysis import plots as plotmod

        plotmod.need_matplotlib()  # before the work, not after the report
    log = load(args.log)
    rep = analyse(log, args.log, warmup, taus)
    if args.json:
        sys.stdout.write(msgspec.json.encode(rep).decode() + "\n")
    else:
        print(format_report(rep))
    if args.plots:
        from patrol.analysis import plots as plotmod

        written = plotmod.write_all(log, args.plots, rep.warmup, rep.taus, Path(args.log).name)
        if not args.json:
            for p in written:
                print(f"plot: {p}")
    return 0
