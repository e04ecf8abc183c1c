"""The vehicle link of an onboard process: where its own state comes from, where commands go.

``VehicleLink`` is the interface; ``SimLink`` talks to the sim process over
Zenoh (state on ``patrol/sim/{uav}/state``, commands on
``patrol/sim/{uav}/cmd``); ``onboard.mavlink_link.MavlinkLink`` flies a flight
controller over MAVLink (``--link mavlink``). Each is a name in ``LINKS``.

``fault`` is None while the link commands the vehicle, else why it does not
(the onboard publishes it as a hold status); ``request`` takes an operator's
life-cycle request (``takeoff``, ``land``) where the vehicle has one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

from patrol import wire
from patrol.runtime import process, zenoh_config


class VehicleLink(ABC):
    """The vehicle as the onboard process sees it."""

    @abstractmethod
    def recv_state(self) -> wire.Pose:
        """Block until the next vehicle state (latest wins); [m, rad, NED], stamp = sim time [s]."""

    @abstractmethod
    def send(self, cmd: wire.Command, mode: str = "transit") -> None:
        """Hand a heading/speed command to the vehicle; `mode` is the onboard core's mode."""

    @abstractmethod
    def close(self) -> None: ...

    fault: str | None = None

    @property
    def landed(self) -> bool:
        """True while the vehicle is on the ground (its peers then stop avoiding it,
        onboard.core): the sim's vehicles never land."""
        return False

    # True if the link drains patrol/sim/clock itself (through the onboard's inbox, whose
    # ClockFollower checks every tick): the onboard then does not read the clock a second time
    reads_clock: bool = False

    def request(self, action: str) -> tuple[bool, str]:
        """An operator's life-cycle request: (accepted, reason)."""
        return False, "this vehicle link has no take-off or landing"


class SimLink(VehicleLink):
    """The sim process over Zenoh: a ring of one for the state (a late reader gets the newest)."""

    def __init__(self, session: Any, uav: str, inbox: process.Inbox) -> None:
        import zenoh

        self.uav = uav
        self.inbox = inbox
        self._sub = session.declare_subscriber(wire.state_key(uav), zenoh.handlers.RingChannel(1))
        self._pub = session.declare_publisher(wire.command_key(uav), **zenoh_config.control_qos())

    def recv_state(self) -> wire.Pose:
        while True:
            msg = self.inbox.decode(self._sub.recv())
            if isinstance(msg, wire.Pose):
                return msg

    def send(self, cmd: wire.Command, mode: str = "transit") -> None:
        self._pub.put(wire.encode(cmd))

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()


LINKS: tuple[str, ...] = ("sim", "mavlink")
