"""The sim core: every vehicle's unicycle state, advanced by its latest command.

A vehicle with no command yet hovers at its start pose. A command beyond the
vehicle's limits is clamped to them and counted (``clamps``): the speed to
[0, V] (the scenario's speed, what the airframe flies); the turn rate is
always eq 3's limit (sim.unicycle.step slews the heading at most
``turn_rate`` dt a step). A real flight controller clamps its setpoints the
same way; a command of 1000 m/s must not move a vehicle 100 m in one step.
Pure: dt comes in.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Final

from patrol.geometry import wrap
from patrol.wire import Command, Pose
from patrol.wire.scenario import Scenario
from sim.unicycle import State, step

# math's functions bound once, as patrol.geometry binds hypot (why: there)
_hypot: Final = math.hypot


class SimCore:
    def __init__(self, sc: Scenario) -> None:
        self.turn_rate = {v.id: v.turn_rate for v in sc.vehicles}
        self.max_speed = {v.id: v.speed for v in sc.vehicles}  # V [m/s]
        self.clamps: dict[str, int] = {v.id: 0 for v in sc.vehicles}  # commands clamped
        self.states: dict[str, State] = {
            v.id: State(float(v.start[0]), float(v.start[1]), wrap(v.heading), 0.0)
            for v in sc.vehicles
        }
        # [m] path flown per vehicle: the sum of its steps' straight lengths
        self.odometer: dict[str, float] = {v.id: 0.0 for v in sc.vehicles}

    def poses(self, now: float) -> dict[str, Pose]:
        return {
            u: Pose(stamp=now, uav=u, x=s.x, y=s.y, heading=s.psi, speed=s.v)
            for u, s in self.states.items()
        }

    def step(self, dt: float, commands: Mapping[str, Command]) -> None:
        """Advance every vehicle by dt [s] under its latest command (eqs 1-3)."""
        for u in self.states:
            cmd = commands.get(u)
            if cmd is not None:
                self.advance(u, cmd.heading, cmd.speed, dt)

    def advance(self, u: str, heading: float, speed: float, dt: float) -> None:
        """Advance vehicle u by dt [s] under a commanded heading [rad] and speed [m/s]."""
        s = self.states[u]
        if speed > self.max_speed[u]:  # beyond the airframe: clamped and counted
            speed = self.max_speed[u]
            self.clamps[u] += 1
        ns = self.states[u] = step(s, heading, speed, dt, self.turn_rate[u])
        self.odometer[u] += _hypot(ns.x - s.x, ns.y - s.y)
