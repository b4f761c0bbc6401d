"""QoS profiles as rosbag2 (metadata version 9, Jazzy) serialises them.

Each topic's channel carries ``offered_qos_profiles``: a YAML sequence with one map per publisher
seen when the topic was subscribed, policies as rmw's lower-case names, durations as
``{sec, nsec}`` (infinite = ``{sec: 9223372036, nsec: 854775807}``). ``rosbags`` and rosbag2's
player read it to offer the same QoS on replay.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import yaml

# libyaml's parser where PyYAML has it: the pure-Python one takes ~15 ms for one QoS list.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_yaml(text: str) -> Any:
    """``yaml.safe_load``, with libyaml when available."""
    return yaml.load(text, Loader=_LOADER)

INFINITE_NS = 9_223_372_036_854_775_807     # RMW_DURATION_INFINITE as nanoseconds
NS_PER_S = 1_000_000_000

HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
              "best_available")


@dataclass(frozen=True)
class QosProfile:
    """One publisher's offered QoS; names as rmw's ``*_to_str`` gives them."""

    history: str = "unknown"          # Fast DDS does not report a remote publisher's history
    depth: int = 0
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = "automatic"
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for field, allowed in (("history", HISTORY), ("reliability", RELIABILITY),
                               ("durability", DURABILITY), ("liveliness", LIVELINESS)):
            if getattr(self, field) not in allowed:
                raise ValueError(f"QoS {field} {getattr(self, field)!r} is not one of {allowed}")
        if self.depth < 0:
            raise ValueError(f"QoS depth must be >= 0, got {self.depth}")

    @property
    def latched(self) -> bool:
        return self.durability == "transient_local"


# ----------------------------------------------------------------------------- YAML writing
_PLAIN = re.compile(r"^[A-Za-z0-9_/][A-Za-z0-9_/.\-]*$")
_YAML_WORDS = {"true", "false", "yes", "no", "on", "off", "null", "~", "y", "n"}


def scalar(value: object) -> str:
    """One YAML scalar as yaml-cpp writes it: plain where that reads back as the same string,
    double-quoted otherwise."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    text = str(value)
    if (_PLAIN.match(text) and text.lower() not in _YAML_WORDS
            and not re.match(r"^[-+]?(\d|\.\d)", text)):
        return text
    return json.dumps(text)


def _duration(ns: int) -> dict[str, int]:
    return {"sec": ns // NS_PER_S, "nsec": ns % NS_PER_S}


def profile_dict(p: QosProfile) -> dict[str, Any]:
    return {
        "history": p.history, "depth": p.depth, "reliability": p.reliability,
        "durability": p.durability, "deadline": _duration(p.deadline_ns),
        "lifespan": _duration(p.lifespan_ns), "liveliness": p.liveliness,
        "liveliness_lease_duration": _duration(p.liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": p.avoid_ros_namespace_conventions,
    }


def emit_block(value: Any, indent: int = 0) -> list[str]:
    """Block-style YAML lines in yaml-cpp's layout (two-space indents; a sequence of maps
    written ``- key: v`` with the map's other keys aligned under the first)."""
    pad = " " * indent
    if isinstance(value, dict):
        if not value:
            return [pad + "{}"]
        lines: list[str] = []
        for k, v in value.items():
            if isinstance(v, (dict, list)) and v:
                lines.append(f"{pad}{scalar(k)}:")
                lines += emit_block(v, indent + 2)
            elif v is None:
                lines.append(f"{pad}{scalar(k)}: ~")
            elif isinstance(v, dict):
                lines.append(f"{pad}{scalar(k)}: {{}}")
            elif isinstance(v, list):
                lines.append(f"{pad}{scalar(k)}: []")
            else:
                lines.append(f"{pad}{scalar(k)}: {scalar(v)}")
        return lines
    if isinstance(value, list):
        if not value:
            return [pad + "[]"]
        lines = []
        for item in value:
            sub = emit_block(item, indent + 2)
            first = sub[0][indent + 2:]
            lines.append(f"{pad}- {first}")
            lines += sub[1:]
        return lines
    return [pad + scalar(value)]


def qos_yaml(profiles: Sequence[QosProfile]) -> str:
    """``offered_qos_profiles`` text of a channel (``[]`` for none, no trailing newline, as
    yaml-cpp's ``Dump``)."""
    return "\n".join(emit_block([profile_dict(p) for p in profiles]))


# ----------------------------------------------------------------------------- YAML reading
def _ns(node: Any) -> int:
    if isinstance(node, dict):
        return int(node.get("sec", 0)) * NS_PER_S + int(node.get("nsec", 0))
    return INFINITE_NS


_OLD_ENUMS = {   # metadata version <= 8 wrote rmw's enum values as integers
    "history": HISTORY, "reliability": RELIABILITY[:4], "durability": DURABILITY[:4],
    "liveliness": ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown"),
}


def _policy(item: dict[str, Any], key: str, default: str) -> str:
    v = item.get(key, default)
    if isinstance(v, int) and not isinstance(v, bool):
        names = _OLD_ENUMS[key]
        return names[v] if 0 <= v < len(names) else "unknown"
    return str(v).lower()


def parse_qos_yaml(text: str) -> list[QosProfile]:
    """The profiles of an ``offered_qos_profiles`` text (version 9 names or older integers);
    ``ValueError`` if it is not such a list."""
    if not text.strip():
        return []
    try:
        items = load_yaml(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"offered_qos_profiles is not YAML: {exc}") from None
    return parse_qos_list(items)


def parse_qos_list(items: Any) -> list[QosProfile]:
    """The profiles of an already parsed ``offered_qos_profiles`` list (``None``: none)."""
    if items is None:
        return []
    if not isinstance(items, list) or not all(isinstance(i, dict) for i in items):
        raise ValueError("offered_qos_profiles is not a list of maps")
    out = []
    for item in items:
        try:
            out.append(QosProfile(
                history=_policy(item, "history", "unknown"), depth=int(item.get("depth", 0)),
                reliability=_policy(item, "reliability", "reliable"),
                durability=_policy(item, "durability", "volatile"),
                deadline_ns=_ns(item.get("deadline")), lifespan_ns=_ns(item.get("lifespan")),
                liveliness=_policy(item, "liveliness", "automatic"),
                liveliness_lease_duration_ns=_ns(item.get("liveliness_lease_duration")),
                avoid_ros_namespace_conventions=bool(
                    item.get("avoid_ros_namespace_conventions", False))))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"offered_qos_profiles entry {item!r}: {exc}") from None
    return out
