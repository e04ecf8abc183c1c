"""The planner's operator port: a Zenoh queryable answered from the planner's main loop.

Queries on ``patrol/operator/request`` wait in a queue (Zenoh's callback only
hands them over and wakes the planner's main loop, ``wake``); ``drain(core, now)``,
called once per planner step (or when a query waited with no clock tick), takes
every pending query, decodes and applies each to the core (planner.operator.apply),
saves the state once for all of them (``answer``), then publishes an ``OperatorEvent``
for each on ``patrol/operator/log``, replies with its ``OperatorReply`` and returns the
messages the changes caused, for the planner to publish like the output of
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
from patrol.wire.operator import (
    GetStatus,
    OperatorEvent,
    OperatorReply,
    Request,
    RequestError,
    decode_request,
)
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
        """``commit`` (set by the planner) saves the state after the requests changed the
        core and before the operator hears the answer, None when it is on disk (``answer``);
        ``stamp`` is the planner clock's time; ``wake`` is called on Zenoh's thread when a
        query arrives."""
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

        self.commit: Callable[[float], str | None] = lambda _now: None
        self.stamp: Callable[[], float] = lambda: 0.0  # [s] sim time now (the planner's clock)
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
        """Answer every pending query at sim time `now` [s] (``answer``: applied, saved once,
        then logged and answered); the messages to publish."""
        queries = []
        while self._pending:
            queries.append(self._pending.popleft()[1])
        if not queries:
            return []
        asked = [
            (q.payload.to_bytes() if q.payload is not None else b"", querier_zid(q))
            for q in queries
        ]
        events, out = answer(core, asked, now, self.commit, self.stamp)
        for query, event in zip(queries, events, strict=True):
            with query:
                self._log.put(wire.encode(event))  # logged before the operator hears it
                query.reply(wire.OPERATOR_REQUEST_KEY, wire.encode(event.reply))
        return out


def answer(
    core: PlannerCore,
    asked: list[tuple[bytes, str | None]],
    now: float,
    commit: Callable[[float], str | None],
    stamp: Callable[[], float],
) -> tuple[list[OperatorEvent], list[msgspec.Struct]]:
    """Apply every request of `asked` (payload, querier zid) at sim time `now` [s], then
    save the state once (``commit``: None when it is on disk, else why not); the log event
    of each (its reply inside) and the messages the changes cause.

    Accepted means recorded: nothing is answered or logged before the state is saved
    (one save for the whole batch, so a burst of requests costs one fsync, not one
    each), and an event is stamped when it is published (``stamp``: the clock's time
    then), so a recorder takes it however long the batch took. If the save fails, the
    core goes back to the state before the batch and every change is answered rejected."""
    before = core.snapshot()
    done: list[tuple[str, str | None, Request | None, OperatorReply, str]] = []
    out: list[msgspec.Struct] = []
    for payload, zid in asked:
        try:
            request = decode_request(payload)
        except RequestError as exc:
            rep = operator.reply(core, "?", False, str(exc)[:500], now)
            done.append(("", zid, None, rep, payload[:200].decode("utf-8", "replace")))
            continue
        rep, caused = operator.apply(core, request, now)
        out += caused
        done.append((request.operator, zid, request, rep, ""))
    why = commit(now)
    if why is not None:
        core.restore(before)
        out = []
        done = [_unsaved(core, d, why, now) for d in done]
    at = stamp()
    events = [
        OperatorEvent(
            stamp=max(now, at),
            operator=who,
            querier=zid,
            wall=time.time(),
            request=request,
            raw=raw,
            reply=rep,
        )
        for who, zid, request, rep, raw in done
    ]
    return events, out


def _unsaved(
    core: PlannerCore,
    done: tuple[str, str | None, Request | None, OperatorReply, str],
    why: str,
    now: float,
) -> tuple[str, str | None, Request | None, OperatorReply, str]:
    """A request of a batch whose state could not be saved: a change is rejected."""
    who, zid, request, rep, raw = done
    if rep.accepted and not isinstance(request, GetStatus):
        reason = f"not saved, so not done: the planner's checkpoint cannot be written ({why})"
        rep = operator.reply(core, rep.op, False, reason[:500], now)
    return who, zid, request, rep, raw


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
