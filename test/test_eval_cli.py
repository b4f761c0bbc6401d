"""contingency-eval: the paper's Table 1 from checkpoints, on a tiny number of configurations."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from contingency_ros.checkpoint import load_policy, save_policy
from contingency_ros.cli.eval import main
from contingency_ros.episodes import run_hcontrol, run_policy, sample_initial_configurations
from contingency_ros.estimation import SceneEstimator
from contingency_ros.evaluation import (
    CONTROLLER_ALIASES,
    HCONTROL_RBINIT_PI2,
    LABELS,
    PRIVILEGED,
    canonical_controller,
    canonical_result,
)
from contingency_ros.planner import ContingencyPlanner
from contingency_ros.qnetwork import QNetwork
from contingency_ros.scenario import Scenario
from contingency_ros.simulator import Simulator

CONTROLLERS = ("pi_star", "pi1", "pi1_rbinit", "hcontrol", "hcontrol_rbinit", "pi2_rbinit",
               "hcontrol_rbinit_pi1_pi2")
# Table 1 of the paper: row label, success rate, average score.
PAPER = {
    "pi_star": ("π*", "0.496", "-1.200"),
    "pi1": ("π1 without replay buffer init.", "0.885", "-1.500"),
    "pi1_rbinit": ("π1 with replay buffer init.", "0.954", "-1.466"),
    "hcontrol": ("H-control without replay buffer init.", "0.890", "-1.380"),
    "hcontrol_rbinit": ("H-control with replay buffer init.", "1.000", "-1.238"),
    "pi2_rbinit": ("π2 with replay buffer init.", "—", "—"),
    "hcontrol_rbinit_pi1_pi2": ("H-control with replay buffer init., two contingency policies "
                                "(π1, π2)", "—", "—"),
}


@pytest.fixture(scope="module")
def models(scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Random Q-networks saved as the three trained policies."""
    d = tmp_path_factory.mktemp("models")
    torch.manual_seed(0)
    for name, role in (("pi_star", "optimal"), ("pi1", "contingency"),
                       ("pi1_rbinit", "contingency"), ("pi2_rbinit", "contingency")):
        net = QNetwork(scenario.observation.size, len(scenario.ego.accelerations_mps2), (16,))
        save_policy(d / f"{name}.safetensors", net, name=name, role=role, scenario=scenario,
                    training={"note": "random weights for tests"}, seed=0)
    return d


def run(argv: Sequence[str]) -> int:
    try:
        return main(list(argv))
    except SystemExit as exc:          # argparse errors
        return int(exc.code or 0)


def base_args(models: Path) -> list[str]:
    return ["--seeds", "0", "--configs", "3", "--jobs", "1", "--samples", "10",
            "--models", str(models)]


def test_eval_prints_table_and_writes_json(scenario: Scenario, models: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out" / "table1.json"
    assert run([*base_args(models), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    result = json.loads(out.read_text())
    assert set(result) >= {"controllers"}
    assert list(result["controllers"]) == list(CONTROLLERS)
    for c, entry in result["controllers"].items():
        assert {"success_rate", "avg_score", "episodes"} <= set(entry)
        assert entry["episodes"] == 3
        assert entry["success_rate"] in (0.0, 1 / 3, 2 / 3, 1.0)
        if entry["success_rate"] == 0.0:
            assert entry["avg_score"] is None
        else:
            assert -5.0 < entry["avg_score"] < 0.0
        label, paper_success, paper_score = PAPER[c]
        score = "n/a" if entry["avg_score"] is None else f"{entry['avg_score']:.3f}"
        row = f"| {label} | {entry['success_rate']:.3f} | {score} | {paper_success} | " \
              f"{paper_score} |"
        assert row in printed.splitlines(), row
    table = [ln for ln in printed.splitlines() if ln.startswith("|")]
    assert len(table) == 2 + 7                                  # header, rule, seven rows
    # The single-policy rows are what run_policy gives on the same configurations.
    sim = Simulator(scenario)
    initial = sample_initial_configurations(sim, 3, 0)
    for name in ("pi_star", "pi1", "pi1_rbinit"):
        res = run_policy(sim, load_policy(models / f"{name}.safetensors", scenario), initial)
        entry = result["controllers"][name]
        assert entry["success_rate"] == pytest.approx(np.mean([r.success for r in res]))
        wins = [r.score for r in res if r.success]
        if wins:
            assert entry["avg_score"] == pytest.approx(np.mean(wins))


def test_eval_set_override(scenario: Scenario, models: Path, tmp_path: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "count10.json"
    assert run([*base_args(models), "--controllers", "pi_star", "hcontrol",
                "--set", "targets.count=10", "--json", str(out)]) == 0
    assert "targets.count=10" in capsys.readouterr().out
    result = json.loads(out.read_text())
    assert list(result["controllers"]) == ["pi_star", "hcontrol"]
    assert result["scenario_sha256"] == scenario.replace(**{"targets.count": 10}).digest()
    assert all(e["episodes"] == 3 for e in result["controllers"].values())


def test_eval_privileged_row_and_noisy_rows(scenario: Scenario, models: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """``--privileged`` adds the ablation row (no paper figure); under perception noise every
    row is what the library gives on the same episodes and noise streams."""
    out = tmp_path / "privileged.json"
    assert run([*base_args(models), "--controllers", "pi_star", "hcontrol_rbinit",
                "--privileged", "--set", "perception.speed_noise_std_mps=0.5",
                "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    result = json.loads(out.read_text())
    assert list(result["controllers"]) == ["pi_star", "hcontrol_rbinit", PRIVILEGED]
    rows = [ln for ln in printed.splitlines() if ln.startswith(f"| {LABELS[PRIVILEGED]} |")]
    assert len(rows) == 1 and rows[0].endswith("| — | — |")
    noisy = scenario.replace(**{"perception.speed_noise_std_mps": 0.5})
    sim = Simulator(noisy)
    initial = sample_initial_configurations(sim, 3, 0)
    pols = {n: load_policy(models / f"{n}.safetensors", noisy, allow_other_scenario=True)
            for n in ("pi_star", "pi1_rbinit")}
    direct = {
        "pi_star": run_policy(sim, pols["pi_star"], initial, 0),
        "hcontrol_rbinit": run_hcontrol(sim, [pols["pi_star"], pols["pi1_rbinit"]], initial, 0,
                                        planner=ContingencyPlanner(sim, samples=10)),
        PRIVILEGED: run_hcontrol(sim, [pols["pi_star"], pols["pi1_rbinit"]], initial, 0,
                                 planner=ContingencyPlanner(sim, samples=10),
                                 estimator=SceneEstimator(sim, privileged=True)),
    }
    for name, res in direct.items():
        entry = result["controllers"][name]
        assert entry["success_rate"] == pytest.approx(np.mean([r.success for r in res]))
        wins = [r.score for r in res if r.success]
        assert entry["avg_score"] == (pytest.approx(np.mean(wins)) if wins else None)


def test_eval_unknown_field_exits_2(models: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run([*base_args(models), "--set", "nonsense.field=1"]) == 2
    err = capsys.readouterr().err
    assert "nonsense.field" in err and "Traceback" not in err


def test_eval_bad_set_value_exits_2(models: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run([*base_args(models), "--set", "targets.count=many"]) == 2
    assert "targets.count" in capsys.readouterr().err
    assert run([*base_args(models), "--set", "targets.count"]) == 2      # no '='
    assert "FIELD=VALUE" in capsys.readouterr().err


def test_eval_layout_change_refused(models: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Even with an override, policies trained on K = 4 observed targets cannot act on K = 3.
    assert run([*base_args(models), "--set", "observation.targets_observed=3"]) == 2
    assert "observation layout" in capsys.readouterr().err


def test_eval_missing_models_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no_models_here"
    assert run(["--seeds", "0", "--configs", "1", "--jobs", "1", "--models", str(missing)]) == 2
    captured = capsys.readouterr()
    assert "cannot read checkpoint" in captured.err and str(missing) in captured.err
    assert "Traceback" not in captured.err
    assert captured.out == ""


def test_eval_bad_configs_exits_2(models: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run([*base_args(models), "--configs", "0"]) == 2
    assert "--configs" in capsys.readouterr().err


def test_eval_leaves_out_controllers_whose_checkpoints_the_models_lack(
        models: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Policies trained with --paper-literal have no pi2_rbinit: by default its two rows are
    left out, saying why; asked for explicitly, it is an error naming the file."""
    pair = tmp_path / "pair"
    pair.mkdir()
    for name in ("pi_star", "pi1", "pi1_rbinit"):
        for ext in (".safetensors", ".json"):
            (pair / f"{name}{ext}").write_bytes((models / f"{name}{ext}").read_bytes())
    out = tmp_path / "pair.json"
    assert run([*base_args(pair), "--json", str(out)]) == 0
    err = capsys.readouterr().err
    assert "leaving out pi2_rbinit, hcontrol_rbinit_pi1_pi2: no checkpoint of pi2_rbinit" in err
    assert list(json.loads(out.read_text())["controllers"]) == list(CONTROLLERS[:5])
    for name in ("hcontrol_rbinit_pi1_pi2", "hcontrol_rbinit2"):     # today's name, its alias
        assert run([*base_args(pair), "--controllers", name]) == 2
        assert "pi2_rbinit.safetensors" in capsys.readouterr().err


def test_eval_former_controller_name_is_an_alias(models: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """``--controllers hcontrol_rbinit2`` (the name before the rename) evaluates
    hcontrol_rbinit_pi1_pi2 and writes it under the new name; --help says it is an alias."""
    assert CONTROLLER_ALIASES == {"hcontrol_rbinit2": HCONTROL_RBINIT_PI2}
    assert HCONTROL_RBINIT_PI2 == "hcontrol_rbinit_pi1_pi2"
    assert canonical_controller("hcontrol_rbinit2") == HCONTROL_RBINIT_PI2
    assert canonical_controller("pi1") == "pi1"
    out = tmp_path / "alias.json"
    assert run([*base_args(models), "--controllers", "pi_star", "hcontrol_rbinit2",
                "--json", str(out)]) == 0
    assert list(json.loads(out.read_text())["controllers"]) == ["pi_star", HCONTROL_RBINIT_PI2]
    capsys.readouterr()
    assert run(["--help"]) == 0
    assert ("hcontrol_rbinit2 is an alias of hcontrol_rbinit_pi1_pi2"
            in " ".join(capsys.readouterr().out.split()))
    assert run([*base_args(models), "--controllers", "hcontrol_rbinit3"]) == 2
    assert "invalid choice: 'hcontrol_rbinit3'" in capsys.readouterr().err


def test_results_with_the_former_controller_name_read_as_today_s() -> None:
    """Results files written before the rename (docs/results keeps them) name the controller
    hcontrol_rbinit2: as keys of controllers and aggregate, per run, and as a row's
    controller; canonical_result gives today's name everywhere, in order, other keys kept."""
    old: dict[str, Any] = {
        "aggregate": {"pi_star": {"x": 1}, "hcontrol_rbinit2": {"x": 2}},
        "runs": {"seed0": {"controllers": {"hcontrol_rbinit2": {"x": 3}, "pi1": {"x": 4}},
                           "models": "models/runs/seed0"}},
        "rows": [{"label": "H-control", "controller": "hcontrol_rbinit2", "samples": 10},
                 {"label": "rule", "controller": "time_margin", "samples": None}],
        "seeds": [0, 1]}
    new = canonical_result(old)
    assert list(new["aggregate"]) == ["pi_star", HCONTROL_RBINIT_PI2]
    assert list(new["runs"]["seed0"]["controllers"]) == [HCONTROL_RBINIT_PI2, "pi1"]
    assert new["runs"]["seed0"]["controllers"][HCONTROL_RBINIT_PI2] == {"x": 3}
    assert [r["controller"] for r in new["rows"]] == [HCONTROL_RBINIT_PI2, "time_margin"]
    assert new["seeds"] == [0, 1] and new["runs"]["seed0"]["models"] == "models/runs/seed0"
    assert "hcontrol_rbinit2" in old["aggregate"]                # the argument is left as it is
    assert canonical_result(new) == new
