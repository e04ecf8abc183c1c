"""The planner's operator port: a Zenoh queryable answered from the planner's main loop.

Queries on ``patrol/operator/request`` wait in a queue (Zenoh's callback only
hands them over and wakes the planner's main loop, ``wake``); ``drain(core, now)``,
called once per planner step (or when a query waited with no clock tick), takes
every pending query, decodes it, applies it to the core
(planner.operator.apply), publishes an ``OperatorEvent`` on
``patrol/operator/log``, replies with the ``OperatorReply`` and returns the
messages the change caused, for the planner to publish like the output of
``core.step``. The querier's Zenoh session id is logged when the query
carries source info (``patrol op`` attaches it).

In planner/node.py::

    port = operator_node.declare(session, wake)  # after the session is open
    publish(port.drain(core, now))               # every step, before core.step
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

import msgspec

from patrol import wire
from patrol.runtime import zenoh_config
from patrol.wire.operator import OperatorEvent, OperatorReply, RequestError, decode_request
from planner import operator
from planner.core import PlannerCore

QUEUE = 1024  # pending operator queries held between two planner steps; more are refused


def querier_zid(query: Any) -> str | None:
    """The querier's Zenoh session id, if the query carries source info."""
    try:
        info = query.source_info
    except Exception:  # unstable API: absent or failing means "not provided"
        return None
    if info is None:
        return None
    return str(info.source_id.zid)


class OperatorPort:
    """The queryable and the log publisher of the operator link, on one open session."""

    def __init__(
        self, session: Any, wake: Callable[[], None] = lambda: None, queue: int = QUEUE
    ) -> None:
        """``commit`` (set by the planner) runs after a request changed the core and before
        the operator hears the answer: an accepted change is on disk when it is confirmed.
        ``wake`` is called on Zenoh's thread when a query arrives."""
        # (arrival [s, monotonic], query); appended on Zenoh's thread, popped by drain
        self._pending: deque[tuple[float, Any]] = deque()
        self.refused = 0  # queries that found QUEUE pending: answered "busy" at once
        pending, monotonic = self._pending, time.monotonic

        def on_query(query: Any) -> None:  # Zenoh's thread: hand over, never block
            if len(pending) >= queue:
                self.refused += 1
                _busy(query)
                return
            pending.append((monotonic(), query))
            wake()

        self.commit: Callable[[float], None] = lambda _now: None
        self._queryable = session.declare_queryable(wire.OPERATOR_REQUEST_KEY, on_query)
        self._log = session.declare_publisher(wire.OPERATOR_LOG_KEY, **zenoh_config.record_qos())

    def waited(self) -> float | None:
        """[s] of wall time the oldest pending query has waited; None when none waits."""
        try:
            since = self._pending[0][0]
        except IndexError:
            return None
        return time.monotonic() - since

    def drain(self, core: PlannerCore, now: float) -> list[msgspec.Struct]:
        """Answer every pending query at sim time `now` [s]; the messages to publish."""
        out: list[msgspec.Struct] = []
        while self._pending:
            _since, query = self._pending.popleft()
            with query:
                out.extend(self._answer(core, query, now))
        return out

    def _answer(self, core: PlannerCore, query: Any, now: float) -> list[msgspec.Struct]:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        zid = querier_zid(query)
        out: list[msgspec.Struct] = []
        try:
            request = decode_request(payload)
        except RequestError as exc:
            rep: OperatorReply = operator.reply(core, "?", False, str(exc)[:500], now)
            event = OperatorEvent(
                stamp=now,
                operator="",
                querier=zid,
                wall=time.time(),
                raw=payload[:200].decode("utf-8", "replace"),
                reply=rep,
            )
        else:
            rep, out = operator.apply(core, request, now)
            self.commit(now)
            event = OperatorEvent(
                stamp=now,
                operator=request.operator,
                querier=zid,
                wall=time.time(),
                request=request,
                reply=rep,
            )
        self._log.put(wire.encode(event))  # logged before the operator hears the answer
        query.reply(wire.OPERATOR_REQUEST_KEY, wire.encode(rep))
        return out


def _busy(query: Any) -> None:
    """The answer to a query that found the queue full: rejected, nothing changed."""
    rep = OperatorReply(
        stamp=0.0, op="?", accepted=False, reason=f"busy: {QUEUE} requests are waiting"
    )
    with query:
        query.reply(wire.OPERATOR_REQUEST_KEY, wire.encode(rep))


def declare(session: Any, wake: Callable[[], None] = lambda: None) -> OperatorPort:
    """Declare the operator queryable on `session`; `wake` is called (on Zenoh's thread)
    when a query arrives (see the module docstring)."""
    return OperatorPort(session, wake)
