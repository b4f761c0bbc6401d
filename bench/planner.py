"""Planner decision time (Algorithm 2), batched vs a plain Python loop, on one CPU thread.

Two policies (64x64 MLP Q-networks, random weights unless --models names trained ones) are rolled
out from realistic mid-episode states: scenarios with mixed behaviours advanced by a gap-acceptance
driver for 1-8 decisions, with the belief updated along the way.

* ``decide M=200``: the full decision of the product path (belief sampling, rollouts, argmin).
  With N = 8 targets the support has at most 256 members, so it is often enumerated exactly.
* ``rollouts M=...``: the batched rollout engine on exactly M configurations per policy (drawn
  from the belief's support with replacement when the support is smaller), to show how the
  cost grows with M.
* ``loop baseline``: Algorithm 2 as written: for each policy, for each sampled mu, simulate one
  environment step by step, calling the policy on one observation at a time. Same states, same
  configurations as ``decide``, on a subset of the states (it is slow).

Prints a table, then one JSON line with p50_ms_m200, p99_ms_m200, p99_ms_m10000,
speedup_vs_loop_m200.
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
from contingency_ros.planner import ContingencyPlanner, Policy
from contingency_ros.qnetwork import GreedyQPolicy, QNetwork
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
    ap.add_argument("--loop-states", type=int, default=20,
                    help="states on which the slow loop baseline runs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--models", default=None,
                    help="directory with trained pi_star / pi1_rbinit checkpoints to use instead "
                         "of random weights")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sim = Simulator(load_scenario())
    if args.models:
        from contingency_ros.checkpoint import load_policy
        policies: list[Policy] = [load_policy(f"{args.models}/{n}.safetensors", sim.scenario)
                                  for n in ("pi_star", "pi1_rbinit")]
    else:
        policies = random_policies(sim, args.seed)
    states = mid_episode_states(sim, args.decisions, args.seed)
    rng = np.random.default_rng(args.seed)
    rows: list[tuple[str, float, float, float, str]] = []

    planner = ContingencyPlanner(sim, samples=200)
    planner.decide(*states[0], policies, rng)   # compile / warm up
    times, sizes, steps = [], [], []
    for state, belief in tqdm(states, desc="decide M=200", leave=False):
        d = planner.decide(state, belief, policies, rng)
        times.append(d.compute_time_s)
        sizes.append(d.configurations)
        steps.append(d.rollout_decisions)
    p50_200, p99_200, mean_200 = percentiles(times)
    rows.append(("decide M=200", p50_200, p99_200, mean_200,
                 f"mean {np.mean(sizes):.0f} configs, {np.mean(steps):.1f} decisions deep"))

    engine: dict[int, tuple[float, float, float]] = {}
    for m in (200, 1000, 10000):
        times = []
        for state, belief in tqdm(states, desc=f"rollouts M={m}", leave=False):
            mu = _configs_with_replacement(belief, m, rng)
            w = np.full(m, 1.0 / m)
            t0 = time.perf_counter()
            planner.collision_rates(state, mu, w, policies)
            times.append(time.perf_counter() - t0)
        engine[m] = percentiles(times)
        rows.append((f"rollouts M={m}", *engine[m], f"{m} configs x 2 policies"))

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
    print(f"{'case':<22}{'p50 ms':>10}{'p99 ms':>10}{'mean ms':>10}  notes")
    for name, p50, p99, mean, note in rows:
        print(f"{name:<22}{p50:>10.2f}{p99:>10.2f}{mean:>10.2f}  {note}")
    print(f"speed-up of batched over loop at M=200: {speedup:.0f}x "
          f"(targets: p99 <= 3 ms at M=200, <= 50 ms at M=10000, speed-up >= 50x)")
    print(json.dumps({
        "p50_ms_m200": round(p50_200, 3), "p99_ms_m200": round(p99_200, 3),
        "p99_ms_m10000": round(engine[10000][1], 3),
        "speedup_vs_loop_m200": round(speedup, 1),
        "p99_ms_rollouts_m200": round(engine[200][1], 3),
        "p99_ms_m1000": round(engine[1000][1], 3),
    }))
    return 0


def _configs_with_replacement(belief: Belief, m: int, rng: np.random.Generator) -> np.ndarray:
    probs = belief.probabilities()
    return (rng.random((m, belief.target_count)) < probs[:, 1][None, :]).astype(np.int8)


if __name__ == "__main__":
    raise SystemExit(main())
