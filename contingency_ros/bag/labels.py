"""Which episode (and decision) a serialized message belongs to, read off its CDR bytes without
decoding it: the stack labels every per-decision message ``e<episode>/d<decision>``.

* a message whose first field is a ``std_msgs/Header`` followed by ``uint32 episode`` and
  ``uint32 decision`` (contingency_msgs/PerceivedScene, GroundTruth, PolicyAction,
  PlannerDecision): those two fields, right after ``header.frame_id`` (at the next multiple of
  4 from the start of the CDR body); with ``uint32 episode`` only (EpisodeEvent): the episode;
* another message whose first field is a ``std_msgs/Header`` (AccelStamped, JointState...): the
  label is ``header.frame_id``, at byte 12 (after the 4-byte encapsulation and the stamp);
* a ``std_msgs/*MultiArray`` (observation, action): the label of ``layout.dim[0]``, at byte 8;
* a ``std_msgs/String`` holding JSON (``/sim/episode``, ``/planner/decision`` in older bags):
  its ``"label"`` or ``"episode"`` field.

The recorder uses this to put a message that arrives after its episode's end event (another
process's last decision) into that episode's file; anything else goes by arrival.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable

from .msgdefs import header_first, split_schema

Label = tuple[int, int | None]           # (episode, decision or None)
LabelReader = Callable[[bytes], Label | None]

_LABEL = re.compile(r"^e(\d{1,9})/d(\d{1,9})$")
_JSON_LABEL = re.compile(rb'"label"\s*:\s*"e(\d{1,9})/d(\d{1,9})"')
_JSON_EPISODE = re.compile(rb'"episode"\s*:\s*(\d{1,9})[,}\s]')
_U32 = {1: struct.Struct("<I"), 0: struct.Struct(">I")}     # CDR_LE / CDR_BE
_JSON_SCAN_BYTES = 512


def _cdr_string(data: bytes, offset: int) -> str | None:
    if len(data) < offset + 4 or data[1] not in _U32:
        return None
    (n,) = _U32[data[1]].unpack_from(data, offset)
    if n == 0 or n > 64 or len(data) < offset + 4 + n:
        return None
    raw = data[offset + 4: offset + 3 + n]          # n counts the terminating NUL
    try:
        return raw.decode("ascii")
    except UnicodeDecodeError:
        return None


def _after_frame_id(data: bytes) -> int | None:
    """Where the field after ``header`` starts in a header-first message: past the stamp (8
    bytes), frame_id's length (4) and characters (NUL included), aligned to 4 (CDR aligns a
    4-byte field to a multiple of 4 from the body's start, byte 4)."""
    if len(data) < 16 or data[1] not in _U32:
        return None
    (n,) = _U32[data[1]].unpack_from(data, 12)
    if n == 0 or n > len(data):
        return None
    end = 16 + n
    return end + (-(end - 4) % 4)


def header_episode_label(data: bytes) -> Label | None:
    """``(episode, decision)`` from the two ``uint32`` fields after the header
    (``std_msgs/Header header``, ``uint32 episode``, ``uint32 decision``, ...)."""
    at = _after_frame_id(data)
    if at is None or len(data) < at + 8:
        return None
    u32 = _U32[data[1]]
    return u32.unpack_from(data, at)[0], u32.unpack_from(data, at + 4)[0]


def header_episode_only_label(data: bytes) -> Label | None:
    """``(episode, None)`` from the ``uint32 episode`` field after the header."""
    at = _after_frame_id(data)
    if at is None or len(data) < at + 4:
        return None
    return _U32[data[1]].unpack_from(data, at)[0], None


def parse_label(text: str | None) -> Label | None:
    m = _LABEL.match(text) if text else None
    return (int(m.group(1)), int(m.group(2))) if m else None


def header_label(data: bytes) -> Label | None:
    """The label in ``header.frame_id`` of a header-first message."""
    return parse_label(_cdr_string(data, 12))


def multiarray_label(data: bytes) -> Label | None:
    """The label of ``layout.dim[0]`` of a ``std_msgs/*MultiArray``."""
    if len(data) < 8 or data[1] not in _U32:
        return None
    (count,) = _U32[data[1]].unpack_from(data, 4)
    return parse_label(_cdr_string(data, 8)) if count else None


def json_label(data: bytes) -> Label | None:
    """``"label": "e<k>/d<j>"`` or ``"episode": k`` near the start of a JSON String."""
    head = data[8:8 + _JSON_SCAN_BYTES]
    m = _JSON_LABEL.search(head)
    if m:
        return int(m.group(1)), int(m.group(2))
    m2 = _JSON_EPISODE.search(head)
    return (int(m2.group(1)), None) if m2 else None


def root_fields(schema_text: str) -> list[tuple[str, str]]:
    """``(type, name)`` of the root definition's fields in order, constants left out
    (``TYPE NAME=VALUE`` or ``TYPE NAME = VALUE``; a default value has no ``=``)."""
    out = []
    for line in split_schema(schema_text)[0][1].splitlines():
        parts = line.split("#", 1)[0].split(None, 2)
        if len(parts) < 2 or "=" in parts[1] or (len(parts) == 3 and
                                                  parts[2].startswith("=")):
            continue
        out.append((parts[0], parts[1]))
    return out


def _first_field_type(schema_text: str) -> str | None:
    fields = root_fields(schema_text)
    return fields[0][0] if fields else None


def label_reader(type_name: str, schema_text: str) -> LabelReader | None:
    """How to read a label off messages of this type, or None if they carry none."""
    if type_name == "std_msgs/msg/String":
        return json_label
    if header_first(schema_text):
        after = root_fields(schema_text)[1:3]
        if after[:1] == [("uint32", "episode")]:
            return (header_episode_label if after[1:] == [("uint32", "decision")]
                    else header_episode_only_label)
        return header_label
    if _first_field_type(schema_text) in ("MultiArrayLayout", "std_msgs/MultiArrayLayout"):
        return multiarray_label
    return None
