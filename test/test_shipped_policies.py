"""Regression test of the shipped policies (models/): on 100 fixed mixed-traffic episodes of an
evaluation seed of their own (neither Table 1's nor the validation seeds), H-control + init.
with both contingency policies (pi*, pi1 + init., pi2 + init.) and with the paper's pair must
each be at least as safe as every single policy they combine, at or above a floor, and faster
than the contingency policies alone. Fails if training, the belief or the planner broke."""

from __future__ import annotations

from pathlib import Path

import pytest

from contingency_ros.evaluation import (
    HCONTROL_POLICIES,
    HCONTROL_RBINIT_PI2,
    PI2_RBINIT,
    EvalSpec,
    evaluate,
)
from contingency_ros.scenario import Scenario

MODELS = Path(__file__).resolve().parent.parent / "models"
SEED = 7                    # an evaluation seed used nowhere else
EPISODES = 100
FLOOR = 0.97                # H-control's success; the target over 800 episodes is 0.99
HCONTROLS = (HCONTROL_RBINIT_PI2, "hcontrol_rbinit")


@pytest.fixture(scope="module")
def table(scenario: Scenario) -> dict[str, dict[str, float]]:
    spec = EvalSpec(scenario, MODELS, (SEED,), EPISODES,
                    ("pi_star", "pi1_rbinit", PI2_RBINIT, *HCONTROLS))
    return dict(evaluate(spec, jobs=1)["controllers"])


@pytest.mark.parametrize("hcontrol", HCONTROLS)
def test_hcontrol_is_at_least_as_safe_as_each_policy_and_above_the_floor(
        table: dict[str, dict[str, float]], hcontrol: str) -> None:
    h = table[hcontrol]["success_rate"]
    assert h >= FLOOR, table
    for single in HCONTROL_POLICIES[hcontrol]:
        assert h >= table[single]["success_rate"], (single, table)


@pytest.mark.parametrize("hcontrol", HCONTROLS)
def test_hcontrol_drives_faster_than_the_contingency_policy_alone(
        table: dict[str, dict[str, float]], hcontrol: str) -> None:
    # pi* drives when it is safe: H-control's score (over its successes) beats that of each
    # contingency policy it combines.
    for single in HCONTROL_POLICIES[hcontrol][1:]:
        assert table[hcontrol]["avg_score"] > table[single]["avg_score"], (single, table)
    assert table[hcontrol]["share_of_decisions_by_pi_star"] > 0.5, table
