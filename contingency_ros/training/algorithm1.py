"""Algorithm 1: training pi* and the contingency policies concurrently.

Double-DQN learners share one loop: pi* (the optimal policy, the reference), pi1 (the
contingency policy with the trajectory penalty), pi1_rbinit (the same with replay-buffer
initialisation, beta = 0.5) and pi2_rbinit, a second contingency policy with replay-buffer
initialisation penalised against the nearest of pi* and pi1_rbinit (the paper's penalty with
more than one reference), which starts once pi1_rbinit has finished. Each runs
``envs_per_policy`` environments of the training distribution (every target aggressive) in one
batched simulator; the learners take turns, one batched decision each, so their episodes
alternate as in Algorithm 1. The contingency learners start once pi*'s replay buffer is full. At
the end of each contingency episode its last transition receives R_pen = -alpha / (M + delta), M
the L1 distance between the ego-speed density of the episode and that of the last 100 samples of
pi*'s buffer (for pi2_rbinit, the smallest such distance to pi*'s and pi1_rbinit's buffers)."""

from __future__ import annotations

import csv
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..checkpoint import save_policy
from ..observation import ObservationCodec
from ..scenario import Scenario
from ..simulator import SimState, Simulator
from . import rbinit
from .dqn import DQNConfig, DQNLearner
from .mlp import NumpyMLP
from .penalty import TrajectoryPenalty
from .selection import (
    FINAL_WEIGHTS,
    SELECTION_RULE,
    CheckpointSelector,
    Evaluation,
    count_speeds,
)


def _h(text: str) -> Any:
    return {"help": text}


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of ``contingency-train``; each field's help is its --help text."""

    seed: int = field(default=0, metadata=_h("seed of every RNG (simulator, exploration, torch)"))
    total_steps: int = field(default=150_000, metadata=_h(
        "environment transitions of pi*; afterwards its buffer, the contingency reference, "
        "stays as it is"))
    contingency_steps: int = field(default=400_000, metadata=_h(
        "environment transitions of each contingency policy (they start when pi*'s buffer "
        "is full)"))
    envs_per_policy: int = field(default=16, metadata=_h(
        "environments each learner steps in one batch"))
    updates_per_step: float = field(default=0.5, metadata=_h(
        "gradient updates per environment transition (update ratio)"))
    learning_starts: int = field(default=2_000, metadata=_h(
        "transitions in a learner's buffer before its first update"))
    buffer_capacity: int = field(default=20_000, metadata=_h(
        "replay buffer size per policy; pi1 starts when pi*'s is full"))
    batch_size: int = field(default=64, metadata=_h("minibatch size"))
    learning_rate: float = field(default=1e-3, metadata=_h("Adam learning rate"))
    gamma: float = field(default=0.95, metadata=_h("discount factor of pi*"))
    contingency_gamma: float = field(default=0.99, metadata=_h(
        "discount factor of the contingency policies: R_pen arrives only at an episode's end, "
        "so a short horizon lets them escape it by never finishing (docs/deviations.md)"))
    target_update_every: int = field(default=250, metadata=_h(
        "gradient updates between target-network copies"))
    max_grad_norm: float = field(default=10.0, metadata=_h("gradient norm clip"))
    hidden_sizes: tuple[int, ...] = field(default=(64, 64), metadata=_h(
        "hidden layer widths of the Q-networks"))
    epsilon_start: float = field(default=1.0, metadata=_h("initial exploration rate"))
    epsilon_end: float = field(default=0.02, metadata=_h("final exploration rate"))
    epsilon_fraction: float = field(default=0.2, metadata=_h(
        "fraction of a learner's steps over which epsilon decays linearly"))
    alpha: float = field(default=3.0, metadata=_h("trajectory penalty weight alpha (eq. 4)"))
    delta: float = field(default=0.1, metadata=_h("trajectory penalty offset delta (eq. 4)"))
    penalty_bins: int = field(default=10, metadata=_h(
        "histogram cells of the ego-speed density over [0, v_max] (10: cells of 0.9 m/s; "
        "3 makes being different mean another speed regime: slow, moderate, fast)"))
    penalty_phase: str = field(default="approach", metadata=_h(
        "which ego speeds phi counts: 'approach' (only while the ego has not passed the "
        "intersection, for pi1 and for pi*'s reference samples alike: the part of the drive a "
        "contingency is for) or 'episode' (all of them)"))
    reference_samples: int = field(default=100, metadata=_h(
        "latest pi* buffer samples standing for E[tau_pi*]"))
    beta: float = field(default=0.5, metadata=_h(
        "share of pi1_rbinit episodes started from pi*'s buffer (appendix A.2)"))
    contingency: tuple[str, ...] = field(default=("pi1", "pi1_rbinit", "pi2_rbinit"), metadata=_h(
        "contingency policies trained beside pi*: any of pi1 (no buffer init.), pi1_rbinit and "
        "pi2_rbinit (a second one with buffer init., penalised against the nearest of pi* and "
        "pi1_rbinit, trained once pi1_rbinit has finished; needs pi1_rbinit); none for pi* "
        "alone"))
    selection_every: int = field(default=10_000, metadata=_h(
        "checkpoint selection: every this many transitions of a learner, its greedy policy "
        "drives the held-out training-distribution episodes and the learner keeps its best "
        "weights by its own objective (pi*: R; contingency: R + R_pen, once pi* has finished); "
        "0 keeps the final weights"))
    selection_episodes: int = field(default=200, metadata=_h(
        "held-out all-aggressive episodes of checkpoint selection"))

    def __post_init__(self) -> None:
        if not isinstance(self.contingency, tuple) or not all(
                isinstance(c, str) for c in self.contingency):
            raise ValueError(f"training option contingency = {self.contingency!r} must be a "
                             f"tuple of names from {CONTINGENCY_LEARNERS}")
        checks = [
            ("seed", self.seed >= 0),
            ("total_steps", self.total_steps >= 1), ("envs_per_policy", self.envs_per_policy >= 1),
            ("contingency_steps", self.contingency_steps >= 1),
            ("updates_per_step", self.updates_per_step > 0),
            ("learning_starts", self.learning_starts >= self.batch_size),
            ("buffer_capacity", self.buffer_capacity >= self.learning_starts),
            ("batch_size", self.batch_size >= 1), ("learning_rate", self.learning_rate > 0),
            ("gamma", 0 < self.gamma <= 1), ("contingency_gamma", 0 < self.contingency_gamma <= 1),
            ("target_update_every", self.target_update_every >= 1),
            ("max_grad_norm", self.max_grad_norm > 0),
            ("epsilon_start", 0 <= self.epsilon_start <= 1),
            ("epsilon_end", 0 <= self.epsilon_end <= self.epsilon_start),
            ("epsilon_fraction", 0 < self.epsilon_fraction <= 1),
            ("alpha", self.alpha >= 0), ("delta", self.delta > 0),
            ("penalty_bins", self.penalty_bins >= 1),
            ("penalty_phase", self.penalty_phase in PENALTY_PHASES),
            ("beta", 0 <= self.beta <= 1), ("reference_samples", self.reference_samples >= 1),
            ("selection_every", self.selection_every >= 0),
            ("selection_episodes", self.selection_episodes >= 1),
            ("hidden_sizes", len(self.hidden_sizes) >= 1 and min(self.hidden_sizes) >= 1),
            ("contingency", set(self.contingency) <= set(CONTINGENCY_LEARNERS)
             and len(set(self.contingency)) == len(self.contingency)
             and all(r == "pi_star" or r in self.contingency
                     for c in self.contingency for r in LEARNER_REFERENCES.get(c, ()))),
        ]
        for name, ok in checks:
            if not ok:
                raise ValueError(f"training option {name} = {getattr(self, name)!r} is invalid "
                                 "(see --help for the allowed range)")

    def dqn(self, contingency: bool = False) -> DQNConfig:
        gamma = self.contingency_gamma if contingency else self.gamma
        return DQNConfig(self.hidden_sizes, self.learning_rate, gamma, self.batch_size,
                         self.buffer_capacity, self.target_update_every, self.max_grad_norm)


@dataclass(frozen=True)
class LearnerSpec:
    name: str
    role: str
    beta: float
    seed_index: int      # which child of the run's SeedSequence seeds it
    references: tuple[str, ...] = ()   # learners whose trajectories R_pen pushes away from

    @property
    def penalised(self) -> bool:
        return bool(self.references)

    @property
    def after(self) -> str | None:
        """The contingency learner it refers to, once finished, starts it (None: pi*'s buffer
        being full does)."""
        return next((r for r in self.references if r != "pi_star"), None)


RECENT_EPISODES = 200     # training episodes per learner the running score and success cover
CONTINGENCY_LEARNERS = ("pi1", "pi1_rbinit", "pi2_rbinit")
LEARNER_REFERENCES = {"pi1": ("pi_star",), "pi1_rbinit": ("pi_star",),
                      "pi2_rbinit": ("pi_star", "pi1_rbinit")}
PENALTY_PHASES = ("episode", "approach")


@dataclass
class EpisodeLog:
    policy: str
    policy_steps: int
    score: float          # sum of the environment's rewards R (credited reward included)
    penalty: float        # R_pen given (0 for pi*)
    metric: float         # M against pi*'s latest samples
    success: bool
    collided: bool
    decisions: int
    from_buffer: bool


class _Actor:
    """A learner's batch of environments, with per-episode speed histograms for M."""

    def __init__(self, spec: LearnerSpec, learner: DQNLearner, sim: Simulator,
                 envs: int, rng: np.random.Generator, penalty: TrajectoryPenalty,
                 approach_only: bool) -> None:
        self.spec, self.learner, self.sim, self.rng, self.penalty = spec, learner, sim, rng, penalty
        self.approach_only = approach_only
        self.state = sim.sample_initial_state(rng, envs, p_aggressive=1.0)
        self.obs = sim.observation(self.state)
        self.speed_counts = np.zeros((envs, penalty.bins))
        self.from_buffer = np.zeros(envs, dtype=bool)
        self._count_speeds(np.arange(envs))
        self.steps = 0

    def _count_speeds(self, idx: np.ndarray) -> None:
        count_speeds(self.sim, self.state, idx, self.speed_counts, self.penalty,
                     self.approach_only)

    def reset(self, i: int, reference: DQNLearner) -> None:
        start: SimState | None = None
        if self.spec.beta > 0 and self.rng.random() < self.spec.beta:
            start = rbinit.sample_initial_state(self.sim, reference.buffer, self.rng)
        self.from_buffer[i] = start is not None
        if start is None:
            start = self.sim.sample_initial_state(self.rng, 1, p_aggressive=1.0)
        self.state.assign(np.array([i]), start)
        self.obs[i] = self.sim.observation(start)[0]
        self.speed_counts[i] = 0.0
        self._count_speeds(np.array([i]))


class ContingencyTrainer:
    """Runs Algorithm 1 and writes checkpoints and curves."""

    def __init__(self, scenario: Scenario, config: TrainConfig) -> None:
        self.scenario = scenario
        self.config = config
        self.sim = Simulator(scenario)
        self.penalty = TrajectoryPenalty(config.alpha, config.delta, scenario.ego.max_speed_mps,
                                         config.penalty_bins)
        beta = {"pi1": 0.0, "pi1_rbinit": config.beta, "pi2_rbinit": config.beta}
        seed_index = {"pi1": 1, "pi1_rbinit": 2, "pi2_rbinit": 4}
        specs = [LearnerSpec("pi_star", "optimal", 0.0, 0)]
        specs += [LearnerSpec(name, "contingency", beta[name], seed_index[name],
                              LEARNER_REFERENCES[name]) for name in config.contingency]
        self.index = {spec.name: k for k, spec in enumerate(specs)}
        torch.manual_seed(config.seed)
        # Each learner's generators depend on the seed and its own index only: pi* is the
        # same whichever contingency learners share the run (its experience never depends on
        # theirs), which lets them train in separate processes; and a learner is the same
        # whether or not later ones (pi2_rbinit) train after it.
        children = np.random.SeedSequence(config.seed).spawn(5)   # [3]: selection episodes
        self.actors = []
        for spec in specs:
            ss = children[spec.seed_index]
            learner = DQNLearner(self.sim.observation_size, self.sim.n_actions,
                                 config.dqn(contingency=spec.penalised),
                                 int(ss.generate_state(1)[0]))
            self.actors.append(_Actor(spec, learner, self.sim, config.envs_per_policy,
                                      np.random.default_rng(ss), self.penalty,
                                      config.penalty_phase == "approach"))
        self.episodes: list[EpisodeLog] = []
        # Each learner's latest episodes, so the progress report costs the same all along.
        self._recent: dict[str, deque[EpisodeLog]] = {
            spec.name: deque(maxlen=RECENT_EPISODES) for spec in specs}
        self._reference_cache: dict[int, tuple[int, np.ndarray]] = {}   # k: (added, density)
        self.selector = (CheckpointSelector(self.sim, self.penalty, config.selection_episodes,
                                            np.random.default_rng(children[3]),
                                            config.penalty_phase == "approach")
                         if config.selection_every > 0 else None)
        self._next_selection = [config.selection_every] * len(self.actors)
        self._last_selection = [-1] * len(self.actors)

    @property
    def reference(self) -> DQNLearner:
        return self.actors[0].learner

    def _reference_density(self, k: int) -> np.ndarray:
        """Ego-speed density of learner ``k``'s latest buffer samples (of the approach, if phi
        counts only it), recomputed only when its buffer has grown."""
        buf = self.actors[k].learner.buffer
        cached = self._reference_cache.get(k)
        if cached is not None and cached[0] == buf.added:
            return cached[1]
        n = self.config.reference_samples
        codec = ObservationCodec.from_simulator(self.sim)
        if self.config.penalty_phase == "approach":
            idx = buf.latest(len(buf))
            approach = idx[codec.ego_before(buf.obs[idx], self.sim.table.zone_exit_s_m)][:n]
            idx = approach if approach.size else idx[:n]
        else:
            idx = buf.latest(n)
        density = self.penalty.density(codec.ego_speed_mps(buf.obs[idx]))
        self._reference_cache[k] = (buf.added, density)
        return density

    def reference_densities(self, spec: LearnerSpec) -> list[np.ndarray]:
        """The speed densities R_pen of ``spec`` measures M against (pi*'s for pi* itself,
        which is logged, never rewarded)."""
        refs = spec.references or ("pi_star",)
        return [self._reference_density(self.index[r]) for r in refs]

    def _epsilon(self, steps: int, total: int) -> float:
        c = self.config
        frac = min(1.0, steps / max(1.0, c.epsilon_fraction * total))
        return c.epsilon_start + frac * (c.epsilon_end - c.epsilon_start)

    def _step_actor(self, actor: _Actor, total: int) -> None:
        c, sim = self.config, self.sim
        learner = actor.learner
        eps = self._epsilon(actor.steps, total)
        actions = learner.act(actor.obs, eps)
        score_before = actor.state.score.copy()
        decision_before = actor.state.decision_index.copy()
        out = sim.step(actor.state, actions)
        next_obs = sim.observation(actor.state)
        actor._count_speeds(np.arange(actor.state.batch_size))
        reward = out.reward.astype(np.float32)
        ended = np.flatnonzero(out.terminated | out.truncated)
        penalties = np.zeros(len(ended))
        metrics = np.zeros(len(ended))
        if ended.size and len(self.reference.buffer) > 0:
            ref_densities = self.reference_densities(actor.spec)
            for j, i in enumerate(ended):
                density = self.penalty.density_of_counts(actor.speed_counts[i])
                metrics[j] = min(self.penalty.metric_of_densities(density, ref)
                                 for ref in ref_densities)
                if actor.spec.penalised:
                    penalties[j] = self.penalty.reward(metrics[j])
            reward[ended] += penalties.astype(np.float32)
        learner.buffer.add(actor.obs, actions, reward, next_obs, out.terminated,
                           decision_before, score_before)
        actor.steps += actor.state.batch_size
        for j, i in enumerate(ended):
            log = EpisodeLog(
                actor.spec.name, actor.steps, float(actor.state.score[i]), float(penalties[j]),
                float(metrics[j]), bool(out.success[i]), bool(out.collided[i]),
                int(actor.state.decision_index[i]), bool(actor.from_buffer[i]))
            self.episodes.append(log)
            self._recent[actor.spec.name].append(log)
            actor.reset(int(i), self.reference)
        actor.obs = next_obs
        for i in ended:
            actor.obs[i] = sim.observation(actor.state.take(np.array([i])))[0]
        if len(learner.buffer) >= c.learning_starts:
            n_updates = actor.state.batch_size * c.updates_per_step
            whole = int(n_updates) + (1 if learner.rng.random() < n_updates % 1 else 0)
            for _ in range(whole):
                learner.update()

    def budget(self, k: int) -> int:
        """Environment transitions learner ``k`` takes (0 is pi*)."""
        return self.config.total_steps if k == 0 else self.config.contingency_steps

    def train(self, progress: Callable[[int, dict[str, float]], None] | None = None) -> None:
        """Alternate one batched decision per learner until every learner has its steps.

        ``progress`` receives the transitions taken by all learners in the round."""
        started = [True] + [False] * (len(self.actors) - 1)
        while True:
            taken = 0
            for k, actor in enumerate(self.actors):
                if actor.steps >= self.budget(k):
                    continue
                if not started[k]:
                    if not self._may_start(actor.spec):
                        continue
                    started[k] = True
                before = actor.steps
                self._step_actor(actor, self.budget(k))
                taken += actor.steps - before
            if taken == 0:
                break
            self._select()
            if progress is not None:
                progress(taken, self.running_scores())
        self._select(final=True)

    def _may_start(self, spec: LearnerSpec) -> bool:
        if spec.after is not None:
            k = self.index[spec.after]
            return self.actors[k].steps >= self.budget(k)
        return self.reference.buffer.full

    def _references_final(self, spec: LearnerSpec) -> bool:
        """Whether every learner R_pen of ``spec`` refers to has taken all its transitions."""
        return all(self.actors[self.index[r]].steps >= self.budget(self.index[r])
                   for r in spec.references)

    def _select(self, final: bool = False) -> None:
        """Evaluate each learner that is due on the held-out episodes (``selection.py``)."""
        if self.selector is None:
            return
        every = self.config.selection_every
        for k, actor in enumerate(self.actors):
            due = actor.steps >= self._next_selection[k] or final
            if not due or actor.steps == self._last_selection[k] or actor.learner.updates == 0:
                continue
            if not self._references_final(actor.spec):
                continue       # R_pen's reference still moves: objectives not comparable yet
            refs = self.reference_densities(actor.spec) if actor.spec.penalised else None
            learner = actor.learner
            self.selector.evaluate(actor.spec.name, actor.steps, learner.online,
                                   learner.online.flat, refs)
            self._last_selection[k] = actor.steps
            self._next_selection[k] = (actor.steps // every + 1) * every

    def chosen_network(self, k: int) -> tuple[Any, Evaluation | None]:
        """Learner ``k``'s weights to ship (its selected checkpoint, or its final weights)."""
        learner = self.actors[k].learner
        chosen = (self.selector.chosen(self.actors[k].spec.name)
                  if self.selector is not None else None)
        if chosen is None:
            return learner.network(), None
        mlp = NumpyMLP(learner.online.sizes)
        mlp.flat[...] = chosen[1]
        return mlp.to_network(), chosen[0]

    def total_budget(self) -> int:
        return sum(self.budget(k) for k in range(len(self.actors)))

    def running_scores(self, window: int = 50) -> dict[str, float]:
        """Each learner's mean score over its latest ``window`` (at most RECENT_EPISODES)
        training episodes."""
        if not 1 <= window <= RECENT_EPISODES:
            raise ValueError(f"running score window {window} is not in 1..{RECENT_EPISODES}")
        out = {}
        for actor in self.actors:
            recent = [e.score for e in self._recent[actor.spec.name]][-window:]
            if recent:
                out[actor.spec.name] = float(np.mean(recent))
        return out

    def save(self, out_dir: Path, elapsed_s: float) -> list[Path]:
        out_dir.mkdir(parents=True, exist_ok=True)
        paths = []
        training = {**asdict(self.config), "algorithm": "double_dqn, Algorithm 1",
                    "elapsed_s": round(elapsed_s, 1)}
        for k, actor in enumerate(self.actors):
            recent = list(self._recent[actor.spec.name])
            network, chosen = self.chosen_network(k)
            extra: dict[str, Any] = {
                "final_training_success_rate": float(np.mean([e.success for e in recent]))
                if recent else None,
                "environment_steps": actor.steps,
                "gradient_updates": actor.learner.updates}
            if chosen is not None and self.selector is not None:
                own = [e for e in self.selector.history if e.policy == actor.spec.name]
                extra["selection"] = {
                    "rule": SELECTION_RULE, "every_steps": self.config.selection_every,
                    "episodes": self.config.selection_episodes, "evaluations": len(own),
                    "chosen": asdict(chosen), "final": asdict(own[-1])}
            paths.append(save_policy(out_dir / f"{actor.spec.name}.safetensors",
                                     network, name=actor.spec.name,
                                     role=actor.spec.role, scenario=self.scenario,
                                     training=training, seed=self.config.seed, extra=extra))
            if chosen is not None:      # the final weights too, to measure what selection does
                (out_dir / FINAL_WEIGHTS).mkdir(exist_ok=True)
                paths.append(save_policy(
                    out_dir / FINAL_WEIGHTS / f"{actor.spec.name}.safetensors",
                    actor.learner.network(), name=actor.spec.name, role=actor.spec.role,
                    scenario=self.scenario, training=training, seed=self.config.seed,
                    extra={**extra, "selection": None}))
        self.write_curves(out_dir / "training_curves.csv")
        if self.selector is not None:
            self.write_selection(out_dir / "selection.csv")
        return paths

    def write_selection(self, path: Path) -> None:
        """Every checkpoint evaluation: policy, steps, objective, success, score, M."""
        assert self.selector is not None
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            names = [fl.name for fl in fields(Evaluation)]
            w.writerow(names)
            for e in self.selector.history:
                w.writerow([getattr(e, n) for n in names])

    def write_curves(self, path: Path) -> None:
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            names = [fl.name for fl in fields(EpisodeLog)]
            w.writerow(names)
            for e in self.episodes:
                w.writerow([getattr(e, n) for n in names])


def run_training(scenario: Scenario, config: TrainConfig, out_dir: Path,
                 progress: Callable[[int, dict[str, float]], None] | None = None,
                 ) -> tuple[ContingencyTrainer, float]:
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    trainer = ContingencyTrainer(scenario, config)
    trainer.train(progress)
    elapsed = time.perf_counter() - t0
    trainer.save(out_dir, elapsed)
    return trainer, elapsed
