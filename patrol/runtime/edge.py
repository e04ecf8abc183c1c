"""Decoding at the edge of a process: every payload checked, what fails dropped and counted.

Every process decodes every payload through ``patrol.wire.decode`` (``Inbox.decode``): a
message that fails (malformed JSON, a missing field, NaN or infinite or out-of-range
numbers, a uav field that does not match the key, a UAV that is not in the scenario, a
stamp too far from the clock, a sector that is not one of the region's) is dropped,
counted and reported on stderr as one line naming the key and the reason. Nothing acts
on it. The sim also refuses another run's clock ticks on its bus (``hear_clocks``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any, Protocol

import msgspec

from patrol import wire
from patrol.runtime.lifecycle import drain, say
from patrol.wire import scenario as scen

if TYPE_CHECKING:
    from patrol.runtime.clock import ClockFollower

# A process prints the first MAX_REPORTS rejections one per line, then the 200th, 500th,
# 1000th, 2000th, ... (a flood of a million is a few dozen lines, not thousands).
MAX_REPORTS = 100
# Rejections are counted for at most KEYS_COUNTED keys, the rest under OTHER_KEYS: a flood
# of distinct junk keys cannot grow the table without end.
KEYS_COUNTED = 256
OTHER_KEYS = "(other keys)"


def _milestone(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n in (1, 2, 5)


class StampCheck(Protocol):
    """A process's clock as the inbox sees it (patrol.runtime.clock)."""

    def on_tick(self, tick: wire.Clock, wall: float | None = None) -> str | None: ...

    def check(self, stamp: float, wall: float | None = None) -> str | None: ...


class Inbox:
    """Decodes samples at the edge and counts what it drops, per key.

    ``known`` is the set of UAV ids of the scenario; a message naming any
    other UAV (``uav``, ``leader`` or ``follower``) is rejected as unknown.
    With a ``clock`` (patrol.runtime.clock), a clock tick that is not the
    clock and a message stamped too far from it are rejected too. With
    ``sectors`` (the length of the sector list), a sector index outside it is.
    Each rejection is one line through ``report`` (default: stderr at once; a
    process that decodes in Zenoh callbacks queues the lines for its main loop).
    """

    def __init__(
        self,
        name: str,
        known: Iterable[str],
        clock: StampCheck | None = None,
        sectors: int | None = None,
        report: Callable[[str], None] | None = None,
    ) -> None:
        self.name = name
        self.report = report if report is not None else (lambda text: say(name, text))
        self.known = frozenset(known)
        self.clock = clock
        self.sectors = sectors
        self.dropped = 0
        self.by_key: Counter[str] = Counter()  # rejections per key

    def reject(self, key: str, reason: str) -> None:
        self.dropped += 1
        counted = key if key in self.by_key or len(self.by_key) < KEYS_COUNTED else OTHER_KEYS
        self.by_key[counted] += 1
        if self.dropped <= MAX_REPORTS or _milestone(self.dropped):
            tail = "" if self.dropped <= MAX_REPORTS else f" ({self.dropped} dropped so far)"
            self.report(f"dropped {key}: {reason}{tail}")

    def decode(self, sample: Any) -> msgspec.Struct | None:
        """The message carried by a Zenoh sample, or None (rejected and counted)."""
        return self.decode_payload(str(sample.key_expr), sample.payload.to_bytes())

    def decode_payload(
        self, key: str, payload: bytes, wall: float | None = None
    ) -> msgspec.Struct | None:
        """The message of `payload` received on `key`, or None (rejected and counted);
        `wall` [s, monotonic]: when it arrived, if it was queued (the clock check's
        reference, patrol.runtime.clock; default now)."""
        try:
            msg = wire.decode(key, payload)
        except wire.DecodeError as exc:
            # wire.decode's message already starts with the key
            self.reject(key, str(exc).removeprefix(f"{key}: "))
            return None
        for field in ("uav", "leader", "follower"):
            uav = getattr(msg, field, None)
            if uav is not None and uav not in self.known:
                self.reject(key, f"unknown UAV {uav!r} in field {field!r} (not in the scenario)")
                return None
        return self.admit(key, msg, wall)

    def decoder_for(self, key: str) -> Callable[[bytes], msgspec.Struct | None]:
        """``decode_payload`` for one concrete `key`, with its per-key work (the message
        type, the UAV of the key, that it is a known one) done here once: a hot
        subscriber's decode. Anything a plain decode of a valid message would not give
        (a decoding failure, another uav field) goes the whole way, ``decode_payload``,
        so it is rejected, counted and reported exactly as there."""
        kind = wire.type_of_key(key)
        key_uav = wire.uav_of_key(key)
        if (
            kind is None
            or key_uav is None
            or key_uav not in self.known
            or set(kind.__struct_fields__) & {"leader", "follower"}
        ):
            return lambda payload: self.decode_payload(key, payload)
        dec = wire.decoder(kind)
        errors = (msgspec.ValidationError, msgspec.DecodeError)
        limit = wire.max_payload(kind)

        def decode(payload: bytes) -> msgspec.Struct | None:
            if len(payload) > limit:
                return self.decode_payload(key, payload)  # rejected, counted
            try:
                msg = dec.decode(payload)
            except errors:
                return self.decode_payload(key, payload)  # the reason, counted
            if getattr(msg, "uav", None) != key_uav:
                return self.decode_payload(key, payload)
            return self.admit(key, msg)

        return decode

    def admit(
        self, key: str, msg: msgspec.Struct, wall: float | None = None
    ) -> msgspec.Struct | None:
        """The clock and sector checks of a decoded message: it, or None (rejected, counted)."""
        clk = self.clock
        if clk is not None:
            if isinstance(msg, wire.Clock):
                why = clk.on_tick(msg, wall)
            else:
                stamp = getattr(msg, "stamp", None)
                why = clk.check(stamp, wall) if isinstance(stamp, float) else None
            if why is not None:
                self.reject(key, why)
                return None
        if self.sectors is not None:
            sector = getattr(msg, "sector", None)
            if isinstance(sector, int) and sector >= self.sectors:
                self.reject(key, f"sector {sector} is not one of the {self.sectors} sectors")
                return None
        return msg

    def worst_keys(self, n: int = 3) -> str:
        """The keys with the most rejections, for a process's summary line."""
        return ", ".join(f"{k} {c}" for k, c in self.by_key.most_common(n))


def say_drops(name: str, inbox: Inbox) -> None:
    """After a process's summary line: where its rejections came from, if any."""
    if inbox.dropped:
        say(name, f"dropped by key: {inbox.worst_keys(5)}")


def follower(
    name: str, sc: scen.Scenario, run: str, report: Callable[[str], None] | None = None
) -> ClockFollower:
    """The ClockFollower of a process (patrol.runtime.clock) for its scenario and run id
    (empty: the first clock heard); its lines go to stderr at once, or through `report`
    (as ``Inbox``'s)."""
    from patrol.runtime.clock import ClockFollower

    return ClockFollower(
        sc.max_skew,
        run=run or None,
        say=report if report is not None else (lambda t: say(name, t)),
    )


def hear_clocks(other_clocks: Any, inbox: Inbox) -> None:
    """The sim's check of the clock key: every tick heard goes through `inbox` (its clock,
    an OwnClock, refuses and counts another run's ticks; they change nothing)."""
    for s in drain(other_clocks):
        inbox.decode(s)
