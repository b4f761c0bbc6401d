"""Which episode (and decision) a serialized message belongs to, read off its CDR bytes without
decoding it: the stack labels every per-decision message ``e<episode>/d<decision>``.

* a message whose first field is a ``std_msgs/Header`` (JointState, AccelStamped...): the label
  is ``header.frame_id``, at byte 12 (after the 4-byte encapsulation and the stamp);
* a ``std_msgs/*MultiArray`` (observation, action): the label of ``layout.dim[0]``, at byte 8;
* a ``std_msgs/String`` holding JSON (``/sim/episode``, ``/planner/decision``): its
  ``"label"`` or ``"episode"`` field.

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


def _first_field_type(schema_text: str) -> str | None:
    for line in split_schema(schema_text)[0][1].splitlines():
        stripped = line.split("#", 1)[0].strip()
        if stripped and "=" not in stripped:
            return stripped.split()[0]
    return None


def label_reader(type_name: str, schema_text: str) -> LabelReader | None:
    """How to read a label off messages of this type, or None if they carry none."""
    if type_name == "std_msgs/msg/String":
        return json_label
    if header_first(schema_text):
        return header_label
    if _first_field_type(schema_text) in ("MultiArrayLayout", "std_msgs/MultiArrayLayout"):
        return multiarray_label
    return None
