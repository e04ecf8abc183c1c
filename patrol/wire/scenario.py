"""Scenarios: the region, the vehicles and the avoidance parameters of a run.

A scenario is a TOML (or JSON) file decoded straight into msgspec Structs with
``forbid_unknown_fields``, so a typo is an error naming the field. It is loaded
once in ``main()`` and passed down. ``paper`` is built in.

Units: lengths [m], speeds [m/s], angles [rad], rates [rad/s], times [s],
control rate [Hz]. Frame: local NED, x north, y east.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Literal, TypeVar

import msgspec

from patrol.errors import UserError
from patrol.wire import limits
from patrol.wire.messages import (
    CONTROL_RATE_MAX,
    CONTROL_RATE_MIN,
    COORD_MAX,
    DURATION_MAX,
    SECTORS_MAX,
    SPEED_MAX,
    TURN_RATE_MAX,
    Angle,
    Point,
    UavId,
)

# Bounds shared with the wire (patrol.wire.messages): a scenario cannot say what a message
# cannot carry (positions, speeds, rates, sector counts, durations).
Length = Annotated[float, msgspec.Meta(gt=0.0, le=1.0e4)]
# A scenario's vehicle count; what a machine can fly at the control rate is less
# (patrol.harness.capacity checks it for `patrol up` and `patrol simulate`).
VEHICLES_MAX = 1000
AvoidMode = Literal["default", "paper", "emergency", "none"]
AVOID_MODES: tuple[str, ...] = ("default", "paper", "emergency", "none")
# How the planner draws the next sector (planner.strategies): the paper's eqs 4-8 or another.
StrategyName = Literal["paper", "uniform", "cyclic", "reactive", "maxent", "tempo"]
STRATEGIES: tuple[str, ...] = ("paper", "uniform", "cyclic", "reactive", "maxent", "tempo")


class ScenarioError(UserError):
    """A scenario that cannot be used; str() is one line naming the problem."""


class Grid(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """A rows x cols grid of square cells; sector waypoints are the cell centres.

    Row r, column c has its centre at origin + ((r + 0.5) cell, (c + 0.5) cell):
    rows run north, columns east. Sectors are numbered row-major, skipping the
    excluded cells (the base).
    """

    rows: Annotated[int, msgspec.Meta(ge=1, le=100)]
    cols: Annotated[int, msgspec.Meta(ge=1, le=100)]
    cell: Length
    origin: Point = (0.0, 0.0)
    exclude: list[tuple[int, int]] = []


class Region(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Either a grid or an explicit waypoint list (the paper needs only the list)."""

    grid: Grid | None = None
    waypoints: list[Point] | None = None


class Vehicle(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    id: UavId
    start: Point
    heading: Angle = 0.0  # [rad]
    speed: Annotated[float, msgspec.Meta(gt=0.0, le=SPEED_MAX)] = 0.5  # V [m/s], eqs 1-2
    # Turn-rate limit |u| [rad/s] of eq 3; None = the paper's instantaneous heading change.
    turn_rate: Annotated[float, msgspec.Meta(gt=0.0, le=TURN_RATE_MAX)] | None = None


class Scenario(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    name: str = "custom"
    region: Region
    # Initial sector weights (eq 4 default 1/N); each >= 0, summing to 1 (eq 8).
    weights: list[float] | None = None
    vehicles: list[Vehicle]
    r_a: Length = 1.0  # avoidance radius [m]
    r_s: Length = 0.5  # safe radius [m], eq 18
    d_collision: Length = 0.3  # separation below which two airframes touch [m]
    control_rate: Annotated[float, msgspec.Meta(ge=CONTROL_RATE_MIN, le=CONTROL_RATE_MAX)] = (
        10.0  # [Hz]
    )
    waypoint_tolerance: Length = 0.1  # a waypoint is reached within this [m]
    seed: Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)] = 0
    duration: Annotated[float, msgspec.Meta(gt=0.0, le=DURATION_MAX)] = 120.0  # [s]
    mode: AvoidMode = "default"
    # Per-UAV scripted waypoint lists; a scripted UAV flies its list, then patrols.
    scripted: dict[str, list[Point]] = {}
    peer_timeout: Length = 0.5  # [s] a peer pose older than this is "unknown"
    peer_forget: Length = 5.0  # [s] a peer whose liveliness token went away is forgotten after
    target_timeout: Length = 1.5  # [s] no planner target for this long means hold
    emergency_dwell: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 0.5  # [s] min emergency time
    conflict_timeout: Length = 60.0  # [s] a conflict older than this is released (default mode)
    strategy: StrategyName = "paper"  # how the next sector is drawn (planner.strategies)
    # A sector is seen when a UAV is within this of its waypoint [m] (patrol report's
    # idleness and capture figures; the tempo strategy's pass-over prediction). None = r_a.
    detection_radius: Length | None = None
    # [s] of sim time: a message stamped further than this (plus half a second of wall time
    # at the run's speed-up) from the receiver's clock is rejected (patrol.runtime.clock)
    max_skew: Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)] = 2.0

    @property
    def rho(self) -> float:
        """The detection radius [m]: ``detection_radius``, or r_a when not given."""
        return self.detection_radius if self.detection_radius is not None else self.r_a

    @property
    def dt(self) -> float:
        return 1.0 / self.control_rate

    def sectors(self) -> list[tuple[float, float]]:
        """The visitable sector waypoints, in weight order."""
        return sectors_of(self.region)

    def initial_weights(self) -> list[float]:
        n = len(self.sectors())
        return list(self.weights) if self.weights is not None else [1.0 / n] * n  # eq 4

    def vehicle_ids(self) -> list[str]:
        return [v.id for v in self.vehicles]


def sectors_of(region: Region) -> list[tuple[float, float]]:
    if region.waypoints is not None:
        return [(float(x), float(y)) for x, y in region.waypoints]
    grid = region.grid
    assert grid is not None  # checked by validate()
    excluded = {tuple(cell) for cell in grid.exclude}
    return [
        (grid.origin[0] + (r + 0.5) * grid.cell, grid.origin[1] + (c + 0.5) * grid.cell)
        for r in range(grid.rows)
        for c in range(grid.cols)
        if (r, c) not in excluded
    ]


def region_sectors(reg: Region) -> list[tuple[float, float]]:
    """The visitable sectors of a region, after the checks msgspec cannot express."""
    if (reg.grid is None) == (reg.waypoints is None):
        raise ScenarioError("region: give exactly one of region.grid or region.waypoints")
    if reg.grid is not None:
        for cell in reg.grid.exclude:
            if not (0 <= cell[0] < reg.grid.rows and 0 <= cell[1] < reg.grid.cols):
                raise ScenarioError(f"region.grid.exclude: cell {list(cell)} is outside the grid")
    if reg.waypoints is not None and len(reg.waypoints) > SECTORS_MAX:
        n = len(reg.waypoints)
        raise ScenarioError(f"region.waypoints: {n} sectors, at most {SECTORS_MAX}")
    sectors = sectors_of(reg)
    if not sectors:
        raise ScenarioError("region: no visitable sectors")
    for i, (x, y) in enumerate(sectors):
        if not (abs(x) <= COORD_MAX and abs(y) <= COORD_MAX):
            raise ScenarioError(
                f"region: sector {i} at [{x:g}, {y:g}] is beyond the wire's +-{COORD_MAX:g} m "
                "bound (no message could carry it)"
            )
    seen: dict[tuple[float, float], int] = {}
    for i, p in enumerate(sectors):
        if p in seen:
            raise ScenarioError(f"region: sectors {seen[p]} and {i} are the same point {list(p)}")
        seen[p] = i
    return sectors


def validate(sc: Scenario) -> Scenario:
    """Cross-field checks msgspec cannot express; raises ScenarioError naming the field."""
    sectors = region_sectors(sc.region)
    if len(sectors) < len(sc.vehicles) + 1:
        # team rule (planner.roulette): a UAV's next sector is neither its own nor another's
        raise ScenarioError(
            f"region: {len(sectors)} visitable sectors for {len(sc.vehicles)} vehicles; "
            f"need at least vehicles + 1 = {len(sc.vehicles) + 1}"
        )
    if sc.weights is not None:
        check_weights(sc.weights, len(sectors), "weights")
    if not sc.vehicles:
        raise ScenarioError("vehicles: at least one vehicle is needed")
    ids = [v.id for v in sc.vehicles]
    if len(set(ids)) != len(ids):
        raise ScenarioError(f"vehicles: duplicate id in {ids}")
    if not sc.d_collision < sc.r_s < sc.r_a:
        raise ScenarioError(
            f"r_s: need d_collision < r_s < r_a, got {sc.d_collision} < {sc.r_s} < {sc.r_a}"
        )
    _check_starts(sc)
    if sc.dt >= min(sc.peer_timeout, sc.target_timeout):
        raise ScenarioError(
            f"control_rate: {sc.control_rate} Hz gives a period of {sc.dt:g} s, not shorter than "
            f"peer_timeout ({sc.peer_timeout} s) and target_timeout ({sc.target_timeout} s): "
            "every pose and target would be stale"
        )
    for uav, points in sc.scripted.items():
        if uav not in ids:
            raise ScenarioError(f"scripted: {uav!r} is not a vehicle id")
        if not points:
            raise ScenarioError(f"scripted.{uav}: empty waypoint list")
    return sc


def _check_starts(sc: Scenario) -> None:
    """No two vehicles start within r_s of each other (coincident starts included): such a
    run begins with a loss of separation, and eqs 19-20 have no direction for coincident UAVs."""
    vs = sc.vehicles
    if len(vs) > VEHICLES_MAX:
        raise ScenarioError(f"vehicles: {len(vs)} vehicles, at most {VEHICLES_MAX}")
    for i, a in enumerate(vs):
        for b in vs[i + 1 :]:
            d = math.hypot(a.start[0] - b.start[0], a.start[1] - b.start[1])
            if d <= sc.r_s:
                what = "the same point" if d == 0.0 else f"{d:.3f} m apart"
                raise ScenarioError(
                    f"vehicles: {a.id} and {b.id} start at {what}, within r_s = {sc.r_s} m"
                )


def check_weights(weights: list[float], n: int, field: str) -> None:
    """Operator weights: one per sector, each finite and >= 0, summing to 1 within 1e-9 (eq 8)."""
    if len(weights) != n:
        raise ScenarioError(f"{field}: {len(weights)} weights for {n} sectors")
    for i, w in enumerate(weights):
        if not math.isfinite(w) or w < 0.0:
            raise ScenarioError(f"{field}[{i}]: weight {w} is not a finite number >= 0")
    total = math.fsum(weights)
    if abs(total - 1.0) > 1e-9:
        raise ScenarioError(f"{field}: weights sum to {total!r}, not 1 (eq 8)")


def paper() -> Scenario:
    """The paper's setting, sized for an indoor testbed of miniature helicopters.

    A 3x3 grid of 2 m cells (a 6 m x 6 m room) with the base in the centre cell
    (Tables 2-3): 8 sectors, 1/8 each. Two helicopters at 0.5 m/s with the
    paper's instantaneous heading change; r_a = 1 m, r_s = 0.5 m, airframes
    touch at 0.3 m (rotor disc). 10 Hz control.
    """
    return Scenario(
        name="paper",
        region=Region(grid=Grid(rows=3, cols=3, cell=2.0, exclude=[(1, 1)])),
        vehicles=[
            Vehicle(id="uav1", start=(0.2, 0.2), heading=0.0, speed=0.5),
            Vehicle(id="uav2", start=(5.8, 5.8), heading=math.pi, speed=0.5),
        ],
        r_a=1.0,
        r_s=0.5,
        d_collision=0.3,
        control_rate=10.0,
        waypoint_tolerance=0.1,
        seed=1,
        duration=120.0,
    )


BUILTIN = {"paper": paper}


_T = TypeVar("_T")


def read_file(path: Path, kind: type[_T]) -> _T:
    """A TOML (or, by suffix, JSON) file decoded into ``kind``; ScenarioError naming the file.
    Its size, nesting and numbers are bounded before it is parsed (patrol.wire.limits)."""
    try:
        if path.stat().st_size > limits.MAX_BYTES:
            raise limits.LimitError(f"more than the {limits.MAX_BYTES} bytes a file may have")
        data = path.read_bytes()
        limits.check(data)
        if path.suffix == ".json":
            return msgspec.json.decode(data, type=kind)
        return msgspec.convert(tomllib.loads(data.decode()), type=kind)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    except (ValueError, RecursionError) as exc:  # LimitError, and what a parser may raise
        raise ScenarioError(f"{path}: {exc}") from None


# The example scenarios shipped with the package (patrol/scenarios/NAME.toml), by name.
EXAMPLES = Path(__file__).resolve().parent.parent / "scenarios"


def names() -> list[str]:
    """Every scenario name ``load`` knows: the built-ins and the shipped examples."""
    return sorted({*BUILTIN, *(p.stem for p in EXAMPLES.glob("*.toml"))})


def load(name_or_path: str) -> Scenario:
    """A built-in or shipped scenario by name, or a .toml / .json file. Raises ScenarioError."""
    if name_or_path in BUILTIN:
        return validate(BUILTIN[name_or_path]())
    path = Path(name_or_path)
    if not path.exists() and (EXAMPLES / f"{name_or_path}.toml").is_file():
        path = EXAMPLES / f"{name_or_path}.toml"
    if not path.exists():
        known = ", ".join(names())
        raise ScenarioError(f"scenario {name_or_path!r}: no such file or built-in ({known})")
    sc = read_file(path, Scenario)
    try:
        return validate(sc)
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from None


def override(
    sc: Scenario,
    seed: int | None = None,
    duration: float | None = None,
    mode: str | None = None,
    strategy: str | None = None,
) -> Scenario:
    """The scenario with command-line overrides (None keeps the scenario's value)."""
    changes: dict[str, object] = {}
    if seed is not None:
        if not 0 <= seed <= 2**63 - 1:
            raise ScenarioError(f"--seed: {seed} is not within [0, 2**63 - 1]")
        changes["seed"] = seed
    if duration is not None:
        if not (math.isfinite(duration) and 0.0 < duration <= 1.0e7):
            raise ScenarioError(f"--duration: {duration} is not within (0, 1e7] s")
        changes["duration"] = duration
    if mode is not None:
        if mode not in AVOID_MODES:
            raise ScenarioError(f"--mode: {mode!r} is not one of {', '.join(AVOID_MODES)}")
        changes["mode"] = mode
    if strategy is not None:
        if strategy not in STRATEGIES:
            raise ScenarioError(f"--strategy: {strategy!r} is not one of {', '.join(STRATEGIES)}")
        changes["strategy"] = strategy
    return msgspec.structs.replace(sc, **changes) if changes else sc


class RegionFile(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """``patrol op region FILE``: a scenario-style region and, optionally, its weights."""

    region: Region
    weights: list[float] | None = None


def load_region(path: str) -> tuple[list[tuple[float, float]], list[float] | None]:
    """The sectors and weights of a region file; ScenarioError naming the file and the problem."""
    rf = read_file(Path(path), RegionFile)
    try:
        return region_sectors(rf.region), rf.weights
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from None


def to_json(sc: Scenario) -> bytes:
    """The resolved scenario for the log's ``patrol.scenario`` metadata."""
    doc = msgspec.to_builtins(sc)
    doc["sectors"] = [list(p) for p in sc.sectors()]
    doc["weights"] = sc.initial_weights()
    doc["detection_radius"] = sc.rho
    return msgspec.json.encode(doc)


class LogScenario(Scenario, forbid_unknown_fields=True, kw_only=True):
    """The scenario as a log's ``patrol.scenario`` metadata holds it (``to_json``): the
    scenario with its initial weights filled in and its resolved sectors (the visitable
    waypoints, in weight order: what ``sectors()`` gives) under the key ``sectors``."""

    resolved_sectors: list[Point] = msgspec.field(default_factory=list, name="sectors")


def from_json(data: bytes | str) -> LogScenario:
    """Inverse of to_json; ScenarioError (one line) if it is not a valid scenario."""
    try:
        limits.check(data.encode() if isinstance(data, str) else data)
        sc = msgspec.json.decode(data, type=LogScenario)
    except (msgspec.ValidationError, msgspec.DecodeError, limits.LimitError) as exc:
        raise ScenarioError(f"patrol.scenario metadata: {exc}") from None
    validate(sc)
    return sc
