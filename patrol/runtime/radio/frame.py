"""A radio datagram: header, then the AEAD-sealed key expression and payload.

Layout (network byte order)::

    version  u8    FORMAT
    dir      u8    GROUND_TO_UAV or UAV_TO_GROUND
    key_id   u32   which UAV's radio key sealed it (keys.RadioKey.key_id)
    session  u32   24 random bits the sender drew at its start (the top byte zero)
    seq      u64   the sender's sequence number in this direction
    sealed   ...   ChaCha20-Poly1305 of (u16 length, key expression, payload), 16-byte tag

The header is the associated data (authenticated, not encrypted). The 96-bit nonce is
the direction byte, the session's three bytes and the sequence number: the two
directions share the UAV's key and never a nonce; a sender never repeats a sequence
number (``Sequencer``); and a sender restarted with the wall clock set back, whose
numbers then run over its last run's, still uses other nonces unless it drew the same
session (one chance in 2^24). Pure: no I/O, no clock, no random draw.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

FORMAT = 1
GROUND_TO_UAV = 0
UAV_TO_GROUND = 1
HEADER = struct.Struct("!BBIIQ")
SESSIONS = 1 << 24
KEY_LEN = struct.Struct("!H")
TAG = 16  # [bytes] Poly1305
MAX_DATAGRAM = 1400  # [bytes] under a radio's usual MTU: one sample never fragments


class FrameError(ValueError):
    """A datagram that cannot be this bridge's: its reason, one line."""


@dataclass(frozen=True)
class Header:
    direction: int
    key_id: int
    session: int  # in [0, SESSIONS)
    seq: int

    def nonce(self) -> bytes:
        session = self.session.to_bytes(3, "big")
        return bytes([self.direction]) + session + self.seq.to_bytes(8, "big")


class Sealer:
    """Seals and opens the datagrams of one radio key (32 bytes)."""

    def __init__(self, key: bytes) -> None:
        from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

        self._aead = ChaCha20Poly1305(key)

    def seal(self, h: Header, key_expr: str, payload: bytes) -> bytes:
        """The datagram carrying `payload` on `key_expr`; FrameError if it is too long."""
        k = key_expr.encode()
        plain = KEY_LEN.pack(len(k)) + k + payload
        head = HEADER.pack(FORMAT, h.direction, h.key_id, h.session, h.seq)
        if len(head) + len(plain) + TAG > MAX_DATAGRAM:
            raise FrameError(f"{key_expr}: {len(payload)} bytes do not fit one datagram")
        return head + self._aead.encrypt(h.nonce(), plain, head)

    def open(self, h: Header, datagram: bytes) -> tuple[str, bytes]:
        """(key expression, payload) of a datagram whose header is `h` (``header``);
        FrameError if it fails authentication or its content does not parse."""
        from cryptography.exceptions import InvalidTag

        head, sealed = datagram[: HEADER.size], datagram[HEADER.size :]
        try:
            plain = self._aead.decrypt(h.nonce(), sealed, head)
        except InvalidTag:
            raise FrameError("fails authentication (forged, or sealed with another key)") from None
        if len(plain) < KEY_LEN.size:
            raise FrameError("sealed content too short")
        (n,) = KEY_LEN.unpack_from(plain)
        if KEY_LEN.size + n > len(plain):
            raise FrameError("sealed key expression overruns the datagram")
        try:
            key_expr = plain[KEY_LEN.size : KEY_LEN.size + n].decode()
        except UnicodeDecodeError:
            raise FrameError("sealed key expression is not UTF-8") from None
        return key_expr, plain[KEY_LEN.size + n :]


def header(datagram: bytes) -> Header:
    """The header of `datagram`, unauthenticated yet; FrameError if it is not one."""
    if len(datagram) < HEADER.size + TAG:
        raise FrameError(f"{len(datagram)} bytes: shorter than a header and a tag")
    version, direction, key_id, session, seq = HEADER.unpack_from(datagram)
    if version != FORMAT:
        raise FrameError(f"format {version}, not {FORMAT}")
    if direction not in (GROUND_TO_UAV, UAV_TO_GROUND):
        raise FrameError(f"direction {direction} is neither")
    if session >= SESSIONS:
        raise FrameError(f"session {session} is not 24 bits")
    return Header(direction, key_id, session, seq)


class Sequencer:
    """A sender's sequence numbers: microseconds of wall time at the first, then each one
    above the last and never behind the wall clock. A restarted sender so continues above
    what it sent before (the receiver's window and the nonce both need that), as MAVLink 2
    signing's timestamp does; `now_us` is given, not read."""

    def __init__(self) -> None:
        self.last = 0

    def next(self, now_us: int) -> int:
        self.last = max(self.last + 1, now_us)
        return self.last
