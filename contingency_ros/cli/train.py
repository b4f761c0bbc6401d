"""contingency-train: learn pi*, pi1 and pi1 with replay-buffer initialisation (Algorithm 1).

Double DQN with a target network and a replay buffer per policy; the learners alternate episodes
on the training distribution (every target aggressive). The contingency learners start when
pi*'s buffer is full and receive the trajectory penalty R_pen = -alpha / (M + delta) on their
last transition; pi1_rbinit starts a share beta of its episodes from states of pi*'s buffer.

With --jobs 2 (the default on a machine with two or more cores) the two contingency learners
train in two processes, each beside its own copy of pi*: pi*'s experience never depends on
theirs, so both copies are identical bit for bit (checked through the weights digest) and the
result is that of one joint run, in about half the time.

Writes <out>/{pi_star,pi1,pi1_rbinit}.{safetensors,json}, training_curves.csv and
training_curves.png (the paper's Fig. 3).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import multiprocessing as mp
import os
import queue
import shutil
import sys
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from ..scenario import Scenario, ScenarioError, load_scenario
from ..training.algorithm1 import TrainConfig, run_training
from ..training.curves import plot_curves

POLICY_FILES = (".safetensors", ".json")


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
            item = typing.get_args(tp)[0]
            ap.add_argument(flag, type=item, nargs="*", default=list(f.default),  # type: ignore[arg-type]
                            help=help_text)
        else:
            ap.add_argument(flag, type=tp, default=f.default, help=help_text)


def _job(scenario: Scenario, config: TrainConfig, out: Path, progress_q: Any) -> dict[str, Any]:
    def progress(steps: int, scores: dict[str, float]) -> None:
        try:
            progress_q.put_nowait((steps, scores))
        except queue.Full:  # pragma: no cover - the parent reads continuously
            pass
    trainer, elapsed = run_training(scenario, config, out, progress)
    return {"elapsed_s": elapsed, "scores": trainer.running_scores(200)}


def _merge(out: Path, job_dirs: list[Path], owners: dict[str, int]) -> None:
    """Checkpoints from the job that trained each policy; pi* must agree across jobs."""
    digests = {json.loads((d / "pi_star.json").read_text())["weights_sha256"] for d in job_dirs}
    if len(digests) != 1:
        raise RuntimeError(f"pi* differs between training processes ({sorted(digests)}): the "
                           "run is not deterministic; train with --jobs 1")
    for name, job in owners.items():
        for ext in POLICY_FILES:
            shutil.copyfile(job_dirs[job] / f"{name}{ext}", out / f"{name}{ext}")
    with (out / "training_curves.csv").open("w", newline="") as dst:
        writer = None
        for j, d in enumerate(job_dirs):
            with (d / "training_curves.csv").open() as src:
                reader = csv.DictReader(src)
                if writer is None:
                    writer = csv.DictWriter(dst, fieldnames=list(reader.fieldnames or []))
                    writer.writeheader()
                for row in reader:
                    if owners.get(row["policy"]) == j:
                        writer.writerow(row)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="contingency-train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/train"),
                    help="output directory (default runs/train; the shipped models/ came from "
                         "the command in models/README.md)")
    ap.add_argument("--scenario", type=Path, default=None, help="scenario YAML (default packaged)")
    ap.add_argument("--jobs", type=int, default=2 if (os.cpu_count() or 1) >= 2 else 1,
                    help="processes: 1, or 2 (one per contingency learner, each beside pi*)")
    _add_config_arguments(ap)
    args = ap.parse_args(argv)
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)}
    values["hidden_sizes"] = tuple(values["hidden_sizes"])
    values["contingency"] = tuple(values["contingency"])
    if args.jobs not in (1, 2):
        ap.error(f"--jobs must be 1 or 2, got {args.jobs}")
    try:
        config = TrainConfig(**values)
        scenario = load_scenario(args.scenario)
    except (ValueError, ScenarioError) as exc:
        print(f"contingency-train: {exc}", file=sys.stderr)
        return 2
    names = ["pi_star", *config.contingency]
    split = args.jobs == 2 and len(config.contingency) == 2
    configs = ([dataclasses.replace(config, contingency=(c,)) for c in config.contingency]
               if split else [config])
    owners = ({"pi_star": 0, config.contingency[0]: 0, config.contingency[1]: 1} if split
              else dict.fromkeys(names, 0))
    total = config.total_steps * len(configs) + len(config.contingency) * config.contingency_steps
    print(f"training {', '.join(names)} (pi* {config.total_steps} steps, contingency "
          f"{config.contingency_steps} each), seed {config.seed}, {len(configs)} process(es) "
          f"-> {args.out}")
    args.out.mkdir(parents=True, exist_ok=True)
    job_dirs = [args.out / f".job{j}" for j in range(len(configs))] if split else [args.out]
    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager:
        progress_q = manager.Queue(10_000)
        with ctx.Pool(len(configs)) as pool, \
                tqdm(total=total, unit="step", desc="all learners", smoothing=0.05) as bar:
            pending = [pool.apply_async(_job, (scenario, c, d, progress_q))
                       for c, d in zip(configs, job_dirs, strict=True)]
            while not all(p.ready() for p in pending):
                try:
                    steps, scores = progress_q.get(timeout=0.5)
                except queue.Empty:
                    continue
                bar.update(steps)
                if scores and bar.n % 5000 < steps:
                    bar.set_postfix({k: f"{v:.2f}" for k, v in scores.items()})
            results = [p.get() for p in pending]
    if split:
        _merge(args.out, job_dirs, owners)
        for d in job_dirs:
            shutil.rmtree(d)
    png = plot_curves(args.out / "training_curves.csv", args.out / "training_curves.png")
    elapsed = max(r["elapsed_s"] for r in results)
    _record_wall_time(args.out, names, elapsed)
    print(f"done in {elapsed:.0f} s; wrote {', '.join(names)} checkpoints, "
          f"{args.out / 'training_curves.csv'}, {png}")
    for r in results:
        for name, score in r["scores"].items():
            print(f"  {name}: mean training score of its last 200 episodes {score:.3f}")
    return 0


def _record_wall_time(out: Path, names: list[str], elapsed_s: float) -> None:
    """The metadata's training.wall_s: the whole command's training time, all processes."""
    for name in names:
        meta_path = out / f"{name}.json"
        meta = json.loads(meta_path.read_text())
        meta["training"]["wall_s"] = round(elapsed_s, 1)
        meta_path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
