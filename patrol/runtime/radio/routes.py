"""Which key expressions each side of a UAV's radio sends, and may receive.

The UAV sends its own pose; the ground sends that UAV its target and its peers' poses
and vehicle states (the latest-value streams of the control loop: patrol.runtime.
zenoh_config.stream_qos). Everything else stays on the routers' TLS link. A receiver
takes from the other side only what that side may send for this UAV: a datagram on any
other key is refused (``allowed``), whoever sealed it. Pure.
"""

from __future__ import annotations

from patrol import wire

UAV, GROUND = "uav", "ground"
SIDES = (UAV, GROUND)


def subscriptions(side: str, uav: str) -> list[str]:
    """What the bridge on `side` of `uav`'s radio subscribes to (and then sends, where
    ``sends`` agrees: the ground's wildcards also match the UAV's own keys)."""
    if side == UAV:
        return [wire.pose_key(uav)]
    return [wire.target_key(uav), wire.ALL_POSES, wire.ALL_STATES]


def sends(side: str, uav: str, key: str) -> bool:
    """Whether the bridge on `side` of `uav`'s radio sends a sample on `key`."""
    return allowed(GROUND if side == UAV else UAV, uav, key)


def allowed(side: str, uav: str, key: str) -> bool:
    """Whether the bridge on `side` of `uav`'s radio may take a sample on `key` from the
    other side."""
    if "*" in key or "$" in key:  # a sample's key is concrete: no wildcard
        return False
    if side == GROUND:
        return key == wire.pose_key(uav)
    if key == wire.target_key(uav):
        return True
    peer = wire.uav_of_key(key)
    if peer is None or peer == uav:
        return False
    return key in (wire.pose_key(peer), wire.state_key(peer))
