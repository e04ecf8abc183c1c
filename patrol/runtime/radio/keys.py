"""A UAV's radio key: the secret its two bridges share, and its id.

``patrol secure init`` writes one per UAV (patrol.runtime.secure.profile) into the UAV's
identity directory and into its ground bridge's (``bridge-UAV``), as ``radio.json``
(mode 0600)::

    {"uav": "uav1", "key_id": 2834219, "key": "<32 bytes, base64>"}

The key id is drawn at random with the key and names it in every datagram's header,
so a receiver tells a datagram of another UAV's key (refused) from a forgery. A new
profile (``--force``) draws new keys; ``--keep`` keeps them. Pure but for ``load``.
"""

from __future__ import annotations

import base64
import json
import os
from dataclasses import dataclass
from pathlib import Path

from patrol.errors import UserError

FILE = "radio.json"
KEY_BYTES = 32  # ChaCha20-Poly1305


@dataclass(frozen=True)
class RadioKey:
    uav: str
    key_id: int  # u32
    key: bytes

    def to_json(self) -> str:
        return json.dumps(
            {"uav": self.uav, "key_id": self.key_id, "key": base64.b64encode(self.key).decode()}
        )


def new(uav: str) -> RadioKey:
    """A fresh random key for `uav` (os.urandom: the kernel's CSPRNG)."""
    return RadioKey(uav, int.from_bytes(os.urandom(4), "big"), os.urandom(KEY_BYTES))


def parse(text: str, where: str) -> RadioKey:
    """The key in `text` (a ``radio.json``); UserError naming `where` if it is not one."""
    try:
        d = json.loads(text)
        key = base64.b64decode(d["key"], validate=True)
        rk = RadioKey(str(d["uav"]), int(d["key_id"]), key)
    except (ValueError, KeyError, TypeError):
        raise UserError(f"{where}: not a radio key (uav, key_id, key)") from None
    if len(rk.key) != KEY_BYTES or not 0 <= rk.key_id < 1 << 32:
        raise UserError(f"{where}: the key must be {KEY_BYTES} bytes and its id a u32")
    return rk


def load(directory: Path) -> RadioKey:
    """The radio key in an identity's directory."""
    path = directory / FILE
    if not path.is_file():
        raise UserError(f"{path}: no radio key (patrol secure init writes one per UAV)")
    return parse(path.read_text(), str(path))
