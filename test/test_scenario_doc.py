"""docs/scenario.md cannot drift from the scenario: its derived block (between
``<!-- derived:begin -->`` and ``<!-- derived:end -->``) and the value cell of every table row
naming a YAML key must be exactly what scripts/draw_scenario.py computes now from the packaged
scenario (the check ``scripts/draw_scenario.py --check`` makes, without drawing the figure).
A changed YAML value, digest or derived number fails here until the script is re-run."""

from __future__ import annotations

from pathlib import Path

import pytest
from builders import load_script

pytest.importorskip("matplotlib")    # scripts/draw_scenario.py imports the drawing module

DOC = Path(__file__).resolve().parent.parent / "docs" / "scenario.md"
RERUN = "run: .venv/bin/python scripts/draw_scenario.py"


def _expected() -> tuple[str, str]:
    """(the derived block, the whole doc) as the script would write them."""
    draw = load_script("draw_scenario")
    scenario = draw.load_scenario(draw.DEFAULT_SCENARIO_PATH)
    sim = draw.Simulator(scenario)
    block = draw.derived_block(draw.derived_numbers(sim), draw.DEFAULT_SCENARIO_PATH,
                               scenario.digest())
    doc, _ = draw.refresh_doc(DOC.read_text(), draw.flatten(scenario.to_dict()), block)
    return block, doc


def _block_of(text: str) -> str:
    draw = load_script("draw_scenario")
    _, rest = text.split(draw.BEGIN, 1)
    inside, _ = rest.split(draw.END, 1)
    return draw.BEGIN + inside + draw.END


def test_the_derived_block_is_what_the_script_computes() -> None:
    text = DOC.read_text()
    block, doc = _expected()
    assert _block_of(text) == block, RERUN
    assert doc == text, RERUN


def test_a_changed_number_is_caught() -> None:
    """The comparison sees a one-character change to a derived number and to a YAML value."""
    draw = load_script("draw_scenario")
    text = DOC.read_text()
    scenario = draw.load_scenario(draw.DEFAULT_SCENARIO_PATH)
    block = _block_of(text)
    stale = text.replace(block, block.replace("2^8 = 256", "2^8 = 265"))
    assert stale != text
    new, _ = draw.refresh_doc(stale, draw.flatten(scenario.to_dict()), block)
    assert new == text and new != stale
    row = "| `targets.count` | 8 |"
    assert row in text
    stale = text.replace(row, "| `targets.count` | 9 |")
    new, _ = draw.refresh_doc(stale, draw.flatten(scenario.to_dict()), block)
    assert new == text and new != stale
