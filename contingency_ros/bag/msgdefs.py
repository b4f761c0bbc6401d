"""Message definitions as rosbag2 stores them, built from the installed ``.msg`` files.

rosbag2 (Jazzy, ``LocalMessageDefinitionSource``) writes a schema of encoding ``ros2msg`` whose
text is the type's own ``.msg`` file, followed by every type it depends on, each once:

    <text of pkg/msg/Type.msg>
    "\\n" + "=" * 80 + "\\n" + "MSG: dep_pkg/DepType\\n" + <text of its .msg> ...

Dependencies are the non-primitive field types of a definition, taken in sorted order (a
``std::set``), each followed at once by its own dependencies (depth first); a type already
written is not repeated. A field type without a package (``Accel accel`` in
``geometry_msgs/AccelStamped``) belongs to the package of the file that names it. The ``MSG:``
name is as in the ``.msg`` (``pkg/Type``, no ``msg/``). The RIHS01 type hash rosbag2 puts in
the channel's ``topic_type_hash`` comes from the ``<Type>.json`` type description installed
next to the ``.msg``.
"""

from __future__ import annotations

import importlib
import json
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import BagError, DefinitionNotFoundError

SEPARATOR = "=" * 80
PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring"})

# The first token of a line, when it is followed by whitespace (a field or constant's type);
# comment lines start with '#' and never match. Same pattern as rosbag2's, so that exactly the
# same names count as dependencies.
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_NAME = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")


@dataclass(frozen=True, order=True)
class TypeName:
    """``package/interface/Type`` (interface ``msg`` unless given)."""

    package: str
    interface: str
    name: str

    @classmethod
    def parse(cls, text: str) -> TypeName:
        m = _TYPE_NAME.match(text)
        if m is None:
            raise DefinitionNotFoundError(
                f"message type {text!r} is not of the form pkg/msg/Type or pkg/Type")
        return cls(m.group(1), m.group(2) or "msg", m.group(3))

    @property
    def full(self) -> str:
        """``pkg/msg/Type``: the name rosbag2 and MCAP use for the schema and topic type."""
        return f"{self.package}/{self.interface}/{self.name}"

    @property
    def short(self) -> str:
        """``pkg/Type``: the name a ``.msg`` file uses for a field type."""
        return f"{self.package}/{self.name}"


def message_class(type_name: str) -> Any:
    """The Python message class of ``type_name`` (``pkg/msg/Type`` or ``pkg/Type``), from its
    installed message package; ``BagError`` if that package is not installed. Here rather than
    in ``replay``, so that the recorder gets it without loading the bag reader."""
    t = TypeName.parse(type_name)
    try:
        module = importlib.import_module(f"{t.package}.{t.interface}")
        return getattr(module, t.name)
    except (ImportError, AttributeError):
        raise BagError(f"cannot replay {t.full}: its Python message package {t.package} is not "
                       "installed") from None


def msg_dependencies(text: str, package: str) -> list[str]:
    """The non-primitive field types a ``.msg`` text names, package-qualified, sorted."""
    found: set[str] = set()
    for m in _FIELD_TYPE.finditer(text):
        name = m.group(1)
        if name in PRIMITIVE_TYPES:
            continue
        found.add(name if "/" in name else f"{package}/{name}")
    return sorted(found)


def default_share_dirs() -> list[Path]:
    """Where installed interfaces live: ``<prefix>/share`` for each prefix of
    ``AMENT_PREFIX_PATH``, then this interpreter's prefix (the venv of the PyPI wheels)."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    out: list[Path] = []
    for p in prefixes:
        share = Path(p) / "share"
        if share.is_dir() and share not in out:
            out.append(share)
    return out


class MessageDefinitions:
    """Looks up ``.msg`` texts, full ``ros2msg`` schema texts and type hashes; caches each."""

    def __init__(self, share_dirs: Sequence[Path] | None = None) -> None:
        self.share_dirs = list(share_dirs) if share_dirs is not None else default_share_dirs()
        self._texts: dict[TypeName, str] = {}
        self._schemas: dict[TypeName, str] = {}
        self._hashes: dict[TypeName, str] = {}

    def _file(self, t: TypeName, suffix: str) -> Path:
        for share in self.share_dirs:
            path = share / t.package / t.interface / f"{t.name}{suffix}"
            if path.is_file():
                return path
        searched = ", ".join(str(s) for s in self.share_dirs) or "(no share folder)"
        raise DefinitionNotFoundError(
            f"no {t.package}/{t.interface}/{t.name}{suffix} under {searched}; install the "
            f"package's interfaces or set AMENT_PREFIX_PATH")

    def msg_text(self, type_name: str | TypeName) -> str:
        """The ``.msg`` file of a type, byte for byte."""
        t = type_name if isinstance(type_name, TypeName) else TypeName.parse(type_name)
        if t not in self._texts:
            self._texts[t] = self._file(t, ".msg").read_text(encoding="utf-8")
        return self._texts[t]

    def dependencies(self, type_name: str | TypeName) -> list[str]:
        """Every type the definition needs, in the order rosbag2 writes them (``pkg/Type``)."""
        root = type_name if isinstance(type_name, TypeName) else TypeName.parse(type_name)
        seen: set[str] = set()
        order: list[str] = []

        def visit(t: TypeName, depth: int) -> None:
            if depth > 50:
                raise DefinitionNotFoundError(f"definition of {root.full} nests more than 50 "
                                              "levels deep (a cycle?)")
            for dep in msg_dependencies(self.msg_text(t), t.package):
                if dep not in seen:
                    seen.add(dep)
                    order.append(dep)
                    visit(TypeName.parse(dep), depth + 1)

        visit(root, 0)
        return order

    def schema_text(self, type_name: str | TypeName) -> str:
        """The full ``ros2msg`` schema text rosbag2 stores for a type."""
        t = type_name if isinstance(type_name, TypeName) else TypeName.parse(type_name)
        if t not in self._schemas:
            parts = [self.msg_text(t)]
            for dep in self.dependencies(t):
                parts.append(f"\n{SEPARATOR}\nMSG: {dep}\n{self.msg_text(TypeName.parse(dep))}")
            self._schemas[t] = "".join(parts)
        return self._schemas[t]

    def type_hash(self, type_name: str | TypeName) -> str:
        """The type's RIHS01 hash (``RIHS01_<64 hex>``) from its installed type description."""
        t = type_name if isinstance(type_name, TypeName) else TypeName.parse(type_name)
        if t not in self._hashes:
            path = self._file(t, ".json")
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
                hashes = {h["type_name"]: h["hash_string"] for h in data["type_hashes"]}
                self._hashes[t] = str(hashes[t.full])
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise DefinitionNotFoundError(
                    f"{path}: no type hash for {t.full} ({type(exc).__name__}: {exc})") from None
        return self._hashes[t]


def split_schema(text: str) -> list[tuple[str, str]]:
    """A ``ros2msg`` schema text back into ``[(name, msg text), ...]``; the root's name is
    ``""``. The inverse of ``MessageDefinitions.schema_text``."""
    blocks = text.split(f"\n{SEPARATOR}\n")
    out = [("", blocks[0])]
    for block in blocks[1:]:
        header, _, body = block.partition("\n")
        if not header.startswith("MSG: "):
            raise ValueError(f"schema block header {header[:60]!r} is not 'MSG: pkg/Type'")
        out.append((header[len("MSG: "):], body))
    return out


def header_first(schema_text: str) -> bool:
    """Whether a definition's first field is a ``std_msgs/Header`` (constants may precede it):
    such messages carry ``header.frame_id`` at a fixed place in their CDR bytes."""
    root = split_schema(schema_text)[0][1]
    for line in root.splitlines():
        stripped = line.split("#", 1)[0].strip()
        if not stripped:
            continue
        type_token, _, rest = stripped.partition(" ")
        if "=" in rest:         # a constant
            continue
        return type_token in ("std_msgs/Header", "Header")
    return False
