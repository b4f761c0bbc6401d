"""contingency-train: learn pi*, pi1, pi1 with replay-buffer initialisation and a second
contingency policy with it, pi2_rbinit (Algorithm 1).

Double DQN with a target network and a replay buffer per policy; the learners alternate episodes
on the training distribution (every target aggressive), one batched decision of --envs-per-policy
environments each in turn. pi1 and pi1_rbinit start when pi*'s buffer is full and receive the
trajectory penalty R_pen = -alpha / (M + delta) on their last transition, M the distance of the
episode's ego-speed density to pi*'s; pi1_rbinit starts a share beta of its episodes from states
of pi*'s buffer. pi2_rbinit, initialised the same way, starts once pi1_rbinit has finished and
its M is the distance to the nearer of pi* and pi1_rbinit: a contingency for the states both
drive into (more than one contingency policy, each with a penalty against the others).

Model selection uses the training distribution only. Every --selection-every transitions of a
learner, its greedy policy drives --selection-episodes held-out episodes with every target
aggressive (drawn once from the training seed, a stream no training environment uses), and the
learner keeps the weights with the best mean of its own objective: pi*, the score R; a
contingency learner, R + R_pen against its references' latest buffer samples (pi*'s; for
pi2_rbinit the nearer of pi*'s and pi1_rbinit's), evaluated only once those have finished
(before, the reference moves and objectives are not comparable). Training and model
selection never see mixed traffic, the evaluation distribution. Some defaults were chosen on
mixed-traffic validation seeds 10-13, though: --contingency-steps, --penalty-bins (the cells of
phi) and the second contingency policy, as were the scenario's cooperative model and the
planner's margin k (models/README.md lists them). The selected weights ship; the final ones go
to <out>/final/; every evaluation is in
<out>/selection.csv. --selection-every 0 (and --paper-literal) keeps the final weights.

--seeds S... trains one independent run per seed into <out>/seed<S>/, each in the layout of
models/. With --jobs 2 or more, a run's contingency learners train in separate processes, each
beside its own copy of pi* (pi1 in one; pi1_rbinit, then pi2_rbinit, which refers to it, in the
other): pi*'s experience never depends on theirs, so the copies are identical bit for bit
(checked through the weights digest) and the result is that of one joint run; --jobs processes
work at a time over every run's tasks, the longest first.

Writes <out>/{pi_star,pi1,pi1_rbinit,pi2_rbinit}.{safetensors,json}, final/, selection.csv,
training_curves.csv and training_curves.png (the paper's Fig. 3).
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
import time
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from .. import paper_literal
from ..scenario import Scenario, ScenarioError, load_scenario
from ..training.algorithm1 import LEARNER_REFERENCES, TrainConfig, run_training
from ..training.curves import plot_curves
from ..training.selection import FINAL_WEIGHTS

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
        for sub in (Path("."), Path(FINAL_WEIGHTS)):
            if not (job_dirs[job] / sub / f"{name}.json").exists():
                continue
            (out / sub).mkdir(exist_ok=True)
            for ext in POLICY_FILES:
                shutil.copyfile(job_dirs[job] / sub / f"{name}{ext}", out / sub / f"{name}{ext}")
    for table in ("training_curves.csv", "selection.csv"):
        if all((d / table).exists() for d in job_dirs):
            _merge_rows(out / table, [d / table for d in job_dirs], owners)


def _merge_rows(dst_path: Path, sources: list[Path], owners: dict[str, int]) -> None:
    """The rows of each policy from the job that owns it."""
    with dst_path.open("w", newline="") as dst:
        writer = None
        for j, src_path in enumerate(sources):
            with src_path.open() as src:
                reader = csv.DictReader(src)
                if writer is None:
                    writer = csv.DictWriter(dst, fieldnames=list(reader.fieldnames or []))
                    writer.writeheader()
                for row in reader:
                    if owners.get(row["policy"]) == j:
                        writer.writerow(row)


@dataclass(frozen=True)
class _Task:
    seed: int
    config: TrainConfig
    job_dir: Path


@dataclass(frozen=True)
class _Run:
    seed: int
    out: Path
    tasks: tuple[_Task, ...]
    owners: dict[str, int]     # policy -> index of the task whose checkpoint ships


def task_groups(contingency: Sequence[str]) -> list[tuple[str, ...]]:
    """The contingency learners split into groups that can train apart, each beside its own
    pi*: a learner that refers to another contingency learner goes with it."""
    groups: list[list[str]] = []
    for c in contingency:
        home = next((g for g in groups if any(r in g for r in LEARNER_REFERENCES[c])), None)
        if home is None:
            groups.append([c])
        else:
            home.append(c)
    return [tuple(g) for g in groups]


def _plan_run(config: TrainConfig, out: Path, split: bool) -> _Run:
    """One training run: one task, or one per group of contingency learners (each beside its
    own pi*)."""
    groups = task_groups(config.contingency)
    if split and len(groups) > 1:
        configs = [dataclasses.replace(config, contingency=g) for g in groups]
        tasks = tuple(_Task(config.seed, c, out / f".job{j}") for j, c in enumerate(configs))
        owners = {"pi_star": 0} | {c: j for j, g in enumerate(groups) for c in g}
    else:
        tasks = (_Task(config.seed, config, out),)
        owners = dict.fromkeys(["pi_star", *config.contingency], 0)
    return _Run(config.seed, out, tasks, owners)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="contingency-train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/train"),
                    help="output directory (default runs/train; with --seeds, one sub-directory "
                         "seed<S> per run; the shipped models/ came from the command in "
                         "models/README.md)")
    ap.add_argument("--seeds", type=int, nargs="+", default=None, metavar="S",
                    help="train one independent run per seed, each into <out>/seed<S>/ in the "
                         "layout of models/ (instead of --seed)")
    ap.add_argument("--scenario", type=Path, default=None, help="scenario YAML (default packaged)")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="processes at a time (default: up to 2). With 2 or more, a run's "
                         "contingency learners train in separate processes (pi1_rbinit and "
                         "pi2_rbinit together), each beside its own pi*")
    ap.add_argument("--paper-literal", action="store_true",
                    help="the paper's training choices where the defaults differ: phi over the "
                         "whole episode, the contingency learners' gamma = --gamma, the final "
                         "weights kept (no checkpoint selection); docs/deviations.md")
    _add_config_arguments(ap)
    args = ap.parse_args(argv)
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)}
    values["hidden_sizes"] = tuple(values["hidden_sizes"])
    values["contingency"] = tuple(values["contingency"])
    if args.jobs < 1:
        ap.error(f"--jobs must be >= 1, got {args.jobs}")
    seeds = args.seeds if args.seeds is not None else [args.seed]
    if len(set(seeds)) != len(seeds) or min(seeds) < 0:
        ap.error(f"--seeds must be distinct non-negative integers, got {seeds}")
    try:
        base = TrainConfig(**values)
        if args.paper_literal:
            base = paper_literal.training_config(base)
        scenario = load_scenario(args.scenario)
    except (ValueError, ScenarioError) as exc:
        print(f"contingency-train: {exc}", file=sys.stderr)
        return 2
    names = ["pi_star", *base.contingency]
    split = args.jobs >= 2
    runs = [_plan_run(dataclasses.replace(base, seed=s),
                      args.out / f"seed{s}" if args.seeds is not None else args.out, split)
            for s in seeds]
    # The longest tasks first, so that the processes finish together.
    tasks = sorted((t for r in runs for t in r.tasks),
                   key=lambda t: -len(t.config.contingency))
    total = sum(t.config.total_steps + len(t.config.contingency) * t.config.contingency_steps
                for t in tasks)
    print(f"training {', '.join(names)} (pi* {base.total_steps} steps, contingency "
          f"{base.contingency_steps} each), seed(s) {' '.join(map(str, seeds))}, "
          f"{len(tasks)} task(s) on {min(args.jobs, len(tasks))} process(es) -> {args.out}")
    for r in runs:
        r.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager:
        progress_q = manager.Queue(10_000)
        with ctx.Pool(min(args.jobs, len(tasks))) as pool, \
                tqdm(total=total, unit="step", desc="all learners", smoothing=0.05) as bar:
            pending = [pool.apply_async(_job, (scenario, t.config, t.job_dir, progress_q))
                       for t in tasks]
            while not all(p.ready() for p in pending):
                try:
                    steps, scores = progress_q.get(timeout=0.5)
                except queue.Empty:
                    continue
                bar.update(steps)
                if scores and bar.n % 5000 < steps:
                    bar.set_postfix({k: f"{v:.2f}" for k, v in scores.items()})
            results = {t.job_dir: p.get() for t, p in zip(tasks, pending, strict=True)}
    wall_s = time.perf_counter() - t0
    for r in runs:
        run_results = [results[t.job_dir] for t in r.tasks]
        if len(r.tasks) > 1:
            _merge(r.out, [t.job_dir for t in r.tasks], r.owners)
            for t in r.tasks:
                shutil.rmtree(t.job_dir)
        png = plot_curves(r.out / "training_curves.csv", r.out / "training_curves.png")
        elapsed = max(x["elapsed_s"] for x in run_results)
        _record_wall_time(r.out, names, elapsed)
        print(f"seed {r.seed}: trained in {elapsed:.0f} s; wrote {', '.join(names)} "
              f"checkpoints, training_curves.csv, {png.name}, selection.csv -> {r.out}")
        for x in run_results:
            for name, score in x["scores"].items():
                print(f"  {name}: mean training score of its last 200 episodes {score:.3f}")
        _print_selection(r.out, names)
    print(f"done in {wall_s:.0f} s of wall time")
    if args.seeds is not None:
        (args.out / "runs.json").write_text(json.dumps(
            {"seeds": seeds, "wall_s": round(wall_s, 1), "jobs": args.jobs,
             "training": dataclasses.asdict(base) | {"seed": None}}, indent=2) + "\n")
    return 0


def _print_selection(out: Path, names: list[str]) -> None:
    for name in names:
        sel = json.loads((out / f"{name}.json").read_text()).get("selection")
        if sel:
            c, f = sel["chosen"], sel["final"]
            print(f"  {name}: selected the checkpoint at {c['steps']} steps (objective "
                  f"{c['objective']:.3f}, training-distribution success {c['success_rate']:.3f}; "
                  f"final weights {f['objective']:.3f}, {f['success_rate']:.3f})")


def _record_wall_time(out: Path, names: list[str], elapsed_s: float) -> None:
    """The metadata's training.wall_s: the whole command's training time, all processes."""
    for name in names:
        for meta_path in (out / f"{name}.json", out / FINAL_WEIGHTS / f"{name}.json"):
            if meta_path.exists():
                _set_wall_time(meta_path, elapsed_s)


def _set_wall_time(meta_path: Path, elapsed_s: float) -> None:
    meta = json.loads(meta_path.read_text())
    meta["training"]["wall_s"] = round(elapsed_s, 1)
    meta_path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
