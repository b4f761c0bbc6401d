"""The paper's Table 1: five controllers over sampled environment configurations, and two
more: pi2_rbinit, the second contingency policy with replay-buffer initialisation, alone, and
H-control + init. with both contingency policies with init. (pi*, pi1_rbinit, pi2_rbinit; the
planner takes any number of policies).

Each run (seed) samples ``configs`` configurations — every target's behaviour drawn from
{cooperative, aggressive} (aggressive with the world scenario's ``traffic.p_aggressive``, 0.5 in
the packaged one), initial positions from the world scenario's distribution — and every
controller drives the same ones. The world the episodes happen in (``EvalSpec.world`` over
``world_scenario``) and the model the policies and the planner use (``EvalSpec.scenario``) are
separate: a world-only change leaves the model as it is. Success rate counts episodes that
leave the intersection without collision; the average score is over successful episodes only,
as in the paper.

Two baselines (``baselines``, docs/baselines.md) drive the same configurations: ``time_margin``,
gap acceptance on the perceived targets, and ``pomcp``, pomdp-py's POMCP over the planner's
model and belief. Every controller's entry holds ``initial_states_sha256``, a digest of the
initial states its episodes started from (equal across controllers), and, where decisions are
timed one by one (H-control and the baselines), ``decision_ms_p50``/``_p99`` (wall) and
``decision_cpu_ms_p50``/``_p99`` (this process's CPU time).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .baselines import (
    BASELINE_POLICIES,
    BASELINES,
    POMCP,
    TIME_MARGIN,
    PomcpParams,
    TimeMarginParams,
    TimeMarginRule,
    run_baseline,
)
from .checkpoint import load_policy
from .episodes import (
    EpisodeResult,
    Summary,
    run_hcontrol,
    run_policy,
    run_policy_in_world,
    sample_initial_configurations,
)
from .estimation import SceneEstimator
from .planner import ContingencyPlanner, Policy
from .scenario import Scenario, ScenarioError
from .simulator import Simulator
from .worlds import WORLDS, PackagedWorld, WorldError, make_world

CONTROLLERS = ("pi_star", "pi1", "pi1_rbinit", "hcontrol", "hcontrol_rbinit")   # Table 1's
PI2_RBINIT = "pi2_rbinit"   # the second contingency policy, pi2 + init., alone
# H-control + init. over pi*, pi1 + init. and pi2 + init. (the recommended controller)
HCONTROL_RBINIT_PI2 = "hcontrol_rbinit_pi1_pi2"
# Former controller names, each mapped to today's: --controllers accepts them, and results
# files written before a rename (docs/results/**/*.json keep "hcontrol_rbinit2") are read
# through canonical_result, so every reader of results JSON sees today's names only.
CONTROLLER_ALIASES = {"hcontrol_rbinit2": HCONTROL_RBINIT_PI2}
PRIVILEGED = "hcontrol_rbinit_privileged"   # the ablation: the planner with the truth's help
SUMO_DRIVER = "sumo_driver"     # the ego driven by SUMO's own driver (world: sumo only)
LABELS = {
    "pi_star": "π*",
    "pi1": "π1 without replay buffer init.",
    "pi1_rbinit": "π1 with replay buffer init.",
    "hcontrol": "H-control without replay buffer init.",
    "hcontrol_rbinit": "H-control with replay buffer init.",
    PRIVILEGED: "H-control with replay buffer init., privileged inputs (ablation)",
    PI2_RBINIT: "π2 with replay buffer init.",
    HCONTROL_RBINIT_PI2: "H-control with replay buffer init., two contingency policies (π1, π2)",
    SUMO_DRIVER: "SUMO's own driver and junction model",
    TIME_MARGIN: "Time-margin gap acceptance (baseline)",
    POMCP: "POMCP, pomdp-py (baseline)",
}
PAPER_TABLE1 = {   # (success rate, average score), Lecerf et al., Table 1
    "pi_star": (0.496, -1.200),
    "pi1": (0.885, -1.500),
    "pi1_rbinit": (0.954, -1.466),
    "hcontrol": (0.890, -1.380),
    "hcontrol_rbinit": (1.000, -1.238),
}
POLICY_FREE = (SUMO_DRIVER, TIME_MARGIN)    # controllers that load no checkpoint
HCONTROL_POLICIES = {"hcontrol": ("pi_star", "pi1"), "hcontrol_rbinit": ("pi_star", "pi1_rbinit"),
                     PRIVILEGED: ("pi_star", "pi1_rbinit"),
                     HCONTROL_RBINIT_PI2: ("pi_star", "pi1_rbinit", "pi2_rbinit")}
DEFAULT_CONTROLLERS = (*CONTROLLERS, PI2_RBINIT, HCONTROL_RBINIT_PI2)
KNOWN_CONTROLLERS = (*DEFAULT_CONTROLLERS, PRIVILEGED, SUMO_DRIVER, *BASELINES)
# left out by default where pi2_rbinit was not trained
OPTIONAL_CONTROLLERS = (PI2_RBINIT, HCONTROL_RBINIT_PI2)


def canonical_controller(name: str) -> str:
    """Today's name of a controller: a former name (CONTROLLER_ALIASES) mapped to its current
    one, any other name unchanged."""
    return CONTROLLER_ALIASES.get(name, name)


def canonical_result(result: Any) -> Any:
    """A results JSON object (contingency-eval's ``--json``, with or without ``--runs``, or
    bench/baselines.py's ``rows``) with former controller names replaced by today's: as keys
    (``controllers``, ``aggregate``, any mapping keyed by controller) and as the value of a
    ``controller`` field. A new object; key order is kept; the argument is left as it is."""
    if isinstance(result, dict):
        return {canonical_controller(k) if isinstance(k, str) else k:
                canonical_controller(v) if k == "controller" and isinstance(v, str)
                else canonical_result(v)
                for k, v in result.items()}
    if isinstance(result, list):
        return [canonical_result(v) for v in result]
    return result


# Fields of the world scenario that must equal the model's: the policies act on the model's
# observation layout and action set, one decision at a time.
LOCKSTEP_FIELDS = ("observation", "ego.accelerations_mps2", "timing.decision_dt_s")


@dataclass(frozen=True)
class EvalSpec:
    scenario: Scenario                  # the model: what the policies and the planner believe
    models: Path
    seeds: tuple[int, ...]
    configs: int
    controllers: tuple[str, ...] = CONTROLLERS
    samples: int | None = None          # planner M (default: the scenario's)
    allow_other_scenario: bool = False  # generalisation runs: a scenario the policies weren't
                                        # trained on (observation layout and actions must match)
    world_scenario: Scenario | None = None   # the world's scenario (None: the model's)
    world: str = "packaged"             # the world backend (worlds.WORLDS)
    time_margin: TimeMarginParams = field(default_factory=TimeMarginParams)  # baseline
    pomcp: PomcpParams = field(default_factory=PomcpParams)   # the pomcp budget

    def __post_init__(self) -> None:    # a former controller name drives as today's
        object.__setattr__(self, "controllers",
                           tuple(canonical_controller(c) for c in self.controllers))

    @property
    def world_scenario_or_model(self) -> Scenario:
        return self.scenario if self.world_scenario is None else self.world_scenario


def check_world_matches_model(world: Scenario, model: Scenario) -> None:
    """A world scenario the policies cannot drive in: its observation layout, action set or
    decision period differ from the model's. The error names the field and both values."""
    w, m = world.to_dict(), model.to_dict()
    for dotted in LOCKSTEP_FIELDS:
        a, b = w, m
        for key in dotted.split("."):
            a, b = a[key], b[key]
        if a != b:
            if isinstance(a, dict):
                diff = [k for k in a if a[k] != b[k]]
                dotted, a, b = f"{dotted}.{diff[0]}", a[diff[0]], b[diff[0]]
            raise ScenarioError(f"world scenario field '{dotted}' = {a!r} differs from the "
                                f"model's {b!r}: the policies act on the model's observation "
                                "layout and actions, one decision at a time")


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
        for n in HCONTROL_POLICIES.get(c, BASELINE_POLICIES.get(
                c, () if c in POLICY_FREE else (c,))):
            if n not in names:
                names.append(n)
    return names


def evaluate_run(spec: EvalSpec, seed: int) -> dict[str, list[EpisodeResult]]:
    """Every controller of ``spec`` on the configurations of one seed, in the world of
    ``spec`` (sampled from the world scenario), planning with the model (``spec.scenario``)."""
    model = Simulator(spec.scenario)
    world = make_world(spec.world, spec.world_scenario_or_model)
    try:
        policies = load_policies(spec.scenario, spec.models,
                                 needed_policies(spec.controllers), spec.allow_other_scenario)
        initial = sample_initial_configurations(world.sim, spec.configs, seed)
        out: dict[str, list[EpisodeResult]] = {}
        for c in spec.controllers:
            if c == SUMO_DRIVER:
                out[c] = run_policy_in_world(world, None, initial, seed, model=model)
            elif c in HCONTROL_POLICIES:
                pols = [policies[n] for n in HCONTROL_POLICIES[c]]
                estimator = SceneEstimator(model, privileged=c == PRIVILEGED)
                out[c] = run_hcontrol(world, pols, initial, seed,
                                      planner=ContingencyPlanner(model, samples=spec.samples),
                                      estimator=estimator, model=model)
            elif c == TIME_MARGIN:
                out[c] = run_baseline(world, TimeMarginRule(model, spec.time_margin), initial,
                                      seed, model=model)
            elif c == POMCP:
                from .baselines.pomcp import PomcpController  # the baselines extra

                pomcp = PomcpController(model, policies["pi_star"], spec.pomcp,
                                        ContingencyPlanner(model, samples=spec.samples),
                                        SceneEstimator(model))
                out[c] = run_baseline(world, pomcp, initial, seed, model=model,
                                      on_episode=pomcp.reset_stream)
            elif isinstance(world, PackagedWorld):
                out[c] = run_policy(world.sim, policies[c], initial, seed, model=model)
            else:
                out[c] = run_policy_in_world(world, policies[c], initial, seed, model=model)
    finally:
        world.close()
    return out


def check_spec(spec: EvalSpec) -> None:
    """Fail fast, before any worker starts: unknown controllers or world, a world scenario the
    policies cannot drive in, a controller the world cannot run."""
    unknown = [c for c in spec.controllers if c not in KNOWN_CONTROLLERS]
    if unknown:
        raise ValueError(f"unknown controller(s) {unknown}; known: {list(KNOWN_CONTROLLERS)}")
    if spec.world not in WORLDS:
        raise WorldError(f"unknown world '{spec.world}'; known: {', '.join(WORLDS)}")
    if SUMO_DRIVER in spec.controllers and spec.world != "sumo":
        raise WorldError(f"controller {SUMO_DRIVER} drives only in world 'sumo', not in "
                         f"'{spec.world}'")
    if spec.world_scenario is not None:
        check_world_matches_model(spec.world_scenario, spec.scenario)


def evaluate(spec: EvalSpec, jobs: int = 1) -> dict[str, Any]:
    """Table 1 as a JSON-ready dict: {"controllers": {name: {success_rate, avg_score, ...}}}."""
    if spec.configs < 1 or not spec.seeds:
        raise ValueError("need at least one seed and one configuration")
    check_spec(spec)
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
        entry["initial_states_sha256"] = initial_states_digest(results)
        times_ms = [1e3 * t for r in results for t in r.decision_s]
        if times_ms:        # measured per decision: H-control and the baselines
            entry["decision_ms_p50"] = float(np.percentile(times_ms, 50))
            entry["decision_ms_p99"] = float(np.percentile(times_ms, 99))
            cpu_ms = [1e3 * t for r in results for t in r.decision_cpu_s]
            entry["decision_cpu_ms_p50"] = float(np.percentile(cpu_ms, 50))
            entry["decision_cpu_ms_p99"] = float(np.percentile(cpu_ms, 99))
        if c == POMCP:
            entry["pomcp_budget"] = spec.pomcp.label
        if c == TIME_MARGIN:
            entry["time_margin"] = {"margin_s": spec.time_margin.margin_s,
                                    "comfort_decel_mps2": spec.time_margin.comfort_decel_mps2}
        if c in HCONTROL_POLICIES:
            entry["policy_switches_per_episode"] = float(np.mean([r.policy_switches
                                                                  for r in results]))
            entry["share_of_decisions_by_pi_star"] = float(np.mean(
                [x == 0 for r in results for x in r.chosen]))
        table[c] = entry
    return {"controllers": table, "seeds": list(spec.seeds), "configs": spec.configs,
            **world_fields(spec), "models": str(spec.models)}


def initial_states_digest(results: Sequence[EpisodeResult]) -> str:
    """SHA-256 over the episodes' initial-state digests, in order: equal for two controllers
    exactly when they drove the same initial configurations."""
    h = hashlib.sha256()
    for r in results:
        h.update(r.initial_sha256.encode())
    return h.hexdigest()


def world_fields(spec: EvalSpec) -> dict[str, Any]:
    """What a result says of its world and model: the model's digest is ``scenario_sha256``."""
    return {"scenario_sha256": spec.scenario.digest(), "world": spec.world,
            "world_scenario_sha256": spec.world_scenario_or_model.digest()}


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
