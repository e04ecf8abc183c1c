"""The recorder's intake: bounded per-key queues between Zenoh's callback and the writer.

One queue per key, so a flood on one key fills that key's queue only: the
callback drops what does not fit, counts it (per key, and per publisher when
the sample carries its source), and never blocks Zenoh's thread. The main
loop takes from the queues in turn (at most ``batch`` per key a round), so a
flooded key gets its share and no more. Keys that carry no message type are
counted and dropped at once; at most ``max_keys`` keys get a queue (a flood
of distinct keys cannot grow memory without bound).

Each message is queued with its arrival time (``wall``, taken in the callback): the
clock check judges its stamp against the clock as it was then, so a backlog behind a
flood cannot push real messages out of the skew tolerance (patrol.runtime.clock).

No Zenoh import: the node's callback hands over (key, payload, arrival) triples.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterator

from patrol import wire

PER_KEY = 1 << 14  # messages queued per key (at 10 Hz, half an hour; at 50 kHz, 0.3 s)
MAX_KEYS = 4096
OTHER = "(other keys)"


class Intake:
    def __init__(self, per_key: int = PER_KEY, max_keys: int = MAX_KEYS) -> None:
        self.per_key = per_key
        self.max_keys = max_keys
        # (payload, arrival wall time [s]) per key; None: a key without a type
        self._queues: dict[str, deque[tuple[bytes, float | None]] | None] = {}
        self._order: list[tuple[str, deque[tuple[bytes, float | None]]]] = []  # round robin
        self.dropped: Counter[str] = Counter()  # queue full, per key
        self.by_publisher: Counter[str] = Counter()  # queue full, per publisher (zid or "?")
        self.untyped: Counter[str] = Counter()  # keys that carry no message type
        self.offered = 0

    # --- Zenoh's thread -----------------------------------------------------
    def offer(self, key: str, payload: bytes, source: str = "?", wall: float | None = None) -> bool:
        """Queue one sample that arrived at `wall` [s, monotonic; None: unknown]; False if it
        was dropped (counted). Never blocks."""
        self.offered += 1
        q = self._queues[key] if key in self._queues else self._new(key)
        if q is None:
            self.untyped[key if key in self._queues else OTHER] += 1
            return False
        if len(q) >= self.per_key:
            self.dropped[key] += 1
            self.by_publisher[source] += 1
            return False
        q.append((payload, wall))
        return True

    def _new(self, key: str) -> deque[tuple[bytes, float | None]] | None:
        if len(self._queues) >= self.max_keys:
            return None
        if wire.type_of_key(key) is None:
            self._queues[key] = None
            return None
        q: deque[tuple[bytes, float | None]] = deque()
        self._queues[key] = q
        self._order.append((key, q))
        return q

    # --- the main loop --------------------------------------------------------
    def take(self, batch: int = 256) -> Iterator[tuple[str, bytes, float | None]]:
        """Up to `batch` queued (key, payload, arrival) of every key, key after key (round
        robin)."""
        for key, q in self._order[:]:
            for _ in range(min(len(q), batch)):
                payload, wall = q.popleft()
                yield key, payload, wall

    def pending(self) -> int:
        return sum(len(q) for _k, q in self._order[:])

    def summary(self) -> str:
        """One line: what was dropped where (empty when nothing was)."""
        parts = []
        if self.dropped:
            top = ", ".join(f"{k} {n}" for k, n in self.dropped.most_common(5))
            pubs = ", ".join(f"{k} {n}" for k, n in self.by_publisher.most_common(5))
            n = sum(self.dropped.values())
            parts.append(f"queue full: dropped {n} ({top}; by publisher {pubs})")
        if self.untyped:
            top = ", ".join(f"{k} {n}" for k, n in self.untyped.most_common(5))
            parts.append(f"no message type: dropped {sum(self.untyped.values())} ({top})")
        return "; ".join(parts)
