"""docs/results.md cannot drift from its JSON: every table between BEGIN/END markers must be
exactly what scripts/render_results.py renders from docs/results/*.json."""

from __future__ import annotations

import re
from pathlib import Path

from builders import load_script

DOC = Path(__file__).resolve().parent.parent / "docs" / "results.md"


def test_every_results_table_equals_its_json() -> None:
    render = load_script("render_results")
    text = DOC.read_text()
    blocks = re.findall(r"<!-- BEGIN (\w+) -->", text)
    assert {"table1", "generalisation", "targets"} <= set(blocks)
    assert render.render(text) == text, "run: .venv/bin/python scripts/render_results.py"


def test_a_changed_figure_is_caught() -> None:
    render = load_script("render_results")
    text = DOC.read_text()
    m = re.search(r"<!-- BEGIN table1 -->\n(.*?)<!-- END table1 -->", text, re.S)
    assert m is not None
    first_rate = re.search(r"\| (\*\*)?(\d\.\d{3})", m.group(1))
    assert first_rate is not None
    tampered = text.replace(m.group(1), m.group(1).replace(first_rate.group(2), "0.123", 1))
    assert tampered != text and render.render(tampered) == text
