"""Secure profile: a private CA, a certificate per process, Zenoh configs, the router's ACL.

``patrol secure init DIR [--uavs uav1,uav2]`` (patrol.cli.secure) writes a profile
(``profile``): for every identity its certificate (``certs``; the certificate's common
name is the identity) and its Zenoh config, and the router's config with the access
rules (``acl``). Each process then opens its session with its own identity
(``--secure DIR``, patrol.runtime.zenoh_config).

Identities: ``router``, ``sim``, ``planner``, ``recorder``, ``operator``, ``live``
(the Foxglove bridge: reads everything, relays operator requests) and one per UAV
(``uav1`` ...), and for each UAV's radio its router ``router-UAV`` and its ground bridge
``bridge-UAV`` (patrol.runtime.radio); ``replay`` only with ``--replay`` (it may publish
every topic, so a live deployment should not issue it).

Runtime needs only zenoh (the configs carry the PEM material base64-encoded);
``cryptography`` (the ``secure`` extra) is imported by ``init`` alone, so a companion
computer can run its onboard with its own identity directory and nothing else.
"""

from __future__ import annotations

from patrol.errors import UserError

ROUTER = "router"
SIM = "sim"
PLANNER = "planner"
RECORDER = "recorder"
OPERATOR = "operator"
REPLAY = "replay"
LIVE = "live"
ROLES = (ROUTER, SIM, PLANNER, RECORDER, OPERATOR, REPLAY, LIVE)
# a UAV's radio identities (patrol.runtime.radio): its own router, its ground bridge
RADIO_PREFIXES = ("router-", "bridge-")


def uav_router(uav: str) -> str:
    return f"router-{uav}"


def ground_bridge(uav: str) -> str:
    return f"bridge-{uav}"


class SecureError(UserError):
    """A mistake in the secure profile's inputs or files: one line, exit status 2."""
