"""Wire format: the message types shared by every process.

Every message is a msgspec Struct, JSON encoded. Positions are [m] in a local
north-east-down frame (x north, y east; 2-D, the UAVs fly at one altitude),
headings are [rad] from north towards east, stamps are sim time [s].

Bounds on every float reject NaN and infinities at the edge (a NaN fails
every comparison, so ``ge``/``le`` reject it). New fields get defaults so that
old logs still decode.

Key expressions are built in patrol.wire.keys, encoding in patrol.wire.codec.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

# The bounds of every number that crosses a process boundary. The scenario
# (patrol.wire.scenario) uses the same ones: whatever a scenario may say, a
# message can carry, and a message cannot carry what no scenario allows.
COORD_MAX = 1.0e5  # [m] |coordinate|: far beyond any indoor testbed, small enough to reject junk
ANGLE_MAX = 100.0  # [rad] |heading|, not necessarily wrapped
SPEED_MAX = 100.0  # [m/s] any vehicle's speed (the scenario's V is at most this)
TURN_RATE_MAX = 100.0  # [rad/s] eq 3's |u|
STAMP_MAX = 1.0e9  # [s] sim time
DURATION_MAX = 1.0e7  # [s] a run's length (stamps of a run stay below STAMP_MAX)
SPEEDUP_MAX = 1.0e6  # sim time per wall time
SECTORS_MAX = 10_000  # sectors of a region (a 100 x 100 grid); a sector index is below this
CONTROL_RATE_MIN, CONTROL_RATE_MAX = 1.0, 1000.0  # [Hz]

Coord = Annotated[float, msgspec.Meta(ge=-COORD_MAX, le=COORD_MAX)]
Angle = Annotated[float, msgspec.Meta(ge=-ANGLE_MAX, le=ANGLE_MAX)]  # [rad]
Speed = Annotated[float, msgspec.Meta(ge=0.0, le=SPEED_MAX)]  # [m/s]
Stamp = Annotated[float, msgspec.Meta(ge=0.0, le=STAMP_MAX)]  # sim time [s]
Weight = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
UavId = Annotated[str, msgspec.Meta(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$")]
# An index into the sector list; a receiver that knows the list also checks it is in range.
SectorIndex = Annotated[int, msgspec.Meta(ge=0, lt=SECTORS_MAX)]
Point = tuple[Coord, Coord]
# A run id (patrol up gives every process of a run the same one): a clock of another run is refused.
RunId = Annotated[str, msgspec.Meta(max_length=64, pattern=r"^[A-Za-z0-9_-]*$")]

Mode = Literal["transit", "yield", "emergency", "hold"]
MODES: tuple[str, ...] = ("transit", "yield", "emergency", "hold")


class Pose(msgspec.Struct, frozen=True, kw_only=True):
    """A vehicle's state: published by the sim (vehicle link) and by each onboard process."""

    stamp: Stamp
    uav: UavId
    x: Coord  # [m] north
    y: Coord  # [m] east
    heading: Angle  # [rad]
    speed: Speed  # [m/s]


class Command(msgspec.Struct, frozen=True, kw_only=True):
    """Onboard -> vehicle: commanded heading and speed (eqs 1-3 inputs)."""

    stamp: Stamp
    uav: UavId
    heading: Angle  # [rad]
    speed: Speed  # [m/s]; 0 = hover (hold)


class Status(msgspec.Struct, frozen=True, kw_only=True):
    """Onboard -> everyone: the flight mode the UAV is in and what it tracks."""

    stamp: Stamp
    uav: UavId
    mode: Mode
    target: Point | None = None
    sector: SectorIndex | None = None
    reason: str = ""  # why the mode was entered (e.g. "peer stale", "planner silent")
    # the vehicle is on the ground (its link says so, e.g. disarmed): its peers and the
    # planner stop treating it as an obstacle while it says so (onboard.core, silent peers)
    landed: bool = False


class Target(msgspec.Struct, frozen=True, kw_only=True):
    """Planner -> onboard: the point to fly to."""

    stamp: Stamp
    uav: UavId
    target: Point
    sector: SectorIndex | None = None
    mode: Mode = "transit"
    leader: UavId | None = None


class Assignment(msgspec.Struct, frozen=True, kw_only=True, omit_defaults=True):
    """Planner event: a roulette draw (eqs 5-7) gave `uav` the sector `sector`.

    ``probabilities``: the distribution the draw was made from, recorded by every
    strategy but the paper's (whose is weights_before on the eligible sectors); left
    out of the JSON when None, so the paper's assignments keep their bytes.
    """

    stamp: Stamp
    uav: UavId
    sector: SectorIndex  # index into the scenario's sector list
    waypoint: Point
    draw: Annotated[float, msgspec.Meta(ge=0.0, lt=1.0)]  # the uniform w of the roulette
    weights_before: list[Weight]
    weights_after: list[Weight]
    probabilities: list[Weight] | None = None


class Conflict(msgspec.Struct, frozen=True, kw_only=True):
    """Planner event: a deconfliction (eqs 23-31) started or was released."""

    stamp: Stamp
    leader: UavId
    follower: UavId
    intersection: Point
    event: Literal["start", "release"] = "start"
    kind: str = "intersection"  # intersection | cpa (planner.deconfliction)
    reason: str = ""


class Removed(msgspec.Struct, frozen=True, kw_only=True):
    """Planner event: the operator removed `uav` from the team (``patrol op remove``): a
    silent vehicle known to be gone. Every onboard stops treating it as an obstacle until
    a pose of it newer than ``stamp`` is heard; the planner frees its sector."""

    stamp: Stamp
    uav: UavId
    operator: str = ""


class Clock(msgspec.Struct, frozen=True, kw_only=True):
    """Sim -> everyone: the sim time and speed-up that all processes follow."""

    stamp: Stamp
    speedup: Annotated[float, msgspec.Meta(gt=0.0, le=SPEEDUP_MAX)] = 1.0
    run: RunId = ""  # the run this clock belongs to ("" in logs from before run ids)


class Liveliness(msgspec.Struct, frozen=True, kw_only=True):
    """Recorder: a process token appeared (alive) or went away; stamp = last sim time heard [s]."""

    stamp: float
    key: str
    role: str
    name: str
    alive: bool
