"""Every message the recorder does not write, counted by reason and by key.

A reason is a short phrase ("queue full", "no message type", "rejected", "not written: the
log could not be written", ...); under each, the keys with their counts. The table is
bounded: each reason names at most ``KEYS`` keys and counts the rest under ``OTHER``, so
a flood of distinct junk keys cannot grow it without end. ``lines`` is what the recorder
says at exit, one line per reason, the worst keys first.
"""

from __future__ import annotations

from collections import Counter

KEYS = 256  # keys named per reason
OTHER = "(other keys)"
SHOWN = 5  # keys shown per reason in a line


class Drops:
    def __init__(self) -> None:
        self.by_reason: dict[str, Counter[str]] = {}

    def add(self, reason: str, key: str, n: int = 1) -> None:
        keys = self.by_reason.get(reason)
        if keys is None:
            keys = self.by_reason[reason] = Counter()
        if key not in keys and len(keys) >= KEYS:
            key = OTHER
        keys[key] += n

    def total(self, reason: str | None = None) -> int:
        if reason is not None:
            return sum(self.by_reason.get(reason, Counter()).values())
        return sum(sum(c.values()) for c in self.by_reason.values())

    def lines(self) -> list[str]:
        """One line per reason: how many, and the keys most of them were on."""
        out = []
        for reason, keys in sorted(self.by_reason.items(), key=lambda rk: -sum(rk[1].values())):
            top = ", ".join(f"{k} {n}" for k, n in keys.most_common(SHOWN))
            more = f", {len(keys) - SHOWN} more keys" if len(keys) > SHOWN else ""
            out.append(f"dropped {sum(keys.values())} ({reason}): {top}{more}")
        return out
