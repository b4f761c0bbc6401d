"""Where the package's files are: a source checkout, an editable install, or an installed
``share/contingency_ros`` (pip ``data_files`` or colcon). No rclpy here."""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE = "contingency_ros"
SOURCE_ROOT = Path(__file__).resolve().parents[2]


def share_dir() -> Path | None:
    """``share/contingency_ros`` from the ament index, if this package is installed there."""
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )
    except ImportError:
        return None
    os.environ.setdefault("AMENT_PREFIX_PATH", __import__("sys").prefix)
    try:
        return Path(get_package_share_directory(PACKAGE))
    except (PackageNotFoundError, ValueError, LookupError):
        return None


def search_roots() -> list[Path]:
    """Where relative package paths (``models/pi_star``, ``config/stack.yaml``) are looked up,
    after the working directory: the source checkout, then the installed share directory."""
    roots = [Path.cwd()]
    if (SOURCE_ROOT / "package.xml").exists():
        roots.append(SOURCE_ROOT)
    share = share_dir()
    if share is not None:
        roots.append(share)
    return roots


def resolve(path: str | Path, suffixes: tuple[str, ...] = ("",)) -> Path | None:
    """The first existing file for ``path`` (absolute, or relative to a search root), trying
    each of ``suffixes`` appended; None if there is none."""
    p = Path(path).expanduser()
    candidates = [p] if p.is_absolute() else [root / p for root in search_roots()]
    for c in candidates:
        for suffix in suffixes:
            q = c.with_name(c.name + suffix) if suffix and c.suffix != suffix else c
            if q.is_file():
                return q.resolve()
    return None
