"""Regression test of the shipped policies (models/): on 100 fixed mixed-traffic episodes of an
evaluation seed of their own (neither Table 1's nor the validation seeds), H-control + init.
must be at least as safe as each single policy it combines, at or above a floor, and faster
than the contingency policy alone. Fails if training, the belief or the planner broke."""

from __future__ import annotations

from pathlib import Path

import pytest

from contingency_ros.evaluation import EvalSpec, evaluate
from contingency_ros.scenario import Scenario

MODELS = Path(__file__).resolve().parent.parent / "models"
SEED = 7                    # an evaluation seed used nowhere else
EPISODES = 100
FLOOR = 0.97                # H-control + init. success; the target over 800 episodes is 0.99


@pytest.fixture(scope="module")
def table(scenario: Scenario) -> dict[str, dict[str, float]]:
    spec = EvalSpec(scenario, MODELS, (SEED,), EPISODES,
                    ("pi_star", "pi1_rbinit", "hcontrol_rbinit"))
    return dict(evaluate(spec, jobs=1)["controllers"])


def test_hcontrol_is_at_least_as_safe_as_each_policy_and_above_the_floor(
        table: dict[str, dict[str, float]]) -> None:
    h = table["hcontrol_rbinit"]["success_rate"]
    assert h >= FLOOR, table
    assert h >= table["pi1_rbinit"]["success_rate"], table
    assert h >= table["pi_star"]["success_rate"], table


def test_hcontrol_drives_faster_than_the_contingency_policy_alone(
        table: dict[str, dict[str, float]]) -> None:
    # pi* drives when it is safe: H-control's score (over its successes) beats pi1 + init.'s.
    assert table["hcontrol_rbinit"]["avg_score"] > table["pi1_rbinit"]["avg_score"], table
    assert table["hcontrol_rbinit"]["share_of_decisions_by_pi_star"] > 0.5, table
