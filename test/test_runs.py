"""Table 1 over several training runs: the confidence interval, finding runs, contingency-eval
--runs against --models on each run, and the paper-literal preset."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from contingency_ros import paper_literal
from contingency_ros.checkpoint import save_policy
from contingency_ros.cli.eval import main as eval_main
from contingency_ros.qnetwork import QNetwork
from contingency_ros.runs import RunsError, find_runs, mean_ci95, t_quantile_975
from contingency_ros.scenario import Scenario, load_scenario
from contingency_ros.training.algorithm1 import TrainConfig

NAMES = (("pi_star", "optimal"), ("pi1", "contingency"), ("pi1_rbinit", "contingency"))


def test_ci95_is_students_t_over_runs() -> None:
    s = mean_ci95([1.0, 2.0, 3.0])
    assert s["mean"] == pytest.approx(2.0)
    assert s["ci95"] == pytest.approx(4.303 * 1.0 / math.sqrt(3))    # sd 1, t(0.975, 2)
    five = [0.99, 1.0, 0.995, 0.98, 1.0]
    assert mean_ci95(five)["ci95"] == pytest.approx(
        2.776 * float(np.std(five, ddof=1)) / math.sqrt(5))
    assert mean_ci95([0.5])["ci95"] is None                          # one run: no interval
    assert mean_ci95([0.5, None, 0.7])["mean"] == pytest.approx(0.6)  # a run without successes
    assert t_quantile_975(1000) == pytest.approx(1.96)
    with pytest.raises(ValueError, match="at least 2 runs"):
        t_quantile_975(0)


def write_run(d: Path, scenario: Scenario, seed: int) -> None:
    d.mkdir(parents=True)
    torch.manual_seed(seed)
    for name, role in NAMES:
        net = QNetwork(scenario.observation.size, len(scenario.ego.accelerations_mps2), (16,))
        save_policy(d / f"{name}.safetensors", net, name=name, role=role, scenario=scenario,
                    training={"note": "random weights for tests"}, seed=seed)


@pytest.fixture(scope="module")
def runs_dir(scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("runs")
    for s in (2, 0, 1):
        write_run(root / f"seed{s}", scenario, s)
    (root / "notes").mkdir()              # anything else is not a run
    return root


def test_find_runs_sorts_by_seed_and_explains_what_is_missing(runs_dir: Path,
                                                              tmp_path: Path) -> None:
    assert [s for s, _ in find_runs(runs_dir)] == [0, 1, 2]
    with pytest.raises(RunsError, match="does not exist"):
        find_runs(tmp_path / "nowhere")
    with pytest.raises(RunsError, match="no run directories"):
        find_runs(tmp_path)
    (tmp_path / "seed3").mkdir()
    with pytest.raises(RunsError, match=r"seed3.*pi_star\.safetensors"):
        find_runs(tmp_path)
    with pytest.raises(RunsError, match="final"):
        find_runs(runs_dir, final_weights=True)


ARGS = ["--seeds", "0", "1", "--configs", "3", "--jobs", "1", "--samples", "10"]


def untimed(controllers: dict[str, dict[str, object]]) -> dict[str, dict[str, object]]:
    """The controllers' entries without their decision-time percentiles."""
    return {c: {k: v for k, v in e.items() if not k.startswith("decision_")}
            for c, e in controllers.items()}


def test_eval_runs_aggregates_the_same_figures_as_each_run_alone(
        runs_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert eval_main([*ARGS, "--runs", str(runs_dir), "--json", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    assert "mean ± 95 % CI, 3 runs" in out and "| seed0 | seed1 | seed2 |" in out
    result = json.loads((tmp_path / "r.json").read_text())
    assert set(result["runs"]) == {"seed0", "seed1", "seed2"}
    assert result["training_seeds"] == [0, 1, 2]
    for name in ("seed0", "seed2"):
        assert eval_main([*ARGS, "--models", str(runs_dir / name),
                          "--json", str(tmp_path / f"{name}.json")]) == 0
        alone = json.loads((tmp_path / f"{name}.json").read_text())
        # Same episodes, same figures; decision times are measured anew in every run.
        assert untimed(result["runs"][name]["controllers"]) == untimed(alone["controllers"])
    for c in ("pi_star", "hcontrol_rbinit"):
        agg = result["aggregate"][c]["success_rate"]
        per_run = [result["runs"][r]["controllers"][c]["success_rate"] for r in result["runs"]]
        assert agg["per_run"] == per_run
        assert agg["mean"] == pytest.approx(float(np.mean(per_run)))
    star = result["aggregate"]["pi_star_training_distribution"]["success_rate"]
    assert len(star["per_run"]) == 3 and all(0 <= x <= 1 for x in star["per_run"])


def test_eval_runs_refuses_a_run_without_checkpoints(
        runs_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    broken = tmp_path / "runs"
    shutil.copytree(runs_dir, broken)
    (broken / "seed1" / "pi_star.safetensors").unlink()
    assert eval_main([*ARGS, "--runs", str(broken)]) == 2
    assert "seed1" in capsys.readouterr().err


def test_paper_literal_preset_names_the_papers_choices(scenario: Scenario) -> None:
    cfg = paper_literal.training_config(TrainConfig(gamma=0.9))
    assert (cfg.penalty_phase, cfg.contingency_gamma, cfg.selection_every) == ("episode", 0.9, 0)
    literal = load_scenario(None, list(paper_literal.SCENARIO_OVERRIDES))
    assert literal.planner.break_ties_by_progress is False
    assert literal.belief.update == "consistency"
    assert literal.planner.uncertainty_margin_sigmas == 0
    assert literal.policy_digest() == scenario.policy_digest()   # same policies apply
    defaults = TrainConfig()
    assert (defaults.penalty_phase, defaults.selection_every > 0) == ("approach", True)
    assert defaults.contingency_gamma != defaults.gamma     # a real departure, listed
