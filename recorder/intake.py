"""The recorder's intake: bounded per-key queues between Zenoh's callback and the writer.

One queue per key, so a flood on one key fills that key's queue only: the
callback drops what does not fit, counts it (per key, and per publisher when
the sample carries its source), and never blocks Zenoh's thread. The main
loop takes from the queues in turn (at most ``batch`` per key a round, the
clock's first), so a flooded key gets its share and no more.

Keys: every key of the scenario (``known``: the clock, each vehicle's keys, the
planner's and the operator's) has its queue from the start, so no junk can take its
place. Another key with a message type (a vehicle the scenario does not have) gets a
queue while its type has fewer than ``per_prefix`` of them; a key with no message type
gets none. What is dropped for any reason (a full queue, no message type, too many
keys, a payload larger than its type allows) is counted by reason and by key in
``drops`` (recorder.drops: a bounded table, junk keys cannot grow it without end).

Each message is queued with its arrival time (``wall``, taken in the callback): the
clock check judges its stamp against the clock as it was then, so a backlog behind a
flood cannot push real messages out of the skew tolerance (patrol.runtime.clock).

No Zenoh import: the node's callback hands over (key, payload, arrival) triples.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterable, Iterator

from patrol import wire
from recorder.drops import Drops

PER_KEY = 1 << 14  # messages queued per key (at 10 Hz, half an hour; at 50 kHz, 0.3 s)
PER_PREFIX = 64  # queues for keys outside the scenario, per message type

_Queue = deque[tuple[bytes, float | None]]  # (payload, arrival wall time [s])


class Intake:
    def __init__(
        self,
        known: Iterable[str] = (),
        per_key: int = PER_KEY,
        per_prefix: int = PER_PREFIX,
        drops: Drops | None = None,
    ) -> None:
        self.per_key = per_key
        self.per_prefix = per_prefix
        self.drops = drops if drops is not None else Drops()
        # key -> (queue, largest payload its type may have [bytes])
        self._queues: dict[str, tuple[_Queue, int]] = {}
        self._order: list[tuple[str, _Queue]] = []  # round robin, the clock first
        self._others: Counter[type] = Counter()  # queues of keys outside the scenario
        self.by_publisher: Counter[str] = Counter()  # queue full, per publisher (zid or "?")
        self.offered = 0
        for key in dict.fromkeys(known):
            self._add(key)

    def _add(self, key: str) -> _Queue | None:
        kind = wire.type_of_key(key)
        if kind is None:
            return None
        q: _Queue = deque()
        self._queues[key] = (q, wire.max_payload(kind))
        if key == wire.CLOCK_KEY:  # first: a tick is judged before what arrived after it
            self._order.insert(0, (key, q))
        else:
            self._order.append((key, q))
        return q

    # --- Zenoh's thread -----------------------------------------------------
    def offer(self, key: str, payload: bytes, source: str = "?", wall: float | None = None) -> bool:
        """Queue one sample that arrived at `wall` [s, monotonic; None: unknown]; False if it
        was dropped (counted). Never blocks."""
        self.offered += 1
        entry = self._queues.get(key)
        if entry is None:
            entry = self._new(key)
            if entry is None:
                return False
        q, limit = entry
        if len(payload) > limit:
            self.drops.add("larger than its type allows", key)
            return False
        if len(q) >= self.per_key:
            self.drops.add("queue full", key)
            self.by_publisher[source] += 1
            return False
        q.append((payload, wall))
        return True

    def _new(self, key: str) -> tuple[_Queue, int] | None:
        """The queue of a key heard for the first time, or None (counted)."""
        kind = wire.type_of_key(key)
        if kind is None:
            self.drops.add("no message type", key)
            return None
        if self._others[kind] >= self.per_prefix:
            self.drops.add(f"more than {self.per_prefix} keys of {kind.__name__}", key)
            return None
        self._others[kind] += 1
        self._add(key)
        return self._queues[key]

    # --- the main loop --------------------------------------------------------
    def take(self, batch: int = 256) -> Iterator[tuple[str, bytes, float | None]]:
        """Up to `batch` queued (key, payload, arrival) of every key, key after key (round
        robin, the clock's first)."""
        for key, q in self._order[:]:
            for _ in range(min(len(q), batch)):
                payload, wall = q.popleft()
                yield key, payload, wall

    def pending(self) -> int:
        return sum(len(q) for _k, q in self._order[:])

    def summary(self) -> str:
        """Who filled queues (empty when no queue was full)."""
        if not self.by_publisher:
            return ""
        pubs = ", ".join(f"{k} {n}" for k, n in self.by_publisher.most_common(5))
        return f"full queues by publisher: {pubs}"
