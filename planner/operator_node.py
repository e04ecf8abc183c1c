"""The planner's operator port: a Zenoh queryable answered from the planner's main loop.

Queries on ``patrol/operator/request`` wait in a FIFO channel (Zenoh's
callback only hands them over); ``drain(core, now)``, called once per planner
step, takes every pending query, decodes it, applies it to the core
(planner.operator.apply), publishes an ``OperatorEvent`` on
``patrol/operator/log``, replies with the ``OperatorReply`` and returns the
messages the change caused, for the planner to publish like the output of
``core.step``. The querier's Zenoh session id is logged when the query
carries source info (``patrol op`` attaches it).

In planner/node.py::

    port = operator_node.declare(session)        # after the session is open
    publish(port.drain(core, now))               # every step, before core.step
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import msgspec

from patrol import wire
from patrol.wire.operator import OperatorEvent, OperatorReply, RequestError, decode_request
from planner import operator
from planner.core import PlannerCore

QUEUE = 64  # pending operator queries held between two planner steps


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

    def __init__(self, session: Any, queue: int = QUEUE) -> None:
        """``commit`` (set by the planner) runs after a request changed the core and before
        the operator hears the answer: an accepted change is on disk when it is confirmed."""
        import zenoh

        self.commit: Callable[[float], None] = lambda _now: None
        self._queryable = session.declare_queryable(
            wire.OPERATOR_REQUEST_KEY, zenoh.handlers.FifoChannel(queue)
        )
        self._log = session.declare_publisher(wire.OPERATOR_LOG_KEY)

    def drain(self, core: PlannerCore, now: float) -> list[msgspec.Struct]:
        """Answer every pending query at sim time `now` [s]; the messages to publish."""
        out: list[msgspec.Struct] = []
        while True:
            query = self._queryable.try_recv()
            if query is None:
                return out
            with query:
                out.extend(self._answer(core, query, now))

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


def declare(session: Any) -> OperatorPort:
    """Declare the operator queryable on `session` (see the module docstring)."""
    return OperatorPort(session)
