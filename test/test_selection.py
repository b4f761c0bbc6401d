"""Checkpoint selection: held-out episodes of the training distribution only, the best weights
by each learner's own objective, the final weights beside them, and several runs at once."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from contingency_ros.checkpoint import load_checkpoint
from contingency_ros.cli import train as train_cli
from contingency_ros.scenario import Scenario
from contingency_ros.simulator import Simulator
from contingency_ros.training.algorithm1 import ContingencyTrainer, TrainConfig, run_training
from contingency_ros.training.penalty import TrajectoryPenalty
from contingency_ros.training.selection import FINAL_WEIGHTS, CheckpointSelector

TINY = TrainConfig(seed=1, total_steps=300, contingency_steps=400, buffer_capacity=200,
                   learning_starts=64, batch_size=32, envs_per_policy=4, hidden_sizes=(16,),
                   target_update_every=20, selection_every=40, selection_episodes=24)
NAMES = ("pi_star", "pi1", "pi1_rbinit", "pi2_rbinit")


def constant_q(sim: Simulator, action: int):  # type: ignore[no-untyped-def]
    def q(obs: np.ndarray) -> np.ndarray:
        out = np.zeros((obs.shape[0], sim.n_actions), dtype=np.float32)
        out[:, action] = 1.0
        return out
    return q


def test_selector_drives_only_aggressive_traffic_and_keeps_the_best(sim: Simulator) -> None:
    penalty = TrajectoryPenalty(bins=10)
    sel = CheckpointSelector(sim, penalty, 30, np.random.default_rng(0), approach_only=True)
    assert np.all(sel.initial.behaviour == 1)             # never the evaluation's mixed traffic
    full, brake = (int(np.argmax(sim.accelerations_mps2)),
                   int(np.argmin(sim.accelerations_mps2)))
    flats = {a: np.full(5, float(a), dtype=np.float32) for a in (full, brake)}
    evs = {a: sel.evaluate("pi_star", 10 * a, constant_q(sim, a), flats[a], None)
           for a in (full, brake)}
    best_action = max(evs, key=lambda a: evs[a].objective)
    chosen = sel.chosen("pi_star")
    assert chosen is not None and chosen[0] == evs[best_action]
    np.testing.assert_array_equal(chosen[1], flats[best_action])
    flats[best_action][:] = -1.0                           # the kept copy is a copy
    assert chosen[1][0] == float(best_action)
    # Braking to a standstill never gets through: 60 decisions of -0.1, no success.
    assert evs[brake].success_rate == 0.0 and evs[brake].avg_score == pytest.approx(-6.0)
    # A contingency objective adds R_pen against the reference density.
    ref = penalty.density(np.full(50, 8.5))
    ev = sel.evaluate("pi1", 0, constant_q(sim, brake), flats[brake], ref)
    assert 0 < ev.avg_metric <= 2 and ev.objective == pytest.approx(
        ev.avg_score - 3.0 / (ev.avg_metric + 0.1), abs=0.5)    # mean of R_pen, not R_pen of mean
    # With two references M is the distance to the nearer one: a reference at the policy's
    # own speeds makes M 0 whatever the other.
    _, _, counts = sel.rollout(constant_q(sim, brake))
    own = penalty.density_of_counts(counts.sum(axis=0))
    two = sel.evaluate("pi2_rbinit", 0, constant_q(sim, brake), flats[brake], [ref, own])
    assert two.avg_metric is not None and two.avg_metric < ev.avg_metric
    far = sel.evaluate("pi2_rbinit", 1, constant_q(sim, brake), flats[brake], [ref, ref])
    assert far.avg_metric == pytest.approx(ev.avg_metric) and far.objective == pytest.approx(
        ev.objective)


@pytest.fixture(scope="module")
def selected_run(scenario: Scenario, tmp_path_factory: pytest.TempPathFactory,
                 ) -> tuple[ContingencyTrainer, Path]:
    out = tmp_path_factory.mktemp("selected")
    trainer, _ = run_training(scenario, TINY, out)
    return trainer, out


def test_contingency_learners_are_judged_only_against_the_final_reference(
        selected_run: tuple[ContingencyTrainer, Path]) -> None:
    trainer, out = selected_run
    assert trainer.selector is not None
    with (out / "selection.csv").open() as f:
        rows = list(csv.DictReader(f))
    by = {n: [int(r["steps"]) for r in rows if r["policy"] == n] for n in NAMES}
    assert by["pi_star"][-1] == 300 and len(by["pi_star"]) >= 5
    # pi1 trains in lockstep with pi* from pi*'s buffer being full (200 transitions) on, so
    # when pi* is done pi1 has about 100: no earlier evaluation of it counts.
    assert by["pi1"] and by["pi1"][0] >= 300 - 200 - 4 and by["pi1"][-1] == 400
    # pi2_rbinit starts once pi1_rbinit has finished: every evaluation of it counts, the first
    # once it has been updated (learning_starts = 64 transitions).
    assert by["pi2_rbinit"][0] == 64 and by["pi2_rbinit"][-1] == 400


def test_shipped_weights_are_the_selected_checkpoint_and_final_ones_lie_beside(
        scenario: Scenario, selected_run: tuple[ContingencyTrainer, Path]) -> None:
    trainer, out = selected_run
    assert trainer.selector is not None
    for k, name in enumerate(NAMES):
        meta = json.loads((out / f"{name}.json").read_text())
        sel = meta["selection"]
        own = [e for e in trainer.selector.history if e.policy == name]
        best = max(own, key=lambda e: e.objective)
        assert sel["chosen"] == dataclasses.asdict(best) and sel["evaluations"] == len(own)
        shipped = load_checkpoint(out / f"{name}.safetensors", scenario)
        final = load_checkpoint(out / FINAL_WEIGHTS / f"{name}.safetensors", scenario)
        online = trainer.actors[k].learner.online.state_dict()
        for key, v in online.items():
            np.testing.assert_array_equal(final.weights[key], v.numpy())
        same = all(np.array_equal(shipped.weights[key], final.weights[key]) for key in online)
        assert same == (best.steps == own[-1].steps), name


def test_several_runs_two_processes_each_in_its_own_directory(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "runs"
    rc = train_cli.main(["--out", str(out), "--seeds", "4", "5", "--total-steps", "240",
                         "--contingency-steps", "80", "--buffer-capacity", "200",
                         "--learning-starts", "64", "--batch-size", "32",
                         "--envs-per-policy", "4", "--hidden-sizes", "8", "--jobs", "2",
                         "--selection-every", "40", "--selection-episodes", "8"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "4 task(s) on 2 process(es)" in text        # per run: pi1; pi1_rbinit + pi2_rbinit
    for s in (4, 5):
        run = out / f"seed{s}"
        for name in NAMES:
            meta = json.loads((run / f"{name}.json").read_text())
            assert meta["seed"] == s and meta["selection"]["every_steps"] == 40
            assert (run / FINAL_WEIGHTS / f"{name}.safetensors").is_file()
        with (run / "selection.csv").open() as f:
            assert {r["policy"] for r in csv.DictReader(f)} == set(NAMES)
    runs = json.loads((out / "runs.json").read_text())
    assert runs["seeds"] == [4, 5] and runs["wall_s"] > 0
    assert not list(out.glob("seed*/.job*"))


def test_paper_literal_training_keeps_final_weights(tmp_path: Path) -> None:
    out = tmp_path / "literal"
    rc = train_cli.main(["--out", str(out), "--seed", "2", "--paper-literal", "--total-steps",
                         "240", "--contingency-steps", "80", "--buffer-capacity", "200",
                         "--learning-starts", "64", "--batch-size", "32",
                         "--envs-per-policy", "4", "--hidden-sizes", "8", "--jobs", "1"])
    assert rc == 0
    meta = json.loads((out / "pi1.json").read_text())
    t = meta["training"]
    assert t["contingency"] == ["pi1", "pi1_rbinit"] and not (out / "pi2_rbinit.json").exists()
    assert (t["penalty_phase"], t["selection_every"]) == ("episode", 0)
    assert t["contingency_gamma"] == t["gamma"]
    assert "selection" not in meta and not (out / FINAL_WEIGHTS).exists()


def test_selection_options_are_validated() -> None:
    for name, value in (("selection_every", -1), ("selection_episodes", 0)):
        with pytest.raises(ValueError, match=name):
            TrainConfig(**{name: value})
