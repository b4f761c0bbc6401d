"""Where SUMO comes from: the ``sumo`` extra's wheels (eclipse-sumo, libsumo, sumolib).

Every import of SUMO goes through here, so a missing install is one ``WorldError`` that says
how to install it, never an ``ImportError`` from deep inside a world.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import shutil
from pathlib import Path
from types import ModuleType

from ..base import WorldError

INSTALL_HINT = ("pip install 'contingency_ros[sumo]' (or bash scripts/setup_env.sh, which "
                "installs every extra into .venv)")


def _import(name: str) -> ModuleType:
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise WorldError(f"the SUMO world needs the Python package '{name}', which is not "
                         f"installed ({exc}): {INSTALL_HINT}") from exc


def require_libsumo() -> ModuleType:
    """The ``libsumo`` module (SUMO in this process)."""
    return _import("libsumo")


def sumo_home() -> str | None:
    """SUMO's data folder as the eclipse-sumo wheel installs it (None: not found)."""
    env = os.environ.get("SUMO_HOME")
    if env:
        return env
    try:
        sumo = importlib.import_module("sumo")
    except ImportError:
        return None
    home = getattr(sumo, "SUMO_HOME", None)
    return str(home) if home else None


def netconvert_binary() -> Path:
    """The ``netconvert`` executable of the installed SUMO: SUMO_HOME's (the wheel's), else
    where ``sumolib.checkBinary`` or the PATH finds one."""
    home = sumo_home()
    candidates = [Path(home) / "bin" / "netconvert"] if home else []
    candidates.append(Path(_import("sumolib").checkBinary("netconvert")))
    on_path = shutil.which("netconvert")
    if on_path:
        candidates.append(Path(on_path))
    for found in candidates:
        if found.is_file():
            return found
    raise WorldError(f"SUMO's netconvert was not found (looked for "
                     f"{', '.join(map(str, candidates))}): {INSTALL_HINT}")


def sumo_version() -> str:
    """The installed SUMO version (part of every cache key)."""
    for dist in ("eclipse-sumo", "libsumo"):
        try:
            return importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            continue
    return "unknown"
