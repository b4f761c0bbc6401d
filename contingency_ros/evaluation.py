"""The paper's Table 1: five controllers over sampled environment configurations, and two
more: pi2_rbinit, the second contingency policy with replay-buffer initialisation, alone, and
H-control + init. with both contingency policies with init. (pi*, pi1_rbinit, pi2_rbinit; the
planner takes any number of policies).

Each run (seed) samples ``configs`` configurations — every target's behaviour drawn uniformly
from {cooperative, aggressive}, initial positions from the scenario's distribution — and every
controller drives the same ones. Success rate counts episodes that leave the intersection without
collision; the average score is over successful episodes only, as in the paper.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .checkpoint import load_policy
from .episodes import (
    EpisodeResult,
    Summary,
    run_hcontrol,
    run_policy,
    sample_initial_configurations,
)
from .estimation import SceneEstimator
from .planner import ContingencyPlanner, Policy
from .scenario import Scenario
from .simulator import Simulator

CONTROLLERS = ("pi_star", "pi1", "pi1_rbinit", "hcontrol", "hcontrol_rbinit")   # Table 1's
SECOND = "pi2_rbinit"       # the second contingency policy with init., alone
TWO = "hcontrol_rbinit2"    # H-control + init. with two contingency policies (pi1, pi2 + init.)
PRIVILEGED = "hcontrol_rbinit_privileged"   # the ablation: the planner with the truth's help
LABELS = {
    "pi_star": "π*",
    "pi1": "π1 without replay buffer init.",
    "pi1_rbinit": "π1 with replay buffer init.",
    "hcontrol": "H-control without replay buffer init.",
    "hcontrol_rbinit": "H-control with replay buffer init.",
    PRIVILEGED: "H-control with replay buffer init., privileged inputs (ablation)",
    SECOND: "π2 with replay buffer init.",
    TWO: "H-control with replay buffer init., two contingency policies (π1, π2)",
}
PAPER_TABLE1 = {   # (success rate, average score), Lecerf et al., Table 1
    "pi_star": (0.496, -1.200),
    "pi1": (0.885, -1.500),
    "pi1_rbinit": (0.954, -1.466),
    "hcontrol": (0.890, -1.380),
    "hcontrol_rbinit": (1.000, -1.238),
}
HCONTROL_POLICIES = {"hcontrol": ("pi_star", "pi1"), "hcontrol_rbinit": ("pi_star", "pi1_rbinit"),
                     PRIVILEGED: ("pi_star", "pi1_rbinit"),
                     TWO: ("pi_star", "pi1_rbinit", "pi2_rbinit")}
DEFAULT_CONTROLLERS = (*CONTROLLERS, SECOND, TWO)
KNOWN_CONTROLLERS = (*DEFAULT_CONTROLLERS, PRIVILEGED)
OPTIONAL_CONTROLLERS = (SECOND, TWO)    # left out by default where pi2_rbinit was not trained


@dataclass(frozen=True)
class EvalSpec:
    scenario: Scenario
    models: Path
    seeds: tuple[int, ...]
    configs: int
    controllers: tuple[str, ...] = CONTROLLERS
    samples: int | None = None          # planner M (default: the scenario's)
    allow_other_scenario: bool = False  # generalisation runs: a scenario the policies weren't
                                        # trained on (observation layout and actions must match)


def load_policies(scenario: Scenario, models: Path, names: Sequence[str],
                  allow_other_scenario: bool = False) -> dict[str, Policy]:
    return {n: load_policy(models / f"{n}.safetensors", scenario, allow_other_scenario)
            for n in names}


def available_controllers(models: Sequence[Path], controllers: Sequence[str],
                          ) -> tuple[list[str], list[str]]:
    """``controllers`` split into those to evaluate and the optional ones (those of pi2_rbinit,
    which policies trained with --paper-literal lack) left out because a directory of
    ``models`` has no checkpoint of theirs. Table 1's are always kept: a missing one is an
    error, named when it is loaded."""
    have: list[str] = []
    missing: list[str] = []
    for c in controllers:
        ok = c not in OPTIONAL_CONTROLLERS or all(
            (d / f"{n}.safetensors").exists() for d in models for n in needed_policies([c]))
        (have if ok else missing).append(c)
    return have, missing


def needed_policies(controllers: Sequence[str]) -> list[str]:
    names: list[str] = []
    for c in controllers:
        for n in HCONTROL_POLICIES.get(c, (c,)):
            if n not in names:
                names.append(n)
    return names


def evaluate_run(spec: EvalSpec, seed: int) -> dict[str, list[EpisodeResult]]:
    """Every controller of ``spec`` on the configurations of one seed."""
    sim = Simulator(spec.scenario)
    policies = load_policies(spec.scenario, spec.models, needed_policies(spec.controllers),
                             spec.allow_other_scenario)
    initial = sample_initial_configurations(sim, spec.configs, seed)
    out: dict[str, list[EpisodeResult]] = {}
    for c in spec.controllers:
        if c in HCONTROL_POLICIES:
            pols = [policies[n] for n in HCONTROL_POLICIES[c]]
            estimator = SceneEstimator(sim, privileged=c == PRIVILEGED)
            out[c] = run_hcontrol(sim, pols, initial, seed,
                                  planner=ContingencyPlanner(sim, samples=spec.samples),
                                  estimator=estimator)
        else:
            out[c] = run_policy(sim, policies[c], initial, seed)
    return out


def evaluate(spec: EvalSpec, jobs: int = 1) -> dict[str, Any]:
    """Table 1 as a JSON-ready dict: {"controllers": {name: {success_rate, avg_score, ...}}}."""
    if spec.configs < 1 or not spec.seeds:
        raise ValueError("need at least one seed and one configuration")
    unknown = [c for c in spec.controllers if c not in KNOWN_CONTROLLERS]
    if unknown:
        raise ValueError(f"unknown controller(s) {unknown}; known: {list(KNOWN_CONTROLLERS)}")
    load_policies(spec.scenario, spec.models, needed_policies(spec.controllers),    # fail fast
                  spec.allow_other_scenario)
    jobs = max(1, min(jobs, len(spec.seeds)))
    if jobs == 1:
        runs = [evaluate_run(spec, s) for s in spec.seeds]
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            runs = list(pool.map(evaluate_run, [spec] * len(spec.seeds), spec.seeds))
    return summarise(spec, runs)


def summarise(spec: EvalSpec, runs: Sequence[dict[str, list[EpisodeResult]]]) -> dict[str, Any]:
    """The JSON-ready figures of one set of policies over the runs (seeds) of ``spec``."""
    table: dict[str, Any] = {}
    for c in spec.controllers:
        results = [r for run in runs for r in run[c]]
        s = Summary.of(results)
        entry: dict[str, Any] = {
            "success_rate": s.success_rate,
            "avg_score": None if np.isnan(s.avg_score) else s.avg_score,
            "episodes": s.episodes,
            "collision_rate": s.collision_rate,
            "timeout_rate": sum(not r.success and not r.collided for r in results) / s.episodes,
            "avg_decisions": float(np.mean([r.decisions for r in results])),
            "success_rate_per_seed": [Summary.of(run[c]).success_rate for run in runs],
        }
        if c in HCONTROL_POLICIES:
            entry["policy_switches_per_episode"] = float(np.mean([r.policy_switches
                                                                  for r in results]))
            entry["share_of_decisions_by_pi_star"] = float(np.mean(
                [x == 0 for r in results for x in r.chosen]))
        table[c] = entry
    return {"controllers": table, "seeds": list(spec.seeds), "configs": spec.configs,
            "scenario_sha256": spec.scenario.digest(), "models": str(spec.models)}


def markdown_table(result: dict[str, Any]) -> str:
    lines = ["| Controller | Success rate | Average score | Paper: success | Paper: score |",
             "|---|---|---|---|---|"]
    for c, e in result["controllers"].items():
        score = "n/a" if e["avg_score"] is None else f"{e['avg_score']:.3f}"
        paper = PAPER_TABLE1.get(c)
        ps, pv = ("—", "—") if paper is None else (f"{paper[0]:.3f}", f"{paper[1]:.3f}")
        lines.append(f"| {LABELS[c]} | {e['success_rate']:.3f} | {score} | {ps} | {pv} |")
    return "\n".join(lines)


def default_jobs() -> int:
    return max(1, min(2, os.cpu_count() or 1))
