"""docs/results.md and docs/deviations.md cannot drift from their JSON: every table between
BEGIN/END markers must be exactly what scripts/render_results.py renders from
docs/results/*.json, and no measured figure may stand outside those tables."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from builders import load_script

DOCS = Path(__file__).resolve().parent.parent / "docs"
BLOCK = re.compile(r"<!-- BEGIN (\w+) -->\n(.*?)<!-- END \1 -->", re.S)
# A measured figure: a rate or score with three decimals (0.995, -1.479), as the tables print.
FIGURE = re.compile(r"(?<![\w.])-?\d\.\d{3}(?!\d)")


@pytest.mark.parametrize("doc", ["results.md", "deviations.md"])
def test_every_results_table_equals_its_json(doc: str) -> None:
    render = load_script("render_results")
    text = (DOCS / doc).read_text()
    assert BLOCK.search(text)
    assert render.render(text) == text, "run: .venv/bin/python scripts/render_results.py"


def test_results_has_the_tables_of_table1_and_the_targets() -> None:
    blocks = {m.group(1) for m in BLOCK.finditer((DOCS / "results.md").read_text())}
    assert {"table1", "table1_per_run", "targets", "generalisation", "paper_literal"} <= blocks


@pytest.mark.parametrize("doc", ["results.md", "deviations.md"])
def test_no_figure_stands_outside_a_rendered_table(doc: str) -> None:
    prose = BLOCK.sub("", (DOCS / doc).read_text())
    assert not FIGURE.findall(prose), f"figures typed by hand in docs/{doc}"


def test_a_changed_figure_is_caught() -> None:
    render = load_script("render_results")
    text = (DOCS / "results.md").read_text()
    m = re.search(r"<!-- BEGIN table1 -->\n(.*?)<!-- END table1 -->", text, re.S)
    assert m is not None
    first_rate = re.search(r"\| (\*\*)?(\d\.\d{3})", m.group(1))
    assert first_rate is not None
    tampered = text.replace(m.group(1), m.group(1).replace(first_rate.group(2), "0.123", 1))
    assert tampered != text and render.render(tampered) == text


def test_results_files_are_read_with_today_s_controller_names() -> None:
    """docs/results/*.json written before the rename name H-control + init. over π*, π1 + init.
    and π2 + init. hcontrol_rbinit2; the renderer reads them as hcontrol_rbinit_pi1_pi2."""
    from contingency_ros.evaluation import CONTROLLER_ALIASES, HCONTROL_RBINIT_PI2

    render = load_script("render_results")
    for name in ("table1", "baselines", "worlds/sumo"):
        result = render.load(name)
        controllers = (result["aggregate"] if "aggregate" in result
                       else {r["controller"]: r for r in result["rows"]})
        assert HCONTROL_RBINIT_PI2 in controllers, name
        assert not set(CONTROLLER_ALIASES) & set(controllers), name
