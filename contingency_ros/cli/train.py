"""contingency-train: learn pi*, pi1 and pi1 with replay-buffer initialisation (Algorithm 1).

Double DQN with a target network and a replay buffer per policy; the three learners alternate
episodes on the training distribution (every target aggressive). The contingency learners start
when pi*'s buffer is full and receive the trajectory penalty R_pen = -alpha / (M + delta) on
their last transition; pi1_rbinit starts a share beta of its episodes from states of pi*'s
buffer. Writes <out>/{pi_star,pi1,pi1_rbinit}.{safetensors,json}, training_curves.csv and
training_curves.png (the paper's Fig. 3).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import typing
from collections.abc import Sequence
from pathlib import Path

from tqdm import tqdm

from ..scenario import ScenarioError, load_scenario
from ..training.algorithm1 import TrainConfig, run_training
from ..training.curves import plot_curves


def _add_config_arguments(ap: argparse.ArgumentParser) -> None:
    hints = typing.get_type_hints(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        tp = hints[f.name]
        help_text = f"{f.metadata['help']} (default: {f.default})"
        if tp is bool:
            ap.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default,
                            help=help_text)
        elif typing.get_origin(tp) is tuple:
            ap.add_argument(flag, type=int, nargs="+", default=list(f.default),  # type: ignore[arg-type]
                            help=help_text)
        else:
            ap.add_argument(flag, type=tp, default=f.default, help=help_text)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="contingency-train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/train"),
                    help="output directory (default runs/train; the shipped models/ came from "
                         "the command in models/README.md)")
    ap.add_argument("--scenario", type=Path, default=None, help="scenario YAML (default packaged)")
    _add_config_arguments(ap)
    args = ap.parse_args(argv)
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)}
    values["hidden_sizes"] = tuple(values["hidden_sizes"])
    try:
        config = TrainConfig(**values)
        scenario = load_scenario(args.scenario)
    except (ValueError, ScenarioError) as exc:
        print(f"contingency-train: {exc}", file=sys.stderr)
        return 2
    total = config.total_steps + (2 * config.contingency_steps if config.contingency else 0)
    print(f"training pi* ({config.total_steps} steps)"
          + (f", pi1 and pi1_rbinit ({config.contingency_steps} steps each)"
             if config.contingency else "") + f", seed {config.seed} -> {args.out}")
    with tqdm(total=total, unit="step", desc="all policies", smoothing=0.05) as bar:
        def progress(steps: int, scores: dict[str, float]) -> None:
            bar.update(steps)
            if scores and bar.n % 2000 < steps:
                bar.set_postfix({k: f"{v:.2f}" for k, v in scores.items()})
        trainer, elapsed = run_training(scenario, config, args.out, progress)
    png = plot_curves(args.out / "training_curves.csv", args.out / "training_curves.png")
    print(f"done in {elapsed:.0f} s; wrote checkpoints, {args.out / 'training_curves.csv'}, {png}")
    for name, score in trainer.running_scores(200).items():
        print(f"  {name}: mean training score of the last 200 episodes {score:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
