"""scripts/rescue_analysis.py and docs/results/rescue/: the JSON names the models folder by its
path in the repository, never by a path of the machine that wrote it."""

from __future__ import annotations

import json
from pathlib import Path

import builders

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results" / "rescue"


def _strings(value: object) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, dict):
        return [s for v in value.values() for s in _strings(v)]
    if isinstance(value, list):
        return [s for v in value for s in _strings(v)]
    return []


def test_repository_path_is_relative_to_the_repository(tmp_path: Path) -> None:
    rescue = builders.load_script("rescue_analysis")
    assert rescue.repository_path(ROOT / "models") == "models"
    assert rescue.repository_path(ROOT / "models" / "runs") == "models/runs"
    # A folder outside the repository is written as it was given.
    assert rescue.repository_path(tmp_path) == str(tmp_path)


def test_committed_results_hold_no_absolute_path() -> None:
    files = sorted(RESULTS.rglob("*.json"))
    assert files
    for f in files:
        data = json.loads(f.read_text())
        absolute = [s for s in _strings(data) if s.startswith("/") or str(ROOT) in s]
        assert absolute == [], (f.relative_to(ROOT), absolute)
        assert data["models"] == "models", (f.relative_to(ROOT), data["models"])
