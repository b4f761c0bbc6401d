"""Double DQN (paper §2.1): the regression target, the replay memory and the learner."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from numpy.typing import NDArray
from torch import nn

from contingency_ros.qnetwork import QNetwork
from contingency_ros.training.dqn import DQNConfig, DQNLearner, double_dqn_targets
from contingency_ros.training.mlp import Adam, NumpyMLP, clip_grad_norm
from contingency_ros.training.replay import ReplayBuffer, Transitions


class TableQ:
    """Q(o, .) = table[int(o[0])]: a hand-set Q-function over a few discrete observations."""

    def __init__(self, table: list[list[float]]) -> None:
        self.table = np.asarray(table, dtype=np.float32)

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        return self.table[obs[:, 0].astype(np.int64)]


# Next observations 0, 1, 2. The online argmax (theta) and the target argmax (theta') differ in
# rows 0 and 1, so plain DQN (max of the target net) and Double DQN give different targets.
ONLINE = TableQ([[1.0, 5.0, 2.0],     # argmax 1
                 [0.0, 0.0, 9.0],     # argmax 2
                 [7.0, 0.0, 0.0]])    # argmax 0
TARGET = TableQ([[10.0, 3.0, 7.0],    # argmax 0, value at the online argmax: 3
                 [4.0, 8.0, 1.0],     # argmax 1, value at the online argmax: 1
                 [6.0, 100.0, 0.0]])  # value at the online argmax: 6 (unused: terminated)


def batch(reward: list[float], next_obs: list[int], terminated: list[float]) -> Transitions:
    b = len(reward)
    nxt = np.zeros((b, 2), dtype=np.float32)
    nxt[:, 0] = next_obs
    return Transitions(obs=np.zeros((b, 2), dtype=np.float32),
                       action=np.zeros(b, dtype=np.int64),
                       reward=np.asarray(reward, dtype=np.float32),
                       next_obs=nxt,
                       terminated=np.asarray(terminated, dtype=np.float32))


def test_double_dqn_target_uses_online_argmax_and_target_value() -> None:
    y = double_dqn_targets(ONLINE, TARGET, batch([0.5, -1.0, 2.0], [0, 1, 2], [0, 0, 1]), 0.9)
    # row 0: 0.5 + 0.9 * Q'(o0, argmax Q(o0)) = 0.5 + 0.9 * 3; plain DQN would use 10.
    # row 1: -1 + 0.9 * 1; row 2 terminated: no bootstrap.
    np.testing.assert_allclose(y, [3.2, -0.1, 2.0], rtol=1e-6)
    assert y.shape == (3,) and y.dtype == np.float32


def test_double_dqn_target_discount_and_termination() -> None:
    b = batch([0.0, 0.0, 1.0, 1.0], [0, 2, 0, 2], [0, 0, 1, 1])
    np.testing.assert_allclose(double_dqn_targets(ONLINE, TARGET, b, 0.5),
                               [1.5, 3.0, 1.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(double_dqn_targets(ONLINE, TARGET, b, 1.0),
                               [3.0, 6.0, 1.0, 1.0], rtol=1e-6)
    # The roles of the two networks matter: swapped, the target changes.
    swapped = double_dqn_targets(TARGET, ONLINE, b, 1.0)
    np.testing.assert_allclose(swapped, [1.0, 0.0, 1.0, 1.0], rtol=1e-6)


def test_double_dqn_target_with_linear_networks() -> None:
    online = np.array([[1.0, 0.0], [0.0, 1.0]], np.float32)     # Q = (o0, o1)
    target = np.array([[0.0, 1.0], [1.0, 0.0]], np.float32)     # Q' = (o1, o0)
    b = Transitions(obs=np.zeros((2, 2), np.float32), action=np.zeros(2, np.int64),
                    reward=np.array([1.0, 1.0], np.float32),
                    next_obs=np.array([[2.0, 5.0], [4.0, 3.0]], np.float32),
                    terminated=np.zeros(2, np.float32))
    # row 0: online argmax 1 -> Q'(., 1) = o0 = 2; row 1: online argmax 0 -> Q'(., 0) = o1 = 3
    np.testing.assert_allclose(double_dqn_targets(lambda o: o @ online, lambda o: o @ target,
                                                  b, 0.5),
                               [1.0 + 0.5 * 2.0, 1.0 + 0.5 * 3.0])


# ------------------------------------------------------------------------------ replay buffer
def add_rows(buf: ReplayBuffer, first: int, count: int) -> None:
    """Transitions numbered first..first+count-1, every field derived from the number."""
    k = np.arange(first, first + count)
    obs = np.repeat(k[:, None].astype(np.float32), buf.obs.shape[1], axis=1)
    buf.add(obs, k % 3, -k.astype(np.float32), obs + 0.5, k % 2 == 0, k, k * 0.25)


def test_replay_buffer_wraps_around() -> None:
    buf = ReplayBuffer(5, 3)
    assert len(buf) == 0 and not buf.full
    add_rows(buf, 1, 3)
    assert len(buf) == 3 and not buf.full and buf.added == 3
    add_rows(buf, 4, 4)                     # transitions 4..7: 6 and 7 overwrite rows 0 and 1
    assert len(buf) == 5 and buf.full and buf.added == 7
    np.testing.assert_array_equal(buf.obs[:, 0], [6, 7, 3, 4, 5])
    np.testing.assert_array_equal(buf.next_obs[:, 1], [6.5, 7.5, 3.5, 4.5, 5.5])
    np.testing.assert_array_equal(buf.action, np.array([6, 7, 3, 4, 5]) % 3)
    np.testing.assert_array_equal(buf.reward, [-6, -7, -3, -4, -5])
    np.testing.assert_array_equal(buf.terminated, [1, 0, 0, 1, 0])
    np.testing.assert_array_equal(buf.decision_index, [6, 7, 3, 4, 5])
    np.testing.assert_array_equal(buf.score_before, [1.5, 1.75, 0.75, 1.0, 1.25])


def test_replay_buffer_latest_is_most_recent_first() -> None:
    buf = ReplayBuffer(5, 1)
    add_rows(buf, 1, 2)
    np.testing.assert_array_equal(buf.obs[buf.latest(10), 0], [2, 1])   # fewer than asked
    add_rows(buf, 3, 5)                                                 # 1..7 added, 3..7 kept
    np.testing.assert_array_equal(buf.obs[buf.latest(3), 0], [7, 6, 5])
    np.testing.assert_array_equal(buf.obs[buf.latest(5), 0], [7, 6, 5, 4, 3])
    np.testing.assert_array_equal(buf.obs[buf.latest(99), 0], [7, 6, 5, 4, 3])
    assert buf.latest(0).size == 0


def test_replay_buffer_samples_only_filled_rows() -> None:
    buf = ReplayBuffer(100, 2)
    add_rows(buf, 1, 10)
    rng = np.random.default_rng(0)
    s = buf.sample(2000, rng)
    assert s.obs.shape == (2000, 2) and s.next_obs.shape == (2000, 2)
    assert set(np.unique(s.obs[:, 0]).tolist()) == set(range(1, 11))   # never an empty row
    # Each sampled transition is one stored row, fields kept together.
    np.testing.assert_array_equal(s.reward, -s.obs[:, 0])
    np.testing.assert_array_equal(s.next_obs, s.obs + 0.5)
    np.testing.assert_array_equal(s.action, s.obs[:, 0].astype(np.int64) % 3)
    np.testing.assert_array_equal(s.terminated, (s.obs[:, 0].astype(np.int64) % 2 == 0))
    assert s.obs.dtype == np.float32 and s.action.dtype == np.int64


def test_replay_buffer_refusals() -> None:
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(4, 2).sample(1, np.random.default_rng(0))
    for bad in (0, -3):
        with pytest.raises(ValueError, match="capacity"):
            ReplayBuffer(bad, 2)


# ------------------------------------------------------------------------------------ learner
def config(**kw: object) -> DQNConfig:
    base: dict[str, object] = dict(hidden_sizes=(16,), learning_rate=1e-3, gamma=0.9,
                                   batch_size=16, buffer_capacity=64, target_update_every=3,
                                   max_grad_norm=10.0)
    base.update(kw)
    return DQNConfig(**base)  # type: ignore[arg-type]


def filled_learner(cfg: DQNConfig, seed: int = 0) -> DQNLearner:
    learner = DQNLearner(4, 3, cfg, seed)
    rng = np.random.default_rng(seed + 100)
    n = cfg.buffer_capacity
    learner.buffer.add(rng.normal(size=(n, 4)).astype(np.float32), rng.integers(0, 3, n),
                       rng.normal(size=n).astype(np.float32),
                       rng.normal(size=(n, 4)).astype(np.float32), rng.random(n) < 0.2,
                       np.zeros(n, np.int64), np.zeros(n))
    return learner


def test_target_network_copied_every_n_updates() -> None:
    learner = filled_learner(config(target_update_every=3))
    initial = learner.online.flat.copy()
    np.testing.assert_array_equal(learner.target.flat, initial)   # theta' starts as theta
    for k in (1, 2):
        learner.update()
        assert learner.updates == k
        assert not np.array_equal(learner.online.flat, initial)
        np.testing.assert_array_equal(learner.target.flat, initial,
                                      err_msg=f"target copied after {k} updates")
    learner.update()                                    # 3rd update: hard copy
    copied = learner.online.flat.copy()
    np.testing.assert_array_equal(learner.target.flat, copied)
    learner.update()
    learner.update()
    assert not np.array_equal(learner.online.flat, copied)
    np.testing.assert_array_equal(learner.target.flat, copied)   # frozen until update 6
    learner.update()
    np.testing.assert_array_equal(learner.target.flat, learner.online.flat)


def test_update_reduces_the_td_loss_on_its_batch() -> None:
    learner = filled_learner(config(target_update_every=1000, learning_rate=1e-3))
    for _ in range(3):
        peek = copy.deepcopy(learner.rng)                # the batch the update will draw
        b = learner.buffer.sample(learner.config.batch_size, peek)
        y = double_dqn_targets(learner.online, learner.target, b, learner.config.gamma)

        def loss_on_batch(b: Transitions = b, y: NDArray[np.float32] = y) -> float:
            q_taken = learner.online(b.obs)[np.arange(len(b.action)), b.action]
            return float(((q_taken - y) ** 2).mean())

        before = loss_on_batch()
        reported = learner.update()
        assert reported == pytest.approx(before, rel=1e-5)   # the squared TD error of §2.1
        assert loss_on_batch() < before                      # Q moved towards the target


def torch_reference_update(net: QNetwork, target: QNetwork, opt: torch.optim.Optimizer,
                           b: Transitions, gamma: float, max_norm: float) -> float:
    """The same Double-DQN step written with torch autograd, clip_grad_norm_ and Adam."""
    next_obs = torch.as_tensor(b.next_obs)
    with torch.no_grad():
        a_next = net(next_obs).argmax(dim=1, keepdim=True)
        y = torch.as_tensor(b.reward) + gamma * (1 - torch.as_tensor(b.terminated).float()) * \
            target(next_obs).gather(1, a_next).squeeze(1)
    q = net(torch.as_tensor(b.obs)).gather(1, torch.as_tensor(b.action)[:, None]).squeeze(1)
    loss = nn.functional.mse_loss(q, y)
    opt.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(net.parameters(), max_norm)
    opt.step()
    return float(loss.detach())


@pytest.mark.parametrize("max_norm", [10.0, 0.05])        # 0.05: the clip is active
def test_numpy_update_matches_torch_autograd_and_adam(max_norm: float) -> None:
    cfg = config(hidden_sizes=(16, 8), target_update_every=2, max_grad_norm=max_norm,
                 learning_rate=1e-2)
    learner = filled_learner(cfg, seed=3)
    net = learner.network()
    target = learner.network()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate)
    for k in range(6):
        b = learner.buffer.sample(cfg.batch_size, copy.deepcopy(learner.rng))
        expected = torch_reference_update(net, target, opt, b, cfg.gamma, max_norm)
        got = learner.update()
        if (k + 1) % cfg.target_update_every == 0:
            target.load_state_dict(net.state_dict())
        assert got == pytest.approx(expected, rel=1e-4)
        for name, value in learner.network().state_dict().items():
            np.testing.assert_allclose(value.numpy(), net.state_dict()[name].numpy(),
                                       rtol=1e-4, atol=1e-6, err_msg=f"{name} after {k + 1}")


def test_numpy_mlp_round_trips_torch_weights_and_outputs() -> None:
    torch.manual_seed(0)
    net = QNetwork(5, 3, (7, 4))
    mlp = NumpyMLP.from_network(net)
    obs = np.random.default_rng(0).normal(size=(11, 5)).astype(np.float32)
    with torch.no_grad():
        np.testing.assert_allclose(mlp(obs), net(torch.as_tensor(obs)).numpy(), rtol=1e-5,
                                   atol=1e-6)
    for name, value in mlp.to_network().state_dict().items():
        assert torch.equal(value, net.state_dict()[name])
    with pytest.raises(ValueError, match="layer sizes"):
        NumpyMLP([5])


def test_adam_and_clip_match_torch() -> None:
    rng = np.random.default_rng(1)
    p = rng.normal(size=20).astype(np.float32)
    tp = torch.nn.Parameter(torch.from_numpy(p.copy()))
    opt = torch.optim.Adam([tp], lr=0.1)
    adam = Adam(20, lr=0.1)
    for _ in range(5):
        g = rng.normal(size=20).astype(np.float32) * 3
        tp.grad = torch.from_numpy(g.copy())
        torch_norm = float(nn.utils.clip_grad_norm_([tp], 1.5))
        assert clip_grad_norm(g, 1.5) == pytest.approx(torch_norm, rel=1e-5)
        np.testing.assert_allclose(g, tp.grad.numpy(), rtol=1e-5)
        opt.step()
        adam.step(p, g)
        np.testing.assert_allclose(p, tp.detach().numpy(), rtol=1e-5, atol=1e-6)


def test_act_epsilon_greedy() -> None:
    learner = filled_learner(config())
    obs = np.random.default_rng(3).normal(size=(500, 4)).astype(np.float32)
    with torch.no_grad():
        greedy = learner.network()(torch.as_tensor(obs)).argmax(dim=1).numpy()
    np.testing.assert_array_equal(learner.act(obs, 0.0), greedy)
    np.testing.assert_array_equal(learner.greedy_policy()(obs), greedy)
    explored = learner.act(obs, 1.0)
    assert explored.dtype == np.int64
    assert set(np.unique(explored).tolist()) == {0, 1, 2}
    assert 0.1 < np.mean(explored != greedy) < 0.9
