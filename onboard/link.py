"""The vehicle link of an onboard process: where its own state comes from, where commands go.

``VehicleLink`` is the interface; ``SimLink`` talks to the sim process over
Zenoh (state on ``patrol/sim/{uav}/state``, commands on
``patrol/sim/{uav}/cmd``). A flight-controller link (MAVLink, a serial
autopilot) implements the same three methods and is added to ``LINKS``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

from patrol import wire
from patrol.runtime import process


class VehicleLink(ABC):
    """The vehicle as the onboard process sees it."""

    @abstractmethod
    def recv_state(self) -> wire.Pose:
        """Block until the next vehicle state (latest wins); [m, rad, NED], stamp = sim time [s]."""

    @abstractmethod
    def send(self, cmd: wire.Command) -> None:
        """Hand a heading/speed command to the vehicle."""

    @abstractmethod
    def close(self) -> None: ...


class SimLink(VehicleLink):
    """The sim process over Zenoh: a ring of one for the state (a late reader gets the newest)."""

    def __init__(self, session: Any, uav: str, inbox: process.Inbox) -> None:
        import zenoh

        self.uav = uav
        self.inbox = inbox
        self._sub = session.declare_subscriber(wire.state_key(uav), zenoh.handlers.RingChannel(1))
        self._pub = session.declare_publisher(wire.command_key(uav), express=True)

    def recv_state(self) -> wire.Pose:
        while True:
            msg = self.inbox.decode(self._sub.recv())
            if isinstance(msg, wire.Pose):
                return msg

    def send(self, cmd: wire.Command) -> None:
        self._pub.put(wire.encode(cmd))

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()


LINKS: dict[str, type[VehicleLink]] = {"sim": SimLink}
