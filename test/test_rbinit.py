"""Replay-buffer initialisation (paper §4.2, §5.2, appendix A.2): eligible observations, the
map from an observation back onto a state, the credited reward, and its use in Algorithm 1."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from contingency_ros.scenario import Scenario
from contingency_ros.simulator import AGGRESSIVE, SimState, Simulator, StepOutcome
from contingency_ros.training import rbinit
from contingency_ros.training.algorithm1 import ContingencyTrainer, TrainConfig
from contingency_ros.training.replay import ReplayBuffer

# Action mix: mostly accelerating (egos that cross), some braking; a quarter of the egos stop
# and wait, so the stream passes and fewer than K targets remain in view.
ACTION_P = np.array([0.1, 0.1, 0.1, 0.1, 0.2, 0.4])


def collect(sim: Simulator, envs: int, seed: int, spare_rows: int = 50,
            ) -> tuple[ReplayBuffer, NDArray[np.float64]]:
    """A pi*-like buffer filled by random-action episodes on the training distribution, with
    the true ego arc length of each stored observation; ``spare_rows`` rows are left empty."""
    rng = np.random.default_rng(seed)
    state = sim.sample_initial_state(rng, envs, p_aggressive=1.0)
    rows: list[tuple[Any, ...]] = []
    active = np.ones(envs, dtype=bool)
    while active.any():
        obs = sim.observation(state)
        actions = np.where(np.arange(envs) < envs * 3 // 4,
                           rng.choice(sim.n_actions, envs, p=ACTION_P), 0)
        idx = np.flatnonzero(active)
        before = (state.ego_s_m.copy(), state.decision_index.copy(), state.score.copy())
        out = sim.step(state, actions, active)
        nxt = sim.observation(state)
        rows.append((obs[idx], actions[idx], out.reward[idx], nxt[idx], out.terminated[idx],
                     before[1][idx], before[2][idx], before[0][idx]))
        active &= ~(out.terminated | out.truncated)
    n = sum(r[0].shape[0] for r in rows)
    buf = ReplayBuffer(n + spare_rows, sim.observation_size)
    for r in rows:
        buf.add(*r[:7])
    return buf, np.concatenate([r[7] for r in rows])


@pytest.fixture(scope="module")
def recorded(sim: Simulator) -> tuple[ReplayBuffer, NDArray[np.float64]]:
    return collect(sim, envs=48, seed=11)


def has_far_target(sim: Simulator, obs: NDArray[np.float32]) -> bool:
    """A real target observed beyond the empty-slot distance."""
    o = sim.scenario.observation
    return bool(np.any(obs[2::2] * o.target_distance_scale_m > o.absent_target_distance_m + 1e-3))


def present_slots(sim: Simulator, obs: NDArray[np.float32]) -> int:
    o = sim.scenario.observation
    d = obs[2::2] * o.target_distance_scale_m
    return int(np.sum(np.abs(d - o.absent_target_distance_m) > 1e-3))


def test_eligible_indices_are_the_egos_before_the_intersection(
        sim: Simulator, recorded: tuple[ReplayBuffer, NDArray[np.float64]]) -> None:
    buf, ego_s = recorded
    idx = rbinit.eligible_indices(sim, buf)
    want = np.flatnonzero(ego_s < sim.table.zone_exit_s_m)
    np.testing.assert_array_equal(idx, want)
    assert 0 < idx.size < len(buf)                     # both kinds are in the buffer
    assert idx.max() < len(buf)                        # the empty rows are never eligible
    # The intersection here is the end of the conflict zone, past the conflict point.
    assert sim.table.zone_exit_s_m > sim.path.conflict_s_m


@pytest.mark.parametrize("far", [False, True],
                         ids=["targets_within_100m", "a_target_beyond_100m"])
def test_state_from_observation_reproduces_every_eligible_observation(
        sim: Simulator, recorded: tuple[ReplayBuffer, NDArray[np.float64]], far: bool) -> None:
    buf, _ = recorded
    sc = sim.scenario
    n, k_obs = sc.targets.count, sc.observation.targets_observed
    rng = np.random.default_rng(0)
    filled = {True: 0, False: 0}
    rows = [i for i in rbinit.eligible_indices(sim, buf) if has_far_target(sim, buf.obs[i]) == far]
    assert len(rows) > 50
    for i in rows:
        obs = buf.obs[i]
        s = rbinit.state_from_observation(sim, obs, int(buf.decision_index[i]),
                                          float(buf.score_before[i]), rng)
        assert s.batch_size == 1 and s.target_count == n
        np.testing.assert_allclose(sim.observation(s)[0], obs, rtol=1e-6, atol=1e-6)
        assert np.all(s.behaviour == AGGRESSIVE)
        assert s.decision_index[0] == buf.decision_index[i]
        assert s.score[0] == pytest.approx(float(buf.score_before[i]))
        d = s.target_d_m[0]
        assert np.all(np.diff(d) > 0), "targets must stay ordered front to back"
        k = present_slots(sim, obs)
        last_seen = (float(obs[2 + 2 * (k - 1)]) * sc.observation.target_distance_scale_m
                     if k else None)
        if k == k_obs:                 # the stream may go on: the rest spawn behind
            filled[True] += 1
            assert last_seen is not None
            behind = d[d > last_seen + 1e-4]
            assert behind.size == n - k_obs
            assert np.all(d >= sim.table.clear_d_m)
            gaps = np.diff(np.concatenate([[last_seen], behind]))
            assert np.all(gaps >= sc.vehicles.length_m + sc.targets.idm.minimum_gap_m - 1e-9)
        else:                          # fewer than K: the others are already past the zone
            filled[False] += 1
            assert np.sum(d < sim.table.clear_d_m) == n - k
            if last_seen is not None:
                assert d.max() == pytest.approx(last_seen, abs=1e-4)
        v, desired = s.target_v_mps[0], s.target_desired_v_mps[0]
        assert np.all(v >= 0)
        assert np.all(desired >= sc.targets.desired_speed_min_mps - 1e-9)
        assert np.all(desired <= sc.targets.desired_speed_max_mps + 1e-9)
    assert filled[True] > 0 and (far or filled[False] > 0), filled


def hand_observation(sim: Simulator, ego_progress_m: float, ego_v: float,
                     targets: list[tuple[float, float]]) -> NDArray[np.float32]:
    o = sim.scenario.observation
    obs = np.empty(o.size, dtype=np.float32)
    obs[0] = ego_progress_m / o.ego_progress_scale_m
    obs[1] = ego_v / o.speed_scale_mps
    for k in range(o.targets_observed):
        d, v = targets[k] if k < len(targets) else (o.absent_target_distance_m,
                                                     sim.scenario.targets.desired_speed_max_mps)
        obs[2 + 2 * k] = d / o.target_distance_scale_m
        obs[3 + 2 * k] = v / o.speed_scale_mps
    return obs


@pytest.mark.parametrize("seen", [[(12.0, 9.0), (40.0, 8.5)],                 # 2 of K = 4
                                  [],                                        # none left
                                  [(5.0, 9.5), (30.0, 8.0), (55.0, 9.0), (90.0, 10.0)],
                                  pytest.param([(5.0, 9.5), (30.0, 8.0), (70.0, 9.0),
                                                (120.0, 8.0)])])
def test_state_from_hand_made_observation(sim: Simulator, seen: list[tuple[float, float]]) -> None:
    obs = hand_observation(sim, -10.0, 5.5, seen)
    s = rbinit.state_from_observation(sim, obs, 7, -0.7, np.random.default_rng(1))
    np.testing.assert_allclose(sim.observation(s)[0], obs, rtol=1e-6, atol=1e-6)
    assert s.ego_s_m[0] == pytest.approx(sim.path.conflict_s_m - 10.0, abs=1e-5)
    assert s.ego_v_mps[0] == pytest.approx(5.5, abs=1e-5)
    assert (int(s.decision_index[0]), float(s.score[0])) == (7, pytest.approx(-0.7))
    n = sim.scenario.targets.count
    d = s.target_d_m[0]
    for dist, v in seen:                                   # observed targets kept as seen
        j = int(np.argmin(np.abs(d - dist)))
        assert d[j] == pytest.approx(dist, abs=1e-4)
        assert s.target_v_mps[0, j] == pytest.approx(v, abs=1e-5)
    if len(seen) == 4:
        assert np.sum(d > seen[-1][0] + 1e-6) == n - 4
        assert np.sum(d < sim.table.clear_d_m) == 0
    else:
        assert np.sum(d < sim.table.clear_d_m) == n - len(seen)


def test_sample_initial_state_none_without_eligible_rows(
        sim: Simulator, recorded: tuple[ReplayBuffer, NDArray[np.float64]]) -> None:
    rng = np.random.default_rng(2)
    assert rbinit.sample_initial_state(sim, ReplayBuffer(10, sim.observation_size), rng) is None
    buf, ego_s = recorded
    past = np.flatnonzero(ego_s >= sim.table.zone_exit_s_m)
    only_past = ReplayBuffer(past.size, sim.observation_size)
    only_past.add(buf.obs[past], buf.action[past], buf.reward[past], buf.next_obs[past],
                  buf.terminated[past] > 0.5, buf.decision_index[past], buf.score_before[past])
    assert rbinit.eligible_indices(sim, only_past).size == 0
    for _ in range(20):
        assert rbinit.sample_initial_state(sim, only_past, rng) is None


@pytest.mark.parametrize("with_far", [False, True],
                         ids=["targets_within_100m", "all_rows"])
def test_sample_initial_state_draws_eligible_rows_with_their_credited_score(
        sim: Simulator, recorded: tuple[ReplayBuffer, NDArray[np.float64]],
        with_far: bool) -> None:
    src, _ = recorded
    keep = np.array([with_far or not has_far_target(sim, o) for o in src.obs[:len(src)]])
    k = np.flatnonzero(keep)
    n = k.size
    buf = ReplayBuffer(n + 20, sim.observation_size)
    unique_score = -0.05 - 0.001 * np.arange(n)        # identifies the row a draw came from
    buf.add(src.obs[k], src.action[k], src.reward[k], src.next_obs[k], src.terminated[k] > 0.5,
            src.decision_index[k], unique_score)
    eligible = set(rbinit.eligible_indices(sim, buf).tolist())
    rng = np.random.default_rng(3)
    drawn: list[int] = []
    for _ in range(5 * len(eligible)):
        s = rbinit.sample_initial_state(sim, buf, rng)
        assert s is not None
        j = round((-0.05 - float(s.score[0])) / 0.001)
        assert float(s.score[0]) == pytest.approx(float(buf.score_before[j]))
        assert j in eligible
        assert s.decision_index[0] == buf.decision_index[j]
        np.testing.assert_allclose(sim.observation(s)[0], buf.obs[j], rtol=1e-6, atol=1e-6)
        assert not sim.passed_intersection(s)[0]
        drawn.append(j)
    assert len(set(drawn)) > 0.9 * len(eligible)        # uniform over the eligible rows


# -------------------------------------------------------------------------------- in Algorithm 1
@pytest.fixture(scope="module")
def rbinit_run(scenario: Scenario) -> dict[str, Any]:
    cfg = TrainConfig(seed=5, total_steps=400, contingency_steps=400, buffer_capacity=200,
                      learning_starts=64, batch_size=32, envs_per_policy=4, hidden_sizes=(16,),
                      epsilon_fraction=0.5, beta=0.5)
    trainer = ContingencyTrainer(scenario, cfg)
    sim = trainer.sim
    draws: list[dict[str, Any]] = []
    real_sample = rbinit.sample_initial_state

    def sample(sim_: Simulator, buffer: ReplayBuffer, rng: np.random.Generator,
               ) -> SimState | None:
        s = real_sample(sim_, buffer, rng)
        if s is not None:
            n = len(buffer)
            # Match on the ego's features (cheap and unique enough), the decision
            # index and the credited score.
            rows = np.flatnonzero(
                np.all(np.abs(buffer.obs[:n, :2] - sim_.observation(s)[0, :2]) < 1e-6, axis=1)
                & (buffer.decision_index[:n] == s.decision_index[0])
                & np.isclose(buffer.score_before[:n], s.score[0]))
            draws.append({"buffer_is_pi_star": buffer is trainer.reference.buffer,
                          "rows": rows, "eligible": rbinit.eligible_indices(sim_, buffer),
                          "start": (int(s.decision_index[0]), float(s.score[0]))})
        return s

    by_state = {id(a.state): a.spec.name for a in trainer.actors}
    fresh = {name: np.ones(cfg.envs_per_policy, dtype=bool) for name in by_state.values()}
    start = {name: [(0, 0.0)] * cfg.envs_per_policy for name in by_state.values()}
    ended_starts: list[tuple[str, int, float]] = []     # in the order episodes are logged
    real_step = sim.step

    def step(state: SimState, action: Any, active: Any = None) -> StepOutcome:
        if id(state) not in by_state:         # checkpoint selection's held-out episodes
            return real_step(state, action, active)
        name = by_state[id(state)]
        for i in np.flatnonzero(fresh[name]):
            start[name][i] = (int(state.decision_index[i]), float(state.score[i]))
        fresh[name][:] = False
        out = real_step(state, action, active)
        for i in np.flatnonzero(out.terminated | out.truncated):
            ended_starts.append((name, *start[name][i]))
            fresh[name][i] = True
        return out

    sim.step = step  # type: ignore[method-assign]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(rbinit, "sample_initial_state", sample)
        trainer.train()
    return {"trainer": trainer, "draws": draws, "ended_starts": ended_starts}


def test_trainer_rbinit_starts_are_eligible_and_credited(rbinit_run: dict[str, Any]) -> None:
    draws = rbinit_run["draws"]
    assert draws
    for d in draws:
        assert d["buffer_is_pi_star"]                      # sampled from pi*'s memory
        assert d["rows"].size >= 1                         # it is one of pi*'s observations ...
        assert set(d["rows"].tolist()) & set(d["eligible"].tolist())   # ... before the zone
    assert any(d["start"][0] > 0 for d in draws)            # a hand-off point mid-episode


def test_trainer_from_buffer_episodes_start_with_the_credited_score(
        rbinit_run: dict[str, Any]) -> None:
    trainer: ContingencyTrainer = rbinit_run["trainer"]
    ended = rbinit_run["ended_starts"]
    starts = {d["start"] for d in rbinit_run["draws"]}
    assert len(ended) == len(trainer.episodes)
    counts = {"pi_star": [0, 0], "pi1": [0, 0], "pi1_rbinit": [0, 0], "pi2_rbinit": [0, 0]}
    for e, (name, di0, score0) in zip(trainer.episodes, ended, strict=True):
        assert e.policy == name
        counts[name][int(e.from_buffer)] += 1
        if e.from_buffer:
            assert (di0, score0) in starts
        else:
            assert (di0, score0) == (0, 0.0)             # p(s_0): ego at the start, score 0
        # The logged score is the credited reward plus this episode's own rewards.
        own = -0.1 * (e.decisions - di0) + (-4.9 if e.collided else 0.0)
        assert e.score == pytest.approx(score0 + own, abs=1e-5), e
    assert counts["pi_star"][1] == 0 and counts["pi1"][1] == 0, counts   # never from the buffer
    for name in ("pi1_rbinit", "pi2_rbinit"):          # both start some episodes from pi*'s
        assert counts[name][0] > 0 and counts[name][1] > 0, counts
    in_progress = sum(int(trainer.actors[trainer.index[name]].from_buffer.sum())
                      for name in ("pi1_rbinit", "pi2_rbinit"))
    assert (counts["pi1_rbinit"][1] + counts["pi2_rbinit"][1] + in_progress
            == len(rbinit_run["draws"]))
    assert any(score0 < 0 for name, di0, score0 in ended if name == "pi1_rbinit")
