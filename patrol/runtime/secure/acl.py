"""The router's access rules, as data: who may put, subscribe, query, answer and watch what.

Access control (on the router, Zenoh's ``access_control``): default deny; rules by
certificate common name; ingress (what a client may send to the router) and egress
(what the router may forward to it) are separate rules. Pitfalls from the Zenoh
manual and its source (zenoh/src/net/routing/interceptor/) that shape the rules:

- A rule allows a message when one of its key expressions *includes* the message's
  key expression. A subscriber on ``patrol/uav/*/pose`` needs a rule on that
  expression (or wider), not one per UAV.
- A denied put is dropped silently: the publisher gets no error. The attack tests
  therefore look at what reached the subscribers, never at the publisher.
- A publisher in client mode only sends where the router declared a matching
  subscriber (Zenoh 1.x interests), a querier where it declared a queryable: without
  ``declare_subscriber`` on egress a permitted put never leaves the publisher. The
  declarations it sees are the subscribers' own expressions (``patrol/**`` from the
  recorder), so that egress rule is on ``patrol/**``, and it is given to every
  identity: who subscribes to what is visible to the team, not the data. Every
  client's puts and queries then reach the router, and the ingress rules alone
  decide (what the attack tests exercise).
- Queries and liveliness are their own message kinds: ``query``/``reply``/
  ``declare_queryable`` for the operator port; ``liveliness_token``,
  ``declare_liveliness_subscriber`` and ``liveliness_query`` for the tokens.
- Multicast transports bypass the ACL: scouting and multicast links are off
  (patrol.runtime.secure.profile).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from patrol import wire
from patrol.runtime.secure import (
    LIVE,
    OPERATOR,
    PLANNER,
    RECORDER,
    REPLAY,
    SIM,
    ground_bridge,
    uav_router,
)


@dataclass(frozen=True)
class Grants:
    """What one identity may do, as Zenoh key expressions."""

    put: tuple[str, ...] = ()  # publishes on
    sub: tuple[str, ...] = ()  # subscribes to
    queryable: tuple[str, ...] = ()  # answers queries on
    query: tuple[str, ...] = ()  # sends queries on
    token: tuple[str, ...] = ()  # declares liveliness tokens on
    alive: tuple[str, ...] = ()  # watches liveliness tokens on
    # the subscribers and queryables it is told of (None: every one, ``patrol/**``): what a
    # UAV's router sends over its radio's TLS link is only what the ground has asked for
    told: tuple[str, ...] | None = None


def grants(
    uavs: Sequence[str], replay: bool = False, extra: dict[str, Grants] | None = None
) -> dict[str, Grants]:
    """Who may do what: the team's data flow, nothing more."""
    p = wire.PREFIX
    g: dict[str, Grants] = {
        SIM: Grants(
            put=(wire.state_key("*"), wire.CLOCK_KEY),
            # the clock too: a tick of another run (same profile, same router) stops it
            sub=(wire.command_key("*"), wire.CLOCK_KEY),
            token=(wire.alive_key("sim", "sim"),),
            alive=(wire.ALL_ALIVE,),
        ),
        PLANNER: Grants(
            put=(
                wire.ALL_TARGETS,
                wire.ASSIGNMENT_KEY,
                wire.CONFLICT_KEY,
                wire.OPERATOR_LOG_KEY,
                wire.REMOVED_KEY,  # the operator removed a silent vehicle
            ),
            # every vehicle's own telemetry too, and the statuses: a silent UAV's position
            # and its "landed" (planner.core, silent UAVs)
            sub=(wire.CLOCK_KEY, wire.ALL_POSES, wire.ALL_STATES, wire.ALL_STATUS),
            queryable=(wire.OPERATOR_REQUEST_KEY,),
            token=(wire.alive_key("planner", "planner"),),
            # the recorder's: the planner joins once it is heard (planner/node.py --wait)
            alive=(wire.alive_key("onboard", "*"), wire.alive_key("recorder", "recorder")),
        ),
        # everything in, nothing out (its token tells the sim it is ready to record)
        RECORDER: Grants(
            sub=(wire.ALL_KEYS,),
            token=(wire.alive_key("recorder", "recorder"),),
            alive=(wire.ALL_ALIVE,),
        ),
        # the planner's operator port, and take-off / land at each onboard (MAVLink link)
        OPERATOR: Grants(query=(wire.OPERATOR_REQUEST_KEY, wire.vehicle_key("*"))),
        # the Foxglove bridge (python -m live): reads everything, relays operator requests
        LIVE: Grants(
            sub=(wire.ALL_KEYS,),
            query=(wire.OPERATOR_REQUEST_KEY,),
            token=(wire.alive_key("live", "live"),),
        ),
    }
    for u in uavs:
        g[u] = Grants(
            put=(wire.pose_key(u), wire.status_key(u), wire.command_key(u)),
            # the clock: every stamp is checked against it (patrol.runtime.clock), and the
            # MAVLink link stamps its poses with it (without it the link never commands)
            # every vehicle's telemetry (its own state, and its peers' as a pose source that
            # does not die with their onboard), the peers' statuses ("landed") and the
            # planner's removals: a silent peer (onboard.core)
            sub=(
                wire.ALL_POSES,
                wire.target_key(u),
                wire.ALL_STATES,
                wire.CLOCK_KEY,
                wire.ALL_STATUS,
                wire.REMOVED_KEY,
            ),
            token=(wire.alive_key("onboard", u),),
            alive=(wire.alive_key("onboard", "*"),),
            queryable=(wire.vehicle_key(u),),  # take-off / land requests (onboard/vehicle_ops.py)
        )
        g |= radio_grants(u)
    if replay:
        g[REPLAY] = Grants(put=(f"{p}/**",))
    return g | (extra or {})


def radio_grants(u: str) -> dict[str, Grants]:
    """The two identities of UAV `u`'s radio (patrol.runtime.radio): its router, joined to
    the ground's over TLS, and its ground bridge. The bridge carries the latest-value
    streams (its pose up; its target, its peers' poses and states down), so the router's
    TLS link carries none of them, nor the vehicle's own clock, state and commands (they
    stay on the UAV): only its status, its take-off/land port, its onboard's token and
    the planner's removals."""
    return {
        uav_router(u): Grants(
            put=(wire.status_key(u),),
            sub=(wire.ALL_STATUS, wire.REMOVED_KEY),
            queryable=(wire.vehicle_key(u),),
            token=(wire.alive_key("onboard", u),),
            alive=(wire.alive_key("onboard", "*"),),
            told=(wire.ALL_STATUS,),
        ),
        ground_bridge(u): Grants(
            put=(wire.pose_key(u),),
            sub=(wire.target_key(u), wire.ALL_POSES, wire.ALL_STATES),
        ),
    }


def _rule(rid: str, flow: str, messages: list[str], keys: Iterable[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": sorted(set(keys)),
    }


def acl(
    uavs: Sequence[str], replay: bool = False, extra: dict[str, Grants] | None = None
) -> dict[str, Any]:
    """The router's ``access_control`` section: default deny, one subject per common name."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for name, gr in grants(uavs, replay, extra).items():
        # Every identity learns of the team's subscribers and queryables (where they are,
        # not what they carry): its publishers and queriers then send, and the ingress rules
        # below are what stops a message (module docstring; the attack tests rely on it).
        mine: list[dict[str, Any]] = [
            _rule(
                f"{name}-match",
                "egress",
                ["declare_subscriber", "declare_queryable"],
                # (an extra identity's keys may lie outside patrol/**)
                [wire.ALL_KEYS, *gr.put, *gr.query] if gr.told is None else gr.told,
            )
        ]
        if gr.put:
            mine.append(_rule(f"{name}-put", "ingress", ["put"], gr.put))
        if gr.sub:
            mine.append(_rule(f"{name}-sub", "ingress", ["declare_subscriber"], gr.sub))
            mine.append(_rule(f"{name}-sub-data", "egress", ["put"], gr.sub))
        if gr.queryable:
            mine.append(
                _rule(f"{name}-queryable", "ingress", ["declare_queryable", "reply"], gr.queryable)
            )
            mine.append(_rule(f"{name}-queryable-in", "egress", ["query"], gr.queryable))
        if gr.query:
            mine.append(_rule(f"{name}-query", "ingress", ["query"], gr.query))
            mine.append(_rule(f"{name}-query-reply", "egress", ["reply"], gr.query))
        if gr.token:
            mine.append(_rule(f"{name}-token", "ingress", ["liveliness_token"], gr.token))
        if gr.alive:
            mine.append(
                _rule(
                    f"{name}-alive",
                    "ingress",
                    ["declare_liveliness_subscriber", "liveliness_query"],
                    gr.alive,
                )
            )
            mine.append(_rule(f"{name}-alive-tokens", "egress", ["liveliness_token"], gr.alive))
        rules += mine
        subjects.append({"id": f"cn-{name}", "cert_common_names": [name]})
        policies.append(
            {"id": f"{name}", "rules": [r["id"] for r in mine], "subjects": [f"cn-{name}"]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
