"""Messages as YAML-ish text, the way ``ros2 topic echo`` prints them: one ``key: value`` per
field, nested messages indented, arrays as ``- item`` lines (long ones cut), ``---`` between
messages."""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Any

_PLAIN = re.compile(r"^[A-Za-z_/][A-Za-z0-9_/.\-]*$")
_WORDS = {"true", "false", "yes", "no", "on", "off", "null", "~", "y", "n"}


def text_scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return ".nan"
        if math.isinf(value):
            return ".inf" if value > 0 else "-.inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    s = str(value)
    if s and _PLAIN.match(s) and s.lower() not in _WORDS:
        return s
    return "'" + s.replace("'", "''") + "'"


def _fields(obj: Any) -> list[str] | None:
    slots = getattr(type(obj), "__slots__", None)
    if slots is None or isinstance(obj, (str, bytes)):
        return None
    return [s for s in slots if not s.startswith("_")]


def format_value(obj: Any, indent: int = 0, max_items: int = 64) -> Iterator[str]:
    """Lines for one decoded message (an object with ``__slots__``, as ``mcap_ros2`` builds)."""
    pad = "  " * indent
    names = _fields(obj)
    if names is None:
        yield pad + text_scalar(obj)
        return
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, (bytes, bytearray)):
            value = list(value)
        if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
            items = list(value.tolist() if hasattr(value, "tolist") else value)
            if not items:
                yield f"{pad}{name}: []"
                continue
            yield f"{pad}{name}:"
            for item in items[:max_items]:
                sub = _fields(item)
                if sub is None:
                    yield f"{pad}- {text_scalar(item)}"
                else:
                    lines = list(format_value(item, indent + 1, max_items))
                    yield f"{pad}- {lines[0].lstrip()}"
                    yield from lines[1:]
            if len(items) > max_items:
                yield f"{pad}- '... {len(items) - max_items} more'"
        elif _fields(value) is not None:
            yield f"{pad}{name}:"
            yield from format_value(value, indent + 1, max_items)
        else:
            yield f"{pad}{name}: {text_scalar(value)}"


def stamp_text(ns: int) -> str:
    """``Dec 14 2025 03:32:12.123456789 (1765683132.123456789)`` (UTC), as ``ros2 bag info``."""
    sec, nsec = divmod(ns, 1_000_000_000)
    when = datetime.fromtimestamp(sec, tz=UTC).strftime("%b %d %Y %H:%M:%S")
    return f"{when}.{nsec:09d} ({sec}.{nsec:09d})"


def message_header(topic: str, type_name: str, log_time_ns: int, t0_ns: int) -> str:
    sec, nsec = divmod(log_time_ns, 1_000_000_000)
    return (f"# {topic}  {type_name}  log time {sec}.{nsec:09d} "
            f"(+{(log_time_ns - t0_ns) / 1e9:.3f} s)")
