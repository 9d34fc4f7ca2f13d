"""zenoh access control for a fleet: each vehicle's identity may put only on its own ``out`` key
and hear only its own ``in`` key; the guidance identity may hear every ``out`` and put on every
``in``. Everything else is denied.

The same table serves a zenohd router (``router.json5``, for clients) and the guidance
service's own session in peer mode, which then enforces it on the vehicles that connect to it.
Rules name the message (``put``, ``declare_subscriber``) and the flow as zenoh sees it from the
enforcing node: *ingress* is what a party sends to it, *egress* what it forwards to that party.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from protocol import keys

GUIDANCE_USER = "guidance"


def _rule(rule_id: str, message: str, flow: str, key_expr: str) -> dict[str, Any]:
    return {
        "id": rule_id,
        "messages": [message],
        "flows": [flow],
        "permission": "allow",
        "key_exprs": [key_expr],
    }


def fleet_access_control(
    vehicles: Iterable[str], guidance_user: str = GUIDANCE_USER
) -> dict[str, Any]:
    """The access-control table for ``vehicles`` (each one's zenoh user is its name)."""
    rules = [
        _rule("guidance-puts-in", "put", "ingress", keys.ALL_VEHICLES_IN),
        _rule("guidance-subscribes-out", "declare_subscriber", "ingress", keys.ALL_VEHICLES_OUT),
        _rule("guidance-hears-out", "put", "egress", keys.ALL_VEHICLES_OUT),
        _rule("guidance-sees-in-subscribers", "declare_subscriber", "egress", keys.ALL_VEHICLES_IN),
        # that someone subscribes to state is no secret: each vehicle may learn it
        _rule(
            "vehicles-see-out-subscribers", "declare_subscriber", "egress", keys.ALL_VEHICLES_OUT
        ),
    ]
    subjects = [{"id": "guidance", "usernames": [guidance_user]}]
    policies = [
        {
            "id": "guidance",
            "subjects": ["guidance"],
            "rules": [r["id"] for r in rules[:4]],
        }
    ]
    for name in vehicles:
        own = [
            _rule(f"{name}-puts-out", "put", "ingress", keys.vehicle_out(name)),
            _rule(f"{name}-subscribes-in", "declare_subscriber", "ingress", keys.vehicle_in(name)),
            _rule(f"{name}-hears-in", "put", "egress", keys.vehicle_in(name)),
        ]
        rules += own
        subjects.append({"id": f"vehicle-{name}", "usernames": [name]})
        policies.append(
            {
                "id": f"vehicle-{name}",
                "subjects": [f"vehicle-{name}"],
                "rules": [r["id"] for r in own] + ["vehicles-see-out-subscribers"],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
