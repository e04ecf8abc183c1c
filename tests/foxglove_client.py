"""A small client of the Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1``), for tests.

Written from the protocol specification (foxglove/ws-protocol, docs/spec.md),
not from the SDK, so the tests check what a Foxglove app would see: JSON
text frames (serverInfo, advertise, advertiseServices, serviceCallFailure,
subscribe), binary frames with a one-byte opcode (0x01 message data: u32
subscription id, u64 log time [ns], payload; 0x03 service call response:
u32 service id, u32 call id, u32 encoding length, encoding, payload; client
0x02 service call request, the same layout). Little endian throughout.

A reader thread files every frame; the test's thread subscribes and calls.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02
OP_SERVICE_CALL_RESPONSE = 0x03
OP_SERVICE_CALL_REQUEST = 0x02  # client -> server


class FoxgloveClient:
    def __init__(self, url: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        self._stack = ExitStack()
        while True:  # the server may not listen yet: retry against a deadline
            try:
                self.ws: ClientConnection = self._stack.enter_context(
                    connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=5)
                )
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.subprotocol = self.ws.subprotocol
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel
        self.services: dict[str, dict[str, Any]] = {}  # name -> advertised service
        self.messages: dict[int, list[tuple[int, bytes]]] = {}  # subscription -> [(ns, payload)]
        self.time_ns: int | None = None
        self.times: list[int] = []  # every time message [ns], in order
        self.calls: dict[int, tuple[str, Any]] = {}  # call id -> ("ok", bytes) | ("fail", str)
        self._subs: dict[str, int] = {}
        self._next = 1
        self._cv = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    # --- reading --------------------------------------------------------------
    def _read(self) -> None:
        try:
            for frame in self.ws:
                with self._cv:
                    if isinstance(frame, str):
                        self._text(json.loads(frame))
                    else:
                        self._binary(frame)
                    self._cv.notify_all()
        except ConnectionClosed:
            pass

    def _text(self, d: dict[str, Any]) -> None:
        op = d["op"]
        if op == "serverInfo":
            self.server_info = d
        elif op == "advertise":
            for c in d["channels"]:
                self.channels[c["topic"]] = c
        elif op == "advertiseServices":
            for s in d["services"]:
                self.services[s["name"]] = s
        elif op == "serviceCallFailure":
            self.calls[d["callId"]] = ("fail", d["message"])

    def _binary(self, b: bytes) -> None:
        op = b[0]
        if op == OP_MESSAGE_DATA:
            sub, t = struct.unpack_from("<IQ", b, 1)
            self.messages.setdefault(sub, []).append((t, bytes(b[13:])))
        elif op == OP_TIME:
            (self.time_ns,) = struct.unpack_from("<Q", b, 1)
            self.times.append(self.time_ns)
        elif op == OP_SERVICE_CALL_RESPONSE:
            _sid, call, n = struct.unpack_from("<III", b, 1)
            self.calls[call] = ("ok", bytes(b[13 + n :]))

    def wait(self, pred: Callable[[], bool], what: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        with self._cv:
            while not pred():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
                self._cv.wait(min(left, 0.5))

    # --- requests -------------------------------------------------------------
    def subscribe(self, topic: str) -> int:
        """Subscribe to an advertised topic (waits for its advertisement); the subscription id."""
        self.wait(lambda: topic in self.channels, f"channel {topic}")
        with self._cv:
            sub = self._next
            self._next += 1
            self._subs[topic] = sub
            chan = self.channels[topic]["id"]
        self.ws.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": chan}]})
        )
        return sub

    def received(self, topic: str) -> list[tuple[int, bytes]]:
        with self._cv:
            return list(self.messages.get(self._subs[topic], []))

    def call(self, name: str, body: bytes, timeout: float = 60.0) -> tuple[str, Any]:
        """Call a service; ("ok", response payload) or ("fail", the server's message)."""
        self.wait(lambda: name in self.services, f"service {name}")
        with self._cv:
            call = self._next
            self._next += 1
            sid = self.services[name]["id"]
        enc = b"json"
        self.ws.send(
            struct.pack("<BIII", OP_SERVICE_CALL_REQUEST, sid, call, len(enc)) + enc + body
        )
        self.wait(lambda: call in self.calls, f"the reply to {name}", timeout)
        return self.calls[call]

    def close(self) -> None:
        self._stack.close()
        self._reader.join(10)
