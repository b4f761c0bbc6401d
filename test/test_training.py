"""Algorithm 1 end to end: learning a trivial case, determinism, configuration, outputs, CLI."""

from __future__ import annotations

import csv
import dataclasses
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from contingency_ros.checkpoint import load_checkpoint, load_policy
from contingency_ros.cli import train as train_cli
from contingency_ros.episodes import run_policy, sample_initial_configurations
from contingency_ros.scenario import Scenario
from contingency_ros.simulator import Simulator
from contingency_ros.training.algorithm1 import (
    ContingencyTrainer,
    EpisodeLog,
    TrainConfig,
    run_training,
)
from contingency_ros.training.curves import plot_curves, read_curves

# A few hundred transitions per learner, every learner active (pi1 once pi*'s buffer is full).
TINY = TrainConfig(seed=1, total_steps=300, contingency_steps=200, buffer_capacity=200,
                   learning_starts=64, batch_size=32, envs_per_policy=4, hidden_sizes=(16,),
                   target_update_every=20)
NAMES = ("pi_star", "pi1", "pi1_rbinit", "pi2_rbinit")


@pytest.fixture(scope="module")
def tiny_run(scenario: Scenario, tmp_path_factory: pytest.TempPathFactory,
             ) -> tuple[ContingencyTrainer, Path]:
    out = tmp_path_factory.mktemp("tiny_run")
    trainer, elapsed = run_training(scenario, TINY, out)
    assert elapsed > 0
    return trainer, out


# ------------------------------------------------------------------------ learning a trivial case
def test_short_training_learns_full_throttle_when_traffic_is_never_in_the_way(
        scenario: Scenario, tmp_path: Path) -> None:
    # Oncoming traffic 400-500 m away: it cannot reach the intersection within an episode,
    # so the fastest way through (full acceleration) is optimal.
    easy = scenario.replace(**{"targets.first_distance_min_m": 400.0,
                               "targets.first_distance_max_m": 500.0})
    sim = Simulator(easy)
    initial = sample_initial_configurations(sim, 32, seed=1)
    full = int(np.argmax(easy.ego.accelerations_mps2))

    def mean_score(policy: Any) -> tuple[float, float]:
        res = run_policy(sim, policy, initial)
        return float(np.mean([r.score for r in res])), float(np.mean([r.success for r in res]))

    optimum, ok = mean_score(lambda o: np.full(o.shape[0], full))
    assert ok == 1.0
    for a in range(sim.n_actions):                     # no constant action does better
        assert mean_score(lambda o, a=a: np.full(o.shape[0], a))[0] <= optimum + 1e-9
    cfg = TrainConfig(seed=0, total_steps=3000, contingency=(), buffer_capacity=3000,
                      learning_starts=64, batch_size=32, envs_per_policy=8,
                      updates_per_step=0.5, epsilon_fraction=0.3, gamma=0.95,
                      learning_rate=3e-3, target_update_every=25, hidden_sizes=(64, 64))
    untrained, _ = mean_score(ContingencyTrainer(easy, cfg).reference.greedy_policy())
    trainer, _ = run_training(easy, cfg, tmp_path)
    assert [a.spec.name for a in trainer.actors] == ["pi_star"]       # pi* alone
    assert {e.policy for e in trainer.episodes} == {"pi_star"}
    assert sorted(p.name for p in tmp_path.glob("*.safetensors")) == ["pi_star.safetensors"]
    trained, success = mean_score(load_policy(tmp_path / "pi_star.safetensors", easy))
    assert untrained < optimum - 1.0                   # this seed starts far from the optimum
    assert success == 1.0
    assert trained >= optimum - 0.1, (untrained, trained, optimum)


# -------------------------------------------------------------------------------- determinism
def snapshot(trainer: ContingencyTrainer) -> dict[str, Any]:
    out: dict[str, Any] = {"episodes": [dataclasses.astuple(e) for e in trainer.episodes]}
    for a in trainer.actors:
        out[a.spec.name] = ({k: v.clone() for k, v in a.learner.online.state_dict().items()},
                            a.learner.buffer.obs.copy(), a.learner.buffer.reward.copy(),
                            a.steps, a.learner.updates)
    return out


def test_same_seed_same_weights(scenario: Scenario,
                                tiny_run: tuple[ContingencyTrainer, Path]) -> None:
    first, _ = tiny_run
    again = ContingencyTrainer(scenario, TINY)
    again.train()
    a, b = snapshot(first), snapshot(again)
    assert a["episodes"] == b["episodes"]
    for name in NAMES:
        wa, oa, ra, sa, ua = a[name]
        wb, ob, rb, sb, ub = b[name]
        assert (sa, ua) == (sb, ub)
        assert ua > 0                                   # every learner really trained
        for k in wa:
            assert torch.equal(wa[k], wb[k]), (name, k)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
    other = ContingencyTrainer(scenario, dataclasses.replace(TINY, seed=2))
    other.train()
    c = snapshot(other)
    for name in NAMES:
        assert not all(torch.equal(a[name][0][k], c[name][0][k]) for k in a[name][0])


def test_step_budgets(
        tiny_run: tuple[ContingencyTrainer, Path]) -> None:
    trainer, _ = tiny_run
    steps = {a.spec.name: a.steps for a in trainer.actors}
    assert steps == {"pi_star": 300, "pi1": 200, "pi1_rbinit": 200, "pi2_rbinit": 200}
    star = trainer.actors[0].learner.buffer
    assert star.full and star.added == 300
    for a in trainer.actors[1:]:
        assert a.learner.buffer.added == 200


# ----------------------------------------------------------------------------- configuration
BAD_VALUES = [
    ("total_steps", 0), ("contingency_steps", 0), ("envs_per_policy", 0),
    ("updates_per_step", 0.0), ("updates_per_step", -1.0), ("learning_starts", 10),
    ("buffer_capacity", 50), ("batch_size", 0), ("learning_rate", 0.0), ("learning_rate", -1e-3),
    ("gamma", 0.0), ("gamma", 1.5), ("target_update_every", 0), ("epsilon_end", -0.1),
    ("epsilon_end", 1.2), ("epsilon_fraction", 0.0), ("epsilon_fraction", 1.5), ("delta", 0.0),
    ("delta", -0.1), ("beta", -0.1), ("beta", 1.5), ("reference_samples", 0),
    ("hidden_sizes", ()), ("hidden_sizes", (16, 0)),
    ("contingency", ("pi2",)), ("contingency", ("pi1", "pi1")),
    ("contingency", ("pi1", "pi2_rbinit")),       # pi2_rbinit refers to pi1_rbinit
]


@pytest.mark.parametrize(("name", "value"), BAD_VALUES)
def test_train_config_refuses_bad_values_naming_the_field(name: str, value: Any) -> None:
    base = {"batch_size": 32, "learning_starts": 64, "buffer_capacity": 200}
    if name == "batch_size":
        base.pop("batch_size")
    with pytest.raises(ValueError, match=rf"\b{name} = "):
        TrainConfig(**{**base, name: value})


# Values TrainConfig once accepted, with what they did then; each is now refused by name.
UNCHECKED = [
    pytest.param("max_grad_norm", -1.0, id="max_grad_norm<0 (clip_grad_norm_ flips the "
                                           "gradient: ascent)"),
    pytest.param("max_grad_norm", 0.0, id="max_grad_norm=0 (zero gradients)"),
    pytest.param("penalty_bins", 0, id="penalty_bins=0 (fails later, message without the name)"),
    pytest.param("seed", -1, id="seed<0 (SeedSequence fails later)"),
    pytest.param("alpha", -3.0, id="alpha<0 (R_pen becomes a bonus for similarity)"),
    pytest.param("epsilon_start", 1.5, id="epsilon_start>1 (message names epsilon_end)"),
]


@pytest.mark.parametrize(("name", "value"), UNCHECKED)
def test_train_config_refuses_unchecked_values(name: str, value: Any) -> None:
    with pytest.raises(ValueError, match=rf"\b{name} = "):
        TrainConfig(**{name: value})


def test_train_config_defaults_are_the_papers() -> None:
    c = TrainConfig()
    assert (c.alpha, c.delta, c.beta, c.reference_samples) == (3.0, 0.1, 0.5, 100)
    assert c.contingency


# ----------------------------------------------------------------------------------- outputs
def test_run_training_writes_checkpoints_and_curves(
        scenario: Scenario, tiny_run: tuple[ContingencyTrainer, Path]) -> None:
    trainer, out = tiny_run
    roles = {"pi_star": "optimal", "pi1": "contingency", "pi1_rbinit": "contingency",
             "pi2_rbinit": "contingency"}
    for actor in trainer.actors:
        name = actor.spec.name
        ckpt = load_checkpoint(out / f"{name}.safetensors", scenario)
        assert (ckpt.name, ckpt.role) == (name, roles[name])
        for k, v in actor.learner.online.state_dict().items():
            np.testing.assert_array_equal(ckpt.weights[k], v.numpy())
        meta = json.loads((out / f"{name}.json").read_text())
        want = json.loads(json.dumps(dataclasses.asdict(TINY)))
        assert {k: meta["training"][k] for k in want} == want
        assert meta["seed"] == TINY.seed
        assert meta["environment_steps"] == actor.steps
        assert meta["gradient_updates"] == actor.learner.updates > 0
    with (out / "training_curves.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == [fl.name for fl in dataclasses.fields(EpisodeLog)]
    assert len(rows) - 1 == len(trainer.episodes) > 0
    first = dict(zip(rows[0], rows[1], strict=True))
    e = trainer.episodes[0]
    assert first["policy"] == e.policy and float(first["score"]) == pytest.approx(e.score)
    curves = read_curves(out / "training_curves.csv")
    assert set(curves) == set(NAMES)
    for name in NAMES:
        logs = [x for x in trainer.episodes if x.policy == name]
        np.testing.assert_allclose(curves[name]["metric"], [x.metric for x in logs])
        np.testing.assert_array_equal(curves[name]["success"], [float(x.success) for x in logs])
    png = plot_curves(out / "training_curves.csv", out / "plots" / "curves.png", window=5)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------------------------------ CLI
def test_train_help_documents_every_option(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        train_cli.main(["--help"])
    assert exc.value.code == 0
    text = re.sub(r"\s+", " ", capsys.readouterr().out)
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        assert re.search(rf"{flag}\b", text), flag
        assert re.sub(r"\s+", " ", f.metadata["help"]) in text, f.name
    assert "--out" in text and "--scenario" in text


def test_train_cli_tiny_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    rc = train_cli.main(["--out", str(out), "--seed", "3", "--total-steps", "240",
                         "--contingency-steps", "80", "--buffer-capacity", "200",
                         "--learning-starts", "64", "--batch-size", "32",
                         "--envs-per-policy", "4", "--hidden-sizes", "8", "8", "--jobs", "1"])
    assert rc == 0
    for name in NAMES:
        assert (out / f"{name}.safetensors").is_file() and (out / f"{name}.json").is_file()
    assert (out / "training_curves.csv").is_file()
    assert (out / "training_curves.png").read_bytes()[:4] == b"\x89PNG"
    meta = json.loads((out / "pi1.json").read_text())
    assert meta["network"]["hidden_sizes"] == [8, 8]
    assert meta["training"]["seed"] == 3 and meta["training"]["contingency_steps"] == 80
    assert "done in" in capsys.readouterr().out


def test_train_cli_refuses_bad_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = train_cli.main(["--out", str(tmp_path / "never"), "--gamma", "1.5"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "gamma" in err and "Traceback" not in err
    assert not (tmp_path / "never").exists()


def test_a_learner_is_the_same_whether_or_not_a_later_one_trains_after_it(
        scenario: Scenario) -> None:
    """pi2_rbinit starts once pi1_rbinit has finished and draws from its own generators: pi*
    and pi1_rbinit come out identical without it, which lets runs keep their earlier policies
    and the processes of a run split its learners."""
    def weights(contingency: tuple[str, ...]) -> dict[str, dict[str, torch.Tensor]]:
        trainer = ContingencyTrainer(scenario, dataclasses.replace(TINY, contingency=contingency))
        trainer.train()
        return {a.spec.name: a.learner.online.state_dict() for a in trainer.actors}
    alone, with_second = weights(("pi1_rbinit",)), weights(("pi1_rbinit", "pi2_rbinit"))
    for name in ("pi_star", "pi1_rbinit"):
        for k, v in alone[name].items():
            assert torch.equal(v, with_second[name][k]), (name, k)
    assert not all(torch.equal(v, with_second["pi2_rbinit"][k])
                   for k, v in with_second["pi1_rbinit"].items())


def test_contingency_learners_split_into_groups_that_train_apart() -> None:
    from contingency_ros.cli.train import task_groups
    assert task_groups(("pi1", "pi1_rbinit", "pi2_rbinit")) == [("pi1",),
                                                                 ("pi1_rbinit", "pi2_rbinit")]
    assert task_groups(("pi1", "pi1_rbinit")) == [("pi1",), ("pi1_rbinit",)]
    assert task_groups(()) == []
