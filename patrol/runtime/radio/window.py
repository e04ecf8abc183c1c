"""The receiver's anti-replay window: each sequence number once, none older than the window.

As IPsec's (RFC 4303 sec. 3.4.3), but the window is a span of sequence numbers, not a
count: the senders number in microseconds of wall time (frame.Sequencer), so `span_us`
is how late a datagram may come after a newer one and still be taken (reordering), and
every number taken within it is remembered. ``check`` runs before the datagram is
authenticated (cheap, so a flood of replays costs no decryption); ``accept`` only after,
so a forgery never moves the window. The first sequence number a receiver takes must be
within ``max_skew_us`` of its own wall clock: a receiver that restarts cannot be fed a
session captured earlier, as MAVLink 2 signing refuses a timestamp a minute older than
its own. Pure: `now_us` is given.
"""

from __future__ import annotations

import bisect

SPAN_US = 1_000_000  # [us] a datagram may arrive this much after a newer one
MAX_SKEW_US = 60_000_000  # [us] a fresh receiver's bound on a sender's clock offset


class ReplayWindow:
    """The sequence numbers taken from one sender (one key, one direction)."""

    def __init__(self, span_us: int = SPAN_US, max_skew_us: int = MAX_SKEW_US) -> None:
        self.span_us = span_us
        self.max_skew_us = max_skew_us
        self.top: int | None = None  # highest accepted
        self._seen: list[int] = []  # accepted within span_us of top, ascending

    def check(self, seq: int, now_us: int) -> str | None:
        """Why `seq` must be refused, or None (nothing is changed)."""
        if self.top is None:
            if abs(seq - now_us) > self.max_skew_us:
                return (
                    f"sequence {seq} is {(seq - now_us) / 1e6:+.0f} s from this clock "
                    "(a captured session, or clocks apart)"
                )
            return None
        if seq > self.top:
            return None
        behind = self.top - seq
        if behind > self.span_us:
            return f"sequence {seq} is {behind / 1e6:.3f} s behind the newest (outside the window)"
        i = bisect.bisect_left(self._seen, seq)
        if i < len(self._seen) and self._seen[i] == seq:
            return f"sequence {seq} already received (a replay)"
        return None

    def accept(self, seq: int) -> None:
        """Mark `seq` received (it passed ``check`` and was authenticated)."""
        bisect.insort(self._seen, seq)
        if self.top is None or seq > self.top:
            self.top = seq
            cut = bisect.bisect_left(self._seen, seq - self.span_us)
            del self._seen[:cut]
