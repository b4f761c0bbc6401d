"""The per-decision belief channel of the viewer: what Foxglove's Plot panel draws.

One JSON message per /planner/decision, built from ``convert.parse_decision``'s dict. Plot
paths are then plain: ``/view/belief.p_aggressive[0]`` (the first target in lane order),
``/view/belief.p_aggressive_max``, ``/view/belief.collision_rate.pi_star``. No rclpy here: a
unit test drives it with plain dicts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

BELIEF_TOPIC = "/view/belief"
BELIEF_SCHEMA_NAME = "contingency_ros.view.Belief"

# JSON Schema (draft 2020-12) of a belief message. Foxglove uses it to list the fields in
# the Plot panel's path editor.
BELIEF_SCHEMA: dict[str, Any] = {
    "title": BELIEF_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "label": {"type": "string", "description": "decision label e<episode>/d<decision>"},
        "episode": {"type": "integer", "description": "episode index k"},
        "decision": {"type": "integer", "description": "decision index j within the episode"},
        "stamp_s": {"type": "number", "description": "sim time of the scene [s]"},
        "target_ids": {"type": "array", "items": {"type": "integer"},
                       "description": "the planner's tracks, in lane order"},
        "p_aggressive": {"type": "array", "items": {"type": "number"},
                         "description": "belief p(aggressive) of each track, as target_ids"},
        "p_aggressive_max": {"type": "number",
                             "description": "largest p(aggressive) (0 with no track)"},
        "collision_rate": {"type": "object",
                           "additionalProperties": {"type": ["number", "null"]},
                           "description": "estimated collision rate of each usable policy, "
                                          "by policy name"},
        "clear_time_s": {"type": "object",
                         "additionalProperties": {"type": ["number", "null"]},
                         "description": "estimated time to clear the intersection [s], by "
                                        "policy name"},
        "chosen": {"type": "string", "description": "chosen policy, or 'fallback'"},
        "chosen_collision_rate": {"type": ["number", "null"],
                                  "description": "estimated collision rate of what drove"},
        "source": {"type": "string", "description": "policy_node | mirror | fallback"},
        "accel_mps2": {"type": "number", "description": "commanded acceleration [m/s^2]"},
        "latency_ms": {"type": "number", "description": "scene arrival to command [ms]"},
    },
    "required": ["label", "episode", "decision", "p_aggressive", "collision_rate", "chosen"],
}


def _finite(x: float) -> float | None:
    """JSON has no NaN: an estimate that is not a number becomes null (a gap in the plot)."""
    return x if math.isfinite(x) else None


def belief_message(decision: Mapping[str, Any]) -> dict[str, Any]:
    """The belief message of one decision (``parse_decision``'s dict)."""
    belief = [float(p) for p in decision["belief"]]
    rates = {str(p["name"]): _finite(float(p["collision_rate"])) for p in decision["policies"]}
    clear = {str(p["name"]): _finite(float(p["clear_time_s"])) for p in decision["policies"]}
    chosen = str(decision["chosen"])
    if chosen in rates:
        chosen_rate = rates[chosen]
    else:   # the fallback drove: its own estimate, when the planner gave one
        chosen_rate = _finite(float(decision.get("fallback_collision_rate", math.nan)))
    return {
        "label": str(decision["label"]),
        "episode": int(decision["episode"]),
        "decision": int(decision["decision"]),
        "stamp_s": float(decision["stamp_s"]),
        "target_ids": [int(i) for i in decision["target_ids"]],
        "p_aggressive": belief,
        "p_aggressive_max": max(belief, default=0.0),
        "collision_rate": rates,
        "clear_time_s": clear,
        "chosen": chosen,
        "chosen_collision_rate": chosen_rate,
        "source": str(decision["source"]),
        "accel_mps2": float(decision["accel_mps2"]),
        "latency_ms": float(decision["latency_ms"]),
    }
