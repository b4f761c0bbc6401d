"""Decision time of H-control (estimator + Algorithm 2), batched vs a plain Python loop, on one
CPU thread.

Two policies (64x64 MLP Q-networks, random weights unless --models names trained ones) are rolled
out from realistic mid-episode situations: scenarios with mixed behaviours advanced by a
gap-acceptance driver for 1-8 decisions, every decision perceived through ``Perception`` (the
scenario's sensor model; ``--set perception.speed_noise_std_mps=0.5`` for a noisy one) and fed
to a ``SceneEstimator``, so that the planner starts from the estimate and belief it would have.

* ``estimator update``: ``SceneEstimator.update`` on the situation's newest scene, after the
  earlier scenes of its episode (untimed): the per-track filter and the posterior over
  (behaviour, desired speed), one decision's worth.
* ``decide M=...``: the full decision, ``HierarchicalController.act`` on the newest scene:
  the estimator update, belief sampling, rollouts, argmin and the chosen policy's action, with
  the planner's sample count set to M. With N = 8 targets the support has at most 256 members,
  so from M = 256 on it is enumerated exactly and M no longer changes the work.
* ``rollouts M=...``: the rollout engine handed exactly M configurations (drawn from the
  belief with replacement), to show how the cost grows with M. The product engine merges the
  duplicates (their weights add) and shares the steps of rollouts that have not yet diverged;
  ``plain`` rolls every configuration out on its own, duplicates included, as the first
  engine did: the same estimates, for comparison.
* ``decide M=10000 N=14``: 14 targets, so the support (up to 16,384 members) exceeds M and the
  planner rolls out 10,000 distinct configurations (the full decision, as above).
* ``loop baseline``: Algorithm 2 as written: for each policy, for each sampled mu, simulate one
  environment step by step, calling the policy on one observation at a time. Same estimated
  states, same configurations as the batched rollouts it is compared with, on a subset of the
  situations (it is slow).

Prints a table, then one JSON line with p50_ms_m200, p99_ms_m200 (the full decision at
M=200, estimator included), p50/p99_ms_estimator, p99_ms_planner_m200 (the planner alone),
p99_ms_m10000 (the engine on exactly 10,000 configurations), speedup_vs_loop_m200, and the
other rows' p99.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm as _tqdm

from contingency_ros.belief import Belief, sample_configurations
from contingency_ros.controller import HierarchicalController
from contingency_ros.episodes import perception_rng
from contingency_ros.estimation import SceneEstimate, SceneEstimator
from contingency_ros.greedy_policy import GreedyQPolicy
from contingency_ros.perception import PerceivedScene, Perception
from contingency_ros.planner import ContingencyPlanner, Policy
from contingency_ros.qnetwork import QNetwork
from contingency_ros.scenario import load_scenario
from contingency_ros.scripted import GapAcceptancePolicy
from contingency_ros.simulator import SimState, Simulator


def tqdm(it, **kw):  # type: ignore[no-untyped-def]
    """Progress bars on a terminal only: the table below is what a log should keep."""
    return _tqdm(it, disable=not sys.stderr.isatty(), **kw)


@dataclass(frozen=True)
class Situation:
    """One decision to time: the perceived scenes of its episode so far (the newest last) and
    the estimate they lead to (what the planner rolls out from)."""

    scenes: tuple[PerceivedScene, ...]
    estimate: SceneEstimate

    @property
    def state(self) -> SimState:
        return self.estimate.state

    @property
    def belief(self) -> Belief:
        return self.estimate.belief


def mid_episode_situations(sim: Simulator, count: int, seed: int) -> list[Situation]:
    rng = np.random.default_rng(seed)
    driver = GapAcceptancePolicy(sim, gap_s=0.0)
    perception = Perception(sim)
    estimator = SceneEstimator(sim)
    out: list[Situation] = []
    episode = 0
    while len(out) < count:
        state = sim.sample_initial_state(rng, 1, p_aggressive=0.5)
        noise = perception_rng(seed, episode)
        estimator.reset()
        scenes = [perception.sense(state, noise, episode)]
        estimate = estimator.update(scenes[-1])
        for _ in range(int(rng.integers(1, 9))):
            action = int(driver(sim.observation(state))[0])
            res = sim.step(state, np.array([action]))
            if res.terminated[0] or res.truncated[0]:
                break
            scenes.append(perception.sense(state, noise, episode,
                                           float(sim.accelerations_mps2[action])))
            estimate = estimator.update(scenes[-1])
        else:
            out.append(Situation(tuple(scenes), estimate))
        episode += 1
    return out


def replay(estimator: SceneEstimator, situation: Situation) -> None:
    """Bring ``estimator`` to the decision before the situation's newest scene."""
    estimator.reset()
    for scene in situation.scenes[:-1]:
        estimator.update(scene)


def time_estimator(sim: Simulator, situations: Sequence[Situation]) -> list[float]:
    estimator = SceneEstimator(sim)
    times = []
    for situation in tqdm(situations, desc="estimator", leave=False):
        replay(estimator, situation)
        t0 = time.perf_counter()
        estimate = estimator.update(situation.scenes[-1])
        times.append(time.perf_counter() - t0)
        if not np.array_equal(estimate.state.target_d_m, situation.state.target_d_m):
            print("WARNING: the replayed estimate differs", file=sys.stderr)
    return times


def time_decisions(sim: Simulator, situations: Sequence[Situation], policies: Sequence[Policy],
                   samples: int, rng: np.random.Generator, desc: str,
                   ) -> tuple[list[float], list[float], list[int], list[int], list[bool]]:
    """The full decision (``HierarchicalController.act``) on each situation's newest scene:
    total and planner-only times, configurations, rollout depth, enumerated."""
    controller = HierarchicalController(sim, policies, rng, ContingencyPlanner(sim, samples),
                                        SceneEstimator(sim))
    total, planner, sizes, steps, enumerated = [], [], [], [], []
    for situation in tqdm(situations, desc=desc, leave=False):
        replay(controller.estimator, situation)
        t0 = time.perf_counter()
        step = controller.act(situation.scenes[-1])
        total.append(time.perf_counter() - t0)
        d = step.decision
        planner.append(d.compute_time_s)
        sizes.append(d.configurations)
        steps.append(d.rollout_decisions)
        enumerated.append(d.enumerated)
    return total, planner, sizes, steps, enumerated


def random_policies(sim: Simulator, seed: int) -> list[Policy]:
    torch.manual_seed(seed)
    return [GreedyQPolicy.from_network(QNetwork(sim.observation_size, sim.n_actions, (64, 64)))
            for _ in range(2)]


def loop_decision(sim: Simulator, planner: ContingencyPlanner, state: SimState,
                  mu: np.ndarray, policies: Sequence[Policy]) -> int:
    """Algorithm 2 as written: one rollout at a time, one observation per policy call."""
    rates = []
    for policy in policies:
        collisions = 0
        for i in range(mu.shape[0]):
            env = state.copy()
            env.behaviour[0] = mu[i]
            for _ in range(planner.horizon_decisions):
                action = policy(sim.observation(env))
                out = sim.step(env, action)
                if out.collided[0]:
                    collisions += 1
                if out.terminated[0] or out.truncated[0] or sim.passed_intersection(env)[0]:
                    break
        rates.append(collisions / mu.shape[0])
    return int(np.argmin(rates))


def percentiles(ts: list[float]) -> tuple[float, float, float]:
    a = np.asarray(ts) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.mean())


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--decisions", type=int, default=200,
                    help="situations timed per row (>= 200)")
    ap.add_argument("--loop-states", type=int, default=40,
                    help="situations on which the slow loop baseline runs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario", default=None,
                    help="scenario YAML (default: the packaged one); e.g. an earlier version, "
                         "to compare state distributions on the same engine")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="FIELD=VALUE",
                    help="override a scenario value, e.g. perception.speed_noise_std_mps=0.5")
    ap.add_argument("--models", default=None,
                    help="directory with trained pi_star / pi1_rbinit checkpoints to use instead "
                         "of random weights")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sim = Simulator(load_scenario(args.scenario, args.overrides))
    if args.models:
        from contingency_ros.checkpoint import load_policy
        other = args.scenario is not None or bool(args.overrides)
        policies: list[Policy] = [load_policy(f"{args.models}/{n}.safetensors", sim.scenario,
                                              allow_other_scenario=other)
                                  for n in ("pi_star", "pi1_rbinit")]
    else:
        policies = random_policies(sim, args.seed)
    situations = mid_episode_situations(sim, args.decisions, args.seed)
    rng = np.random.default_rng(args.seed)
    rows: list[tuple[str, float, float, float, str]] = []

    time_decisions(sim, situations[:5], policies, 200, rng, "warm up")   # compile / warm up
    time_estimator(sim, situations[:5])
    estimator_row = percentiles(time_estimator(sim, situations))
    tracks = np.mean([s.estimate.target_id.size for s in situations])
    rows.append(("estimator update", *estimator_row,
                 f"{tracks:.1f} tracks x 2 behaviours x "
                 f"{sim.scenario.belief.desired_speed_hypotheses} desired speeds, "
                 f"belief.update = {sim.scenario.belief.update}"))
    decide: dict[int, tuple[float, float, float]] = {}
    planner_only: dict[int, tuple[float, float, float]] = {}
    for m in (200, 1000, 10000):
        total, plan, sizes, steps, enumerated = time_decisions(
            sim, situations, policies, m, rng, f"decide M={m}")
        decide[m] = percentiles(total)
        planner_only[m] = percentiles(plan)
        rows.append((f"decide M={m}", *decide[m],
                     f"planner alone p50/p99 {planner_only[m][0]:.2f}/{planner_only[m][1]:.2f};"
                     f" mean {np.mean(sizes):.0f} configs ({np.mean(enumerated):.0%} "
                     f"enumerated), {np.mean(steps):.1f} decisions deep"))

    # The engine on exactly M configurations, drawn from the belief with replacement: shared
    # (the product path: duplicates merged, shared steps) and every rollout on its own.
    engine: dict[tuple[int, bool], tuple[float, float, float]] = {}
    for share in (True, False):
        planner = ContingencyPlanner(sim, share=share)
        for m in (200, 1000, 10000):
            times, simulated, policy_rows, distinct = [], [], [], []
            for situation in tqdm(situations, desc=f"rollouts M={m} share={share}",
                                  leave=False):
                state, belief = situation.state, situation.belief
                mu = _configs_with_replacement(belief, m, rng)
                w = np.full(m, 1.0 / m)
                t0 = time.perf_counter()
                r = planner.rollout(state, mu, w, policies)
                times.append(time.perf_counter() - t0)
                simulated.append(r.simulated_rows)
                policy_rows.append(r.policy_rows)
                distinct.append(r.configurations.shape[0])
            engine[m, share] = percentiles(times)
            rows.append((f"rollouts M={m}" + ("" if share else " plain"), *engine[m, share],
                         f"{np.mean(distinct):.0f} distinct configs; per decision "
                         f"{np.mean(simulated):.0f} rows simulated, "
                         f"{np.mean(policy_rows):.0f} policy rows"))

    # More targets than the support-free case can hold: 14 targets, so at M = 10,000 the
    # configurations are distinct draws without replacement rather than an enumeration.
    wide_sim = Simulator(sim.scenario.replace(**{"targets.count": 14}))
    wide_situations = mid_episode_situations(wide_sim, max(20, args.decisions // 4), args.seed)
    times, _, sizes, _, _ = time_decisions(wide_sim, wide_situations, policies, 10000, rng,
                                           "decide M=10000, 14 targets")
    wide_row = percentiles(times)
    rows.append(("decide M=10000 N=14", *wide_row,
                 f"{len(wide_situations)} situations, mean {np.mean(sizes):.0f} distinct "
                 "configs"))

    planner = ContingencyPlanner(sim, samples=200)
    batched, looped = [], []
    for situation in tqdm(situations[:args.loop_states], desc="loop baseline", leave=False):
        state, belief = situation.state, situation.belief
        relevant = state.target_d_m[0] >= sim.table.clear_d_m
        mu, w, _ = sample_configurations(belief, 200, rng, relevant)
        t0 = time.perf_counter()
        rates, _ = planner.collision_rates(state, mu, w, policies)
        batched.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        chosen = loop_decision(sim, planner, state, mu, policies)
        looped.append(time.perf_counter() - t0)
        if chosen != int(np.flatnonzero(rates <= rates.min() + 1e-12)[0]):
            print("WARNING: loop baseline chose differently", file=sys.stderr)
    lp50, lp99, lmean = percentiles(looped)
    _, _, bmean = percentiles(batched)
    speedup = lmean / bmean
    rows.append(("loop baseline M=200", lp50, lp99, lmean,
                 f"{len(looped)} situations; batched on same: mean {bmean:.2f} ms"))

    print(f"\nH-control decision time (estimator + planner), 2 policies, 1 thread, "
          f"{len(situations)} mid-episode situations")
    print(f"{'case':<26}{'p50 ms':>10}{'p99 ms':>10}{'mean ms':>10}  notes")
    for name, p50, p99, mean, note in rows:
        print(f"{name:<26}{p50:>10.2f}{p99:>10.2f}{mean:>10.2f}  {note}")
    print(f"speed-up of batched over loop at M=200: {speedup:.0f}x "
          f"(targets: p99 <= 3 ms at M=200, <= 50 ms at M=10000, speed-up >= 50x)")
    print(json.dumps({
        "p50_ms_m200": round(decide[200][0], 3), "p99_ms_m200": round(decide[200][1], 3),
        "p50_ms_estimator": round(estimator_row[0], 3),
        "p99_ms_estimator": round(estimator_row[1], 3),
        "p99_ms_planner_m200": round(planner_only[200][1], 3),
        "p99_ms_m10000": round(engine[10000, True][1], 3),
        "speedup_vs_loop_m200": round(speedup, 1),
        "p99_ms_decide_m1000": round(decide[1000][1], 3),
        "p99_ms_decide_m10000": round(decide[10000][1], 3),
        "p99_ms_decide_m10000_n14": round(wide_row[1], 3),
        "p99_ms_m10000_plain": round(engine[10000, False][1], 3),
    }))
    return 0


def _configs_with_replacement(belief: Belief, m: int, rng: np.random.Generator) -> np.ndarray:
    probs = belief.probabilities
    return (rng.random((m, belief.target_count)) < probs[:, 1][None, :]).astype(np.int8)


if __name__ == "__main__":
    raise SystemExit(main())
