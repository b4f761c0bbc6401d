"""Table 1 over several independent training runs: mean ± 95 % confidence interval.

A runs directory holds one sub-directory ``seed<S>`` per training run (``contingency-train
--seeds ... --out DIR``), each in the layout of ``models/``. Every run is evaluated on the same
episodes (``evaluation.evaluate``); the aggregate of a figure is its mean over runs with the
Student-t 95 % interval of that mean (runs are the independent samples; with n runs the
half-width is t(0.975, n - 1) · s / √n).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from .episodes import Summary, run_policy, sample_initial_configurations
from .evaluation import (
    CONTROLLERS,
    LABELS,
    PAPER_TABLE1,
    EvalSpec,
    check_spec,
    evaluate_run,
    load_policies,
    needed_policies,
    summarise,
    world_fields,
)
from .simulator import Simulator
from .training.selection import FINAL_WEIGHTS

RUN_DIR = re.compile(r"seed(\d+)$")

# Two-sided 95 % quantiles of Student's t, t(0.975, df), df = 1..30; beyond, the normal's.
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


class RunsError(ValueError):
    """A runs directory that holds no usable run."""


def find_runs(root: Path, final_weights: bool = False) -> list[tuple[int, Path]]:
    """(training seed, checkpoint directory) of every ``seed<S>`` run under ``root``, by seed:
    the run's selected checkpoints, or with ``final_weights`` its final ones (``final/``)."""
    if not root.is_dir():
        raise RunsError(f"runs directory {root} does not exist")
    runs = []
    for d in root.iterdir():
        m = RUN_DIR.match(d.name)
        if m and d.is_dir():
            models = d / FINAL_WEIGHTS if final_weights else d
            if not (models / "pi_star.safetensors").exists():
                raise RunsError(f"run {d} has no {models / 'pi_star.safetensors'} (an "
                                "unfinished training, or one without checkpoint selection?)")
            runs.append((int(m.group(1)), models))
    if not runs:
        raise RunsError(f"no run directories seed<S>/ in {root} (train them with "
                        f"contingency-train --seeds 0 1 2 3 4 --out {root})")
    return sorted(runs)


def t_quantile_975(df: int) -> float:
    if df < 1:
        raise ValueError(f"a confidence interval needs at least 2 runs (df = {df})")
    return _T975[df - 1] if df <= len(_T975) else 1.960


def mean_ci95(values: Sequence[float]) -> dict[str, Any]:
    """Mean over runs and the half-width of its 95 % interval (None with a single run)."""
    x = np.asarray([v for v in values if v is not None], dtype=np.float64)
    if x.size == 0:
        return {"mean": None, "ci95": None, "per_run": list(values)}
    half = (t_quantile_975(x.size - 1) * float(x.std(ddof=1)) / math.sqrt(x.size)
            if x.size > 1 else None)
    return {"mean": float(x.mean()), "ci95": half, "per_run": list(values)}


def _evaluate_one(spec: EvalSpec, seed: int) -> dict[str, Any]:
    """One (run, evaluation seed): every controller, plus pi* on the training distribution."""
    out: dict[str, Any] = {"episodes": evaluate_run(spec, seed)}
    sim = Simulator(spec.scenario)
    pi_star = load_policies(spec.scenario, spec.models, ["pi_star"],
                            spec.allow_other_scenario)["pi_star"]
    aggressive = sample_initial_configurations(sim, spec.configs, seed, p_aggressive=1.0)
    out["pi_star_training_distribution"] = run_policy(sim, pi_star, aggressive, seed)
    return out


def evaluate_runs(spec: EvalSpec, runs: Sequence[tuple[int, Path]], jobs: int = 1,
                  ) -> dict[str, Any]:
    """Every run of ``runs`` on the episodes of ``spec`` (its ``models`` is ignored)."""
    check_spec(spec)
    specs = [dataclasses.replace(spec, models=d) for _, d in runs]
    for s in specs:                                                  # fail fast
        load_policies(s.scenario, s.models, needed_policies([*s.controllers, "pi_star"]),
                      s.allow_other_scenario)
    items = [(s, seed) for s in specs for seed in spec.seeds]
    if jobs <= 1:
        done = [_evaluate_one(s, seed) for s, seed in items]
    else:
        with ProcessPoolExecutor(max_workers=min(jobs, len(items))) as pool:
            done = list(pool.map(_evaluate_one, *zip(*items, strict=True)))
    per_run: dict[str, Any] = {}
    for r, (train_seed, d) in enumerate(runs):
        chunk = done[r * len(spec.seeds):(r + 1) * len(spec.seeds)]
        result = summarise(spec, [c["episodes"] for c in chunk])
        result["models"] = str(d)
        star = Summary.of([e for c in chunk for e in c["pi_star_training_distribution"]])
        result["pi_star_training_distribution"] = {"success_rate": star.success_rate,
                                                   "episodes": star.episodes}
        per_run[f"seed{train_seed}"] = result
    return {"aggregate": aggregate(per_run, spec.controllers), "runs": per_run,
            "training_seeds": [s for s, _ in runs], "seeds": list(spec.seeds),
            "configs": spec.configs, **world_fields(spec)}


def aggregate(per_run: dict[str, Any], controllers: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for c in controllers:
        entries = [r["controllers"][c] for r in per_run.values()]
        out[c] = {"success_rate": mean_ci95([e["success_rate"] for e in entries]),
                  "avg_score": mean_ci95([e["avg_score"] for e in entries])}
    out["pi_star_training_distribution"] = {"success_rate": mean_ci95(
        [r["pi_star_training_distribution"]["success_rate"] for r in per_run.values()])}
    return out


def _pm(stat: dict[str, Any]) -> str:
    if stat["mean"] is None:
        return "n/a"
    return (f"{stat['mean']:.3f}" if stat["ci95"] is None
            else f"{stat['mean']:.3f} ± {stat['ci95']:.3f}")


def runs_markdown(result: dict[str, Any]) -> str:
    """Table 1 as mean ± 95 % CI beside the paper, then the per-run tables."""
    agg, runs = result["aggregate"], result["runs"]
    controllers = [c for c in agg if c in LABELS]
    n = len(runs)
    lines = [f"| Controller | Success rate (mean ± 95 % CI, {n} runs) | Average score | "
             "Paper: success | Paper: score |", "|---|---|---|---|---|"]
    for c in controllers:
        paper = PAPER_TABLE1.get(c)
        ps, pv = ("—", "—") if paper is None else (f"{paper[0]:.3f}", f"{paper[1]:.3f}")
        lines.append(f"| {LABELS[c]} | {_pm(agg[c]['success_rate'])} | "
                     f"{_pm(agg[c]['avg_score'])} | {ps} | {pv} |")
    star = agg["pi_star_training_distribution"]["success_rate"]
    lines += ["", f"π* on its training distribution (every target aggressive): {_pm(star)}.", ""]
    names = list(runs)
    lines.append("| Success rate per run | " + " | ".join(names) + " |")
    lines.append("|---" * (len(names) + 1) + "|")
    for c in controllers:
        lines.append(f"| {LABELS[c]} | " + " | ".join(
            f"{runs[r]['controllers'][c]['success_rate']:.3f}" for r in names) + " |")
    lines.append("| π*, training distribution | " + " | ".join(
        f"{runs[r]['pi_star_training_distribution']['success_rate']:.3f}" for r in names) + " |")
    lines += ["", "| Average score per run | " + " | ".join(names) + " |",
              "|---" * (len(names) + 1) + "|"]
    for c in controllers:
        lines.append(f"| {LABELS[c]} | " + " | ".join(
            "n/a" if runs[r]["controllers"][c]["avg_score"] is None
            else f"{runs[r]['controllers'][c]['avg_score']:.3f}" for r in names) + " |")
    return "\n".join(lines)


__all__ = ["CONTROLLERS", "RunsError", "aggregate", "evaluate_runs", "find_runs", "mean_ci95",
           "runs_markdown", "t_quantile_975"]
