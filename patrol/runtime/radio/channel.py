"""One side of a UAV's radio: what it seals to send, and what it takes from the other side.

``Sender.seal`` numbers and seals a sample; ``Receiver.take`` runs a datagram through
every check in order (frame, key id, direction, window, authentication, route, order
on its key) and returns the sample to publish or why it was refused. Pure: the wall
clock [us] is an argument.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from patrol.runtime.radio import frame, routes
from patrol.runtime.radio.keys import RadioKey
from patrol.runtime.radio.window import ReplayWindow

# the reasons a datagram is refused (counted by these names)
BAD_FRAME = "bad frame"
OTHER_KEY = "another key id"
WRONG_WAY = "wrong direction"
REPLAY = "replay"
FORGED = "forged"
NOT_ALLOWED = "key not allowed"
REORDERED = "reordered"  # not an attack: counted, no line


def direction_from(side: str) -> int:
    """The direction of the datagrams the bridge on `side` sends."""
    return frame.UAV_TO_GROUND if side == routes.UAV else frame.GROUND_TO_UAV


class Sender:
    """The datagrams the bridge on `side` of the key's UAV sends; `session` is drawn at
    random by the caller, once per start (frame.Header)."""

    def __init__(self, key: RadioKey, side: str, session: int) -> None:
        self.key = key
        self.side = side
        self.session = session
        self._sealer = frame.Sealer(key.key)
        self._seq = frame.Sequencer()
        self._direction = direction_from(side)

    def seal(self, key_expr: str, payload: bytes, now_us: int) -> bytes:
        h = frame.Header(self._direction, self.key.key_id, self.session, self._seq.next(now_us))
        return self._sealer.seal(h, key_expr, payload)


@dataclass(frozen=True)
class Refused:
    reason: str  # one of the names above
    detail: str  # one line


@dataclass(frozen=True)
class Sample:
    key_expr: str
    payload: bytes
    seq: int


@dataclass
class Receiver:
    """What the bridge on `side` of the key's UAV takes from the other side."""

    key: RadioKey
    side: str
    window: ReplayWindow = field(default_factory=ReplayWindow)
    refused: Counter[str] = field(default_factory=Counter)
    delivered: int = 0
    _last: dict[str, int] = field(default_factory=dict)  # newest seq delivered per key

    def __post_init__(self) -> None:
        self._sealer = frame.Sealer(self.key.key)
        # it takes what the other side sends
        self._direction = direction_from(routes.GROUND if self.side == routes.UAV else routes.UAV)

    def take(self, datagram: bytes, now_us: int) -> Sample | Refused:
        out = self._take(datagram, now_us)
        if isinstance(out, Refused):
            self.refused[out.reason] += 1
        else:
            self.delivered += 1
        return out

    def _take(self, datagram: bytes, now_us: int) -> Sample | Refused:
        try:
            h = frame.header(datagram)
        except frame.FrameError as exc:
            return Refused(BAD_FRAME, str(exc))
        if h.key_id != self.key.key_id:
            return Refused(OTHER_KEY, f"key id {h.key_id}, not {self.key.uav}'s")
        if h.direction != self._direction:
            return Refused(WRONG_WAY, f"direction {h.direction} (a reflected datagram?)")
        if why := self.window.check(h.seq, now_us):
            return Refused(REPLAY, why)
        try:
            key_expr, payload = self._sealer.open(h, datagram)
        except frame.FrameError as exc:
            return Refused(FORGED, str(exc))
        self.window.accept(h.seq)
        if not routes.allowed(self.side, self.key.uav, key_expr):
            return Refused(NOT_ALLOWED, f"{key_expr!r} is not for {self.key.uav}'s {self.side}")
        if h.seq < self._last.get(key_expr, -1):
            return Refused(REORDERED, f"{key_expr}: older than the last delivered")
        self._last[key_expr] = h.seq
        return Sample(key_expr, payload, h.seq)
