"""Planner decision time (Algorithm 2), batched vs a plain Python loop, on one CPU thread.

Two policies (64x64 MLP Q-networks, random weights unless --models names trained ones) are rolled
out from realistic mid-episode states: scenarios with mixed behaviours advanced by a gap-acceptance
driver for 1-8 decisions, with the belief updated along the way.

* ``decide M=...``: the full decision of the product path (belief sampling, rollouts, argmin)
  with the planner's sample count set to M. With N = 8 targets the support has at most 256
  members, so from M = 256 on it is enumerated exactly and M no longer changes the work.
* ``rollouts M=...``: the rollout engine handed exactly M configurations (drawn from the
  belief with replacement), to show how the cost grows with M. The product engine merges the
  duplicates (their weights add) and shares the steps of rollouts that have not yet diverged;
  ``plain`` rolls every configuration out on its own, duplicates included, as the first
  engine did: the same estimates, for comparison.
* ``decide M=10000 N=14``: 14 targets, so the support (up to 16,384 members) exceeds M and the
  planner rolls out 10,000 distinct configurations.
* ``loop baseline``: Algorithm 2 as written: for each policy, for each sampled mu, simulate one
  environment step by step, calling the policy on one observation at a time. Same states, same
  configurations as ``decide``, on a subset of the states (it is slow).

Prints a table, then one JSON line with p50_ms_m200, p99_ms_m200 (decide M=200), p99_ms_m10000
(the engine on exactly 10,000 configurations), speedup_vs_loop_m200, and the other rows' p99.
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

import numpy as np
import torch
from tqdm import tqdm as _tqdm

from contingency_ros.belief import Belief, sample_configurations, update_belief
from contingency_ros.greedy_policy import GreedyQPolicy
from contingency_ros.planner import ContingencyPlanner, Policy
from contingency_ros.qnetwork import QNetwork
from contingency_ros.scenario import load_scenario
from contingency_ros.scripted import GapAcceptancePolicy
from contingency_ros.simulator import SimState, Simulator


def tqdm(it, **kw):  # type: ignore[no-untyped-def]
    """Progress bars on a terminal only: the table below is what a log should keep."""
    return _tqdm(it, disable=not sys.stderr.isatty(), **kw)


def mid_episode_states(sim: Simulator, count: int, seed: int) -> list[tuple[SimState, Belief]]:
    rng = np.random.default_rng(seed)
    driver = GapAcceptancePolicy(sim, gap_s=0.0)
    out: list[tuple[SimState, Belief]] = []
    while len(out) < count:
        state = sim.sample_initial_state(rng, 1, p_aggressive=0.5)
        belief = Belief.uniform(state.target_count)
        for _ in range(int(rng.integers(1, 9))):
            previous = state.copy()
            action = int(driver(sim.observation(state))[0])
            res = sim.step(state, np.array([action]))
            if res.terminated[0] or res.truncated[0]:
                break
            belief = update_belief(sim, belief, previous, action, state).belief
        else:
            out.append((state, belief))
    return out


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
    ap.add_argument("--decisions", type=int, default=200, help="states timed per M (>= 200)")
    ap.add_argument("--loop-states", type=int, default=40,
                    help="states on which the slow loop baseline runs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario", default=None,
                    help="scenario YAML (default: the packaged one); e.g. an earlier version, "
                         "to compare state distributions on the same engine")
    ap.add_argument("--models", default=None,
                    help="directory with trained pi_star / pi1_rbinit checkpoints to use instead "
                         "of random weights")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sim = Simulator(load_scenario(args.scenario))
    if args.models:
        from contingency_ros.checkpoint import load_policy
        policies: list[Policy] = [load_policy(f"{args.models}/{n}.safetensors", sim.scenario,
                                              allow_other_scenario=args.scenario is not None)
                                  for n in ("pi_star", "pi1_rbinit")]
    else:
        policies = random_policies(sim, args.seed)
    states = mid_episode_states(sim, args.decisions, args.seed)
    rng = np.random.default_rng(args.seed)
    rows: list[tuple[str, float, float, float, str]] = []

    planner = ContingencyPlanner(sim, samples=200)
    planner.decide(*states[0], policies, rng)   # compile / warm up
    decide: dict[int, tuple[float, float, float]] = {}
    for m in (200, 1000, 10000):
        planner = ContingencyPlanner(sim, samples=m)
        times, sizes, steps, enumerated = [], [], [], []
        for state, belief in tqdm(states, desc=f"decide M={m}", leave=False):
            d = planner.decide(state, belief, policies, rng)
            times.append(d.compute_time_s)
            sizes.append(d.configurations)
            steps.append(d.rollout_decisions)
            enumerated.append(d.enumerated)
        decide[m] = percentiles(times)
        rows.append((f"decide M={m}", *decide[m],
                     f"mean {np.mean(sizes):.0f} configs ({np.mean(enumerated):.0%} enumerated),"
                     f" {np.mean(steps):.1f} decisions deep"))

    # The engine on exactly M configurations, drawn from the belief with replacement: shared
    # (the product path: duplicates merged, shared steps) and every rollout on its own.
    engine: dict[tuple[int, bool], tuple[float, float, float]] = {}
    for share in (True, False):
        planner = ContingencyPlanner(sim, share=share)
        for m in (200, 1000, 10000):
            times, simulated, policy_rows, distinct = [], [], [], []
            for state, belief in tqdm(states, desc=f"rollouts M={m} share={share}",
                                      leave=False):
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
    wide_states = mid_episode_states(wide_sim, max(20, args.decisions // 4), args.seed)
    wide = ContingencyPlanner(wide_sim, samples=10000)
    times, sizes = [], []
    for state, belief in tqdm(wide_states, desc="decide M=10000, 14 targets", leave=False):
        d = wide.decide(state, belief, policies, rng)
        times.append(d.compute_time_s)
        sizes.append(d.configurations)
    wide_row = percentiles(times)
    rows.append(("decide M=10000 N=14", *wide_row,
                 f"{len(wide_states)} states, mean {np.mean(sizes):.0f} distinct configs"))

    planner = ContingencyPlanner(sim, samples=200)
    batched, looped = [], []
    for state, belief in tqdm(states[:args.loop_states], desc="loop baseline", leave=False):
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
                 f"{len(looped)} states; batched on same: mean {bmean:.2f} ms"))

    print(f"\nplanner decision time, 2 policies, 1 thread, {len(states)} mid-episode states")
    print(f"{'case':<26}{'p50 ms':>10}{'p99 ms':>10}{'mean ms':>10}  notes")
    for name, p50, p99, mean, note in rows:
        print(f"{name:<26}{p50:>10.2f}{p99:>10.2f}{mean:>10.2f}  {note}")
    print(f"speed-up of batched over loop at M=200: {speedup:.0f}x "
          f"(targets: p99 <= 3 ms at M=200, <= 50 ms at M=10000, speed-up >= 50x)")
    print(json.dumps({
        "p50_ms_m200": round(decide[200][0], 3), "p99_ms_m200": round(decide[200][1], 3),
        "p99_ms_m10000": round(engine[10000, True][1], 3),
        "speedup_vs_loop_m200": round(speedup, 1),
        "p99_ms_decide_m1000": round(decide[1000][1], 3),
        "p99_ms_decide_m10000": round(decide[10000][1], 3),
        "p99_ms_decide_m10000_n14": round(wide_row[1], 3),
        "p99_ms_m10000_plain": round(engine[10000, False][1], 3),
    }))
    return 0


def _configs_with_replacement(belief: Belief, m: int, rng: np.random.Generator) -> np.ndarray:
    probs = belief.probabilities()
    return (rng.random((m, belief.target_count)) < probs[:, 1][None, :]).astype(np.int8)


if __name__ == "__main__":
    raise SystemExit(main())
