"""The trajectory penalty (paper eq. 3-4, §5.2) and where Algorithm 1 puts it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import torch

from contingency_ros.scenario import Scenario
from contingency_ros.simulator import SimState, StepOutcome
from contingency_ros.training.algorithm1 import ContingencyTrainer, EpisodeLog, TrainConfig
from contingency_ros.training.penalty import TrajectoryPenalty

PEN = TrajectoryPenalty()      # alpha 3, delta 0.1, speeds over [0, 9] m/s in 10 cells


def test_defaults_are_the_papers() -> None:
    assert (PEN.alpha, PEN.delta) == (3.0, 0.1)
    assert PEN.max_speed_mps == 9.0          # the ego's v_max of the packaged scenario


def test_identical_speed_sets_have_metric_zero() -> None:
    v = np.array([0.0, 1.0, 2.5, 6.0, 6.0, 8.9])
    assert PEN.metric(v, v.copy()) == 0.0
    assert PEN.reward(PEN.metric(v, v)) == pytest.approx(-30.0)          # -alpha / delta
    # Same density, different samples: every speed in the cell [0.9, 1.8).
    assert PEN.metric(np.array([1.0, 1.1]), np.array([1.2, 1.3, 1.4, 1.5])) == pytest.approx(0.0)


def test_disjoint_speed_sets_have_metric_two() -> None:
    m = PEN.metric(np.full(5, 1.0), np.full(7, 8.0))
    assert m == pytest.approx(2.0)
    assert PEN.reward(m) == pytest.approx(-3.0 / 2.1)
    assert PEN.metric(np.array([0.1, 2.0, 4.0]), np.array([8.5, 6.5])) == pytest.approx(2.0)


def test_partial_overlap_by_hand() -> None:
    # densities x cell width: a = (1/2 in cell 0, 1/2 in cell 5); b = (3/4 cell 0, 1/4 cell 9)
    a = np.array([0.5, 5.0])
    b = np.array([0.5, 0.5, 0.5, 8.5])
    assert PEN.metric(a, b) == pytest.approx(0.25 + 0.5 + 0.25)
    assert PEN.reward(1.0) == pytest.approx(-3.0 / 1.1)


def test_metric_is_symmetric_and_bounded() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        a = rng.uniform(-1, 10, rng.integers(1, 40))
        b = rng.uniform(-1, 10, rng.integers(1, 40))
        m = PEN.metric(a, b)
        assert m == pytest.approx(PEN.metric(b, a), abs=1e-12)
        assert 0.0 <= m <= 2.0 + 1e-12
        assert PEN.reward(m) <= PEN.reward(2.0)        # the least penalty is for disjoint ones


def test_density_integrates_to_one() -> None:
    rng = np.random.default_rng(2)
    for bins, vmax in ((10, 9.0), (7, 12.0), (1, 5.0)):
        pen = TrajectoryPenalty(max_speed_mps=vmax, bins=bins)
        d = pen.density(rng.uniform(-2.0, vmax + 3.0, 50))
        assert d.shape == (bins,)
        assert np.all(d >= 0)
        assert float(d.sum() * vmax / bins) == pytest.approx(1.0)


def test_speeds_clipped_to_zero_and_vmax() -> None:
    np.testing.assert_array_equal(PEN.density(np.array([-3.0])), PEN.density(np.array([0.0])))
    np.testing.assert_array_equal(PEN.density(np.array([12.0])), PEN.density(np.array([9.0])))
    assert PEN.density(np.array([-3.0]))[0] == pytest.approx(10 / 9)
    assert PEN.density(np.array([42.0]))[-1] == pytest.approx(10 / 9)
    assert PEN.metric(np.array([-1.0]), np.array([0.2])) == 0.0
    assert PEN.metric(np.array([20.0]), np.array([8.5])) == 0.0


def test_refusals() -> None:
    with pytest.raises(ValueError, match="empty"):
        PEN.density(np.array([]))
    with pytest.raises(ValueError, match="empty"):
        PEN.metric(np.array([]), np.array([1.0]))
    for delta in (0.0, -0.1):
        with pytest.raises(ValueError, match="delta"):
            TrajectoryPenalty(delta=delta)
    with pytest.raises(ValueError):
        TrajectoryPenalty(bins=0)
    with pytest.raises(ValueError):
        TrajectoryPenalty(max_speed_mps=0.0)


# ------------------------------------------------------------------- the penalty in Algorithm 1
@dataclass
class StepRecord:
    actor: str
    env_reward: np.ndarray          # R of the step, before any penalty
    ended: np.ndarray               # indices of the episodes that ended with this step
    stored_reward: np.ndarray | None = None
    episodes_before: int = 0        # len(trainer.episodes) when the transitions were stored
    reference_speeds: list[np.ndarray] | None = None   # of each learner R_pen refers to
    trajectories: list[np.ndarray] = field(default_factory=list)   # ego speeds of ended episodes


def instrumented_run(scenario: Scenario, config: TrainConfig) -> tuple[ContingencyTrainer,
                                                                       list[StepRecord]]:
    """Run a trainer while recording, per batched step, the environment's rewards, the rewards
    stored in the replay buffer, and each finished episode's ego-speed trajectory (of the
    approach only, before the ego passes the intersection, with ``penalty_phase =
    "approach"``), recomputed here from the simulator's states."""
    torch.manual_seed(0)
    trainer = ContingencyTrainer(scenario, config)
    by_state = {id(a.state): a for a in trainer.actors}
    approach_only = config.penalty_phase == "approach"
    exit_s = trainer.sim.table.zone_exit_s_m
    speeds: dict[str, list[list[float]]] = {}
    fresh: dict[str, np.ndarray] = {}
    records: list[StepRecord] = []
    real_step = trainer.sim.step

    def step(state: SimState, action: Any, active: Any = None) -> StepOutcome:
        if id(state) not in by_state:         # checkpoint selection's held-out episodes
            return real_step(state, action, active)
        actor = by_state[id(state)]
        name = actor.spec.name
        if name not in speeds:
            speeds[name] = [[] for _ in range(state.batch_size)]
            fresh[name] = np.ones(state.batch_size, dtype=bool)
        def keep(e: int) -> bool:
            return not approach_only or bool(state.ego_s_m[e] < exit_s)

        for i in np.flatnonzero(fresh[name]):
            speeds[name][i] = [float(state.ego_v_mps[i])] if keep(i) else []   # o_0
        fresh[name][:] = False
        out = real_step(state, action, active)
        for e in range(state.batch_size):
            if keep(e):
                speeds[name][e].append(float(state.ego_v_mps[e]))
        ended = np.flatnonzero(out.terminated | out.truncated)
        fresh[name][ended] = True
        records.append(StepRecord(name, out.reward.copy(), ended,
                                  trajectories=[np.array(speeds[name][i]) for i in ended]))
        return out

    trainer.sim.step = step  # type: ignore[method-assign]
    for actor in trainer.actors:
        buf = actor.learner.buffer
        real_add = buf.add

        def add(*args: Any, _real: Any = real_add, _name: str = actor.spec.name) -> None:
            rec = records[-1]
            assert rec.actor == _name
            rec.stored_reward = np.asarray(args[2], dtype=np.float32).copy()
            rec.episodes_before = len(trainer.episodes)
            rec.reference_speeds = []
            spec = trainer.actors[trainer.index[_name]].spec
            for r in spec.references or ("pi_star",):
                ref = trainer.actors[trainer.index[r]].learner.buffer
                idx = ref.latest(len(ref))
                if approach_only:
                    progress_s = (ref.obs[idx, 0].astype(np.float64)
                                  * scenario.observation.ego_progress_scale_m
                                  + trainer.sim.path.conflict_s_m)
                    idx = idx[progress_s < exit_s - 1e-4]
                idx = idx[:config.reference_samples]
                rec.reference_speeds.append(ref.obs[idx, 1].astype(np.float64)
                                            * scenario.observation.speed_scale_mps)
            _real(*args)

        buf.add = add  # type: ignore[method-assign, assignment]
    trainer.train()
    return trainer, records


@pytest.fixture(scope="module", params=["approach", "episode"])
def tiny_run(scenario: Scenario, request: pytest.FixtureRequest,
             ) -> tuple[ContingencyTrainer, list[StepRecord]]:
    cfg = TrainConfig(seed=3, total_steps=400, contingency_steps=400, buffer_capacity=200,
                      learning_starts=64, batch_size=32, envs_per_policy=4,
                      target_update_every=20, epsilon_fraction=0.5, hidden_sizes=(16,),
                      penalty_phase=request.param)
    return instrumented_run(scenario, cfg)


def logs_of(trainer: ContingencyTrainer, rec: StepRecord) -> list[EpisodeLog]:
    return trainer.episodes[rec.episodes_before:rec.episodes_before + len(rec.ended)]


def test_trainer_penalises_only_the_last_transition_of_contingency_episodes(
        tiny_run: tuple[ContingencyTrainer, list[StepRecord]]) -> None:
    trainer, records = tiny_run
    pen = trainer.penalty
    seen: dict[str, int] = {"pi_star": 0, "pi1": 0, "pi1_rbinit": 0, "pi2_rbinit": 0}
    for rec in records:
        assert rec.stored_reward is not None
        running = np.setdiff1d(np.arange(rec.env_reward.size), rec.ended)
        # Transitions that do not end an episode are stored with the environment's reward only.
        np.testing.assert_array_equal(rec.stored_reward[running],
                                      rec.env_reward[running].astype(np.float32))
        logs = logs_of(trainer, rec)
        assert [e.policy for e in logs] == [rec.actor] * len(rec.ended)
        for j, (i, log) in enumerate(zip(rec.ended, logs, strict=True)):
            seen[rec.actor] += 1
            added = float(rec.stored_reward[i]) - float(np.float32(rec.env_reward[i]))
            if rec.actor == "pi_star":
                assert log.penalty == 0.0
                assert added == 0.0                       # pi* never receives R_pen
            else:
                assert log.penalty == pytest.approx(pen.reward(log.metric), rel=1e-9)
                assert log.penalty < 0
                assert added == pytest.approx(log.penalty, abs=1e-5)   # r_T + R_pen
            # M of eq. 3 between this episode's ego speeds and pi*'s latest buffer samples;
            # for pi2_rbinit, the distance to the nearer of pi*'s and pi1_rbinit's.
            assert rec.reference_speeds is not None
            assert len(rec.reference_speeds) == (2 if rec.actor == "pi2_rbinit" else 1)
            expected = min(pen.metric(rec.trajectories[j], r) for r in rec.reference_speeds)
            assert log.metric == pytest.approx(expected, abs=1e-9), (rec.actor, j)
    assert min(seen.values()) >= 5, seen


def test_pi_star_metric_is_computed_but_not_rewarded(
        tiny_run: tuple[ContingencyTrainer, list[StepRecord]]) -> None:
    trainer, _ = tiny_run
    star = [e for e in trainer.episodes if e.policy == "pi_star"]
    assert star and all(e.penalty == 0.0 for e in star)
    assert any(e.metric > 0.0 for e in star)
    assert all(0.0 <= e.metric <= 2.0 + 1e-9 for e in trainer.episodes)
    cont = [e for e in trainer.episodes if e.policy != "pi_star"]
    assert cont and all(-3.0 / 0.1 <= e.penalty <= -3.0 / 2.1 + 1e-9 for e in cont)


def test_logged_score_excludes_the_penalty(
        tiny_run: tuple[ContingencyTrainer, list[StepRecord]]) -> None:
    """EpisodeLog.score is R only (Fig. 3a): steps of -0.1 and -5 for a collision."""
    trainer, _ = tiny_run
    for e in trainer.episodes:
        if e.from_buffer:
            continue                           # credited reward: test_rbinit checks those
        expected = -0.1 * e.decisions + (-4.9 if e.collided else 0.0)
        assert e.score == pytest.approx(expected, abs=1e-6), e


def test_learners_alternate_and_contingency_starts_when_pi_star_buffer_is_full(
        tiny_run: tuple[ContingencyTrainer, list[StepRecord]]) -> None:
    trainer, records = tiny_run
    order = [r.actor for r in records]
    envs, cap = trainer.config.envs_per_policy, trainer.config.buffer_capacity
    first = order.index("pi1")
    assert order[:first] == ["pi_star"] * (cap // envs)          # pi*'s buffer is full
    assert order.index("pi1_rbinit") == first + 1
    star_steps = trainer.config.total_steps // envs
    both = order[first:first + 3 * (star_steps - cap // envs)]
    assert both == ["pi1", "pi1_rbinit", "pi_star"] * (len(both) // 3)   # one decision each
    assert order.count("pi_star") == star_steps
    assert order.count("pi1") == order.count("pi1_rbinit") == order.count("pi2_rbinit") == (
        trainer.config.contingency_steps // envs)
    # pi2_rbinit refers to pi1_rbinit: it starts once pi1_rbinit has taken all its steps.
    last = len(order) - 1 - order[::-1].index("pi1_rbinit")
    assert order.index("pi2_rbinit") > last
