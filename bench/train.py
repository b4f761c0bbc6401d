"""Training throughput: our Algorithm-1 trainer against stable-baselines3's DQN, same run.

Both learn pi* on the training distribution (every target aggressive) with the same Q-network
(64x64 ReLU MLP), minibatch size, replay capacity, learning-start and update ratio (gradient
updates per environment transition). Ours steps ``envs_per_policy`` environments in one batched
simulator call; stable-baselines3 steps our Gymnasium ``LeftTurnEnv`` (one environment, its
standard DQN loop). One CPU thread each. Reports environment steps/s and gradient updates/s,
and the wall time of the shipped training run from models/*.json.

Last line: JSON with steps_per_s, sb3_steps_per_s, ratio (target >= 3) and the recorded wall
time of training the five runs of models/runs (target <= 1200 s).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from contingency_ros.env import LeftTurnEnv
from contingency_ros.scenario import load_scenario
from contingency_ros.training.algorithm1 import ContingencyTrainer, TrainConfig

MODELS = Path(__file__).resolve().parents[1] / "models"


def bench_ours(steps: int, updates_per_step: float, learning_starts: int, seed: int,
               ) -> tuple[float, float]:
    config = TrainConfig(seed=seed, total_steps=steps, contingency=(),
                         updates_per_step=updates_per_step, learning_starts=learning_starts)
    trainer = ContingencyTrainer(load_scenario(), config)
    t0 = time.perf_counter()
    trainer.train()
    elapsed = time.perf_counter() - t0
    actor = trainer.actors[0]
    return actor.steps / elapsed, actor.learner.updates / elapsed


def bench_sb3(steps: int, updates_per_step: float, learning_starts: int, seed: int,
              ) -> tuple[float, float]:
    from stable_baselines3 import DQN

    c = TrainConfig()
    train_freq = max(1, round(1.0 / updates_per_step))
    model = DQN("MlpPolicy", LeftTurnEnv(load_scenario()), learning_rate=c.learning_rate,
                buffer_size=c.buffer_capacity, learning_starts=learning_starts,
                batch_size=c.batch_size, gamma=c.gamma, train_freq=train_freq, gradient_steps=1,
                target_update_interval=c.target_update_every * train_freq,
                exploration_fraction=c.epsilon_fraction, exploration_final_eps=c.epsilon_end,
                policy_kwargs={"net_arch": list(c.hidden_sizes)}, seed=seed, device="cpu",
                verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    elapsed = time.perf_counter() - t0
    return steps / elapsed, model._n_updates / elapsed


def shipped_training_time() -> str:
    meta = MODELS / "pi_star.json"
    if not meta.exists():
        return "no shipped models"
    t = json.loads(meta.read_text())["training"]
    wall = t.get("wall_s", t.get("elapsed_s", "?"))
    return f"{wall} s of wall time for the whole run, every policy (models/pi_star.json)"


def runs_training_time() -> float | None:
    """Wall time of the last ``contingency-train --seeds ... --out models/runs`` (all runs)."""
    meta = MODELS / "runs" / "runs.json"
    return float(json.loads(meta.read_text())["wall_s"]) if meta.exists() else None


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=20_000, help="environment steps per trainer")
    ap.add_argument("--updates-per-step", type=float, default=TrainConfig().updates_per_step)
    ap.add_argument("--learning-starts", type=int, default=2_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    ours = bench_ours(args.steps, args.updates_per_step, args.learning_starts, args.seed)
    sb3 = bench_sb3(args.steps, args.updates_per_step, args.learning_starts, args.seed)
    ratio = ours[0] / sb3[0]
    print(f"\nDQN training throughput, {args.steps} steps each, {args.updates_per_step} "
          f"updates/step, batch {TrainConfig().batch_size}, 64x64 MLP, 1 thread")
    print(f"{'trainer':<28}{'env steps/s':>14}{'updates/s':>12}")
    print(f"{'contingency_ros (batched)':<28}{ours[0]:>14.0f}{ours[1]:>12.0f}")
    print(f"{'stable-baselines3 DQN':<28}{sb3[0]:>14.0f}{sb3[1]:>12.0f}")
    print(f"ratio {ratio:.2f} (target >= 3); shipped training: {shipped_training_time()}")
    runs_s = runs_training_time()
    if runs_s is not None:
        print(f"the five training runs (models/runs/runs.json): {runs_s:.0f} s of wall time "
              "(target <= 1200 s)")
    print(json.dumps({"steps_per_s": round(ours[0], 1), "sb3_steps_per_s": round(sb3[0], 1),
                      "ratio": round(ratio, 2), "updates_per_s": round(ours[1], 1),
                      "sb3_updates_per_s": round(sb3[1], 1), "runs_training_wall_s": runs_s}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
