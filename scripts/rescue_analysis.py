#!/usr/bin/env python3
"""Where H-control's score gap to pi* comes from: the episodes pi* fails and H-control rescues.

Drives the same sampled episodes (the validation seeds by default) with:

* ``pi_star``            pi* alone;
* ``hcontrol_rbinit``    H-control + init. of Table 1 (pi*, pi1 with replay-buffer init.);
* ``hcontrol_rbinit_go`` the same planner with a third, *scripted* policy: full throttle
  whatever the traffic (``scripted.go_policy``). It is not a learnt policy and not part of
  Table 1: it is a bound, the rescue a contingency that "speeds up if it seems the target is
  slowing down too much" (paper, section 5.1) could give, which a policy trained on aggressive
  targets alone never learns.

For each H-control it splits the episodes by what pi* alone does in the same episode: both
succeed (their scores there), or only H-control succeeds (a *rescue*; its score there), and
converts the rescue's extra cost into decisions (score difference / step reward). The score
gap (H-control's average over its successes minus pi*'s over its own)
follows from those parts.

Example (the packaged cooperative model, then an earlier model with a shorter trigger):

    .venv/bin/python scripts/rescue_analysis.py --json docs/results/rescue/current.json
    .venv/bin/python scripts/rescue_analysis.py \\
        --scenario docs/results/rescue/earlier_model/left_turn.yaml \\
        --set targets.cooperative.ego_trigger_distance_m=25 \\
        --set targets.cooperative.yield_speed_mps=4 --json /tmp/trigger25.json

Prints two Markdown tables and, last, one JSON line (also written to ``--json``).
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from contingency_ros.checkpoint import CheckpointError
from contingency_ros.cli.demo import DEFAULT_MODELS
from contingency_ros.episodes import (
    EpisodeResult,
    Summary,
    run_hcontrol,
    run_policy,
    sample_initial_configurations,
)
from contingency_ros.evaluation import default_jobs, load_policies
from contingency_ros.planner import ContingencyPlanner
from contingency_ros.scenario import Scenario, ScenarioError, load_scenario
from contingency_ros.scripted import go_policy
from contingency_ros.simulator import Simulator

CONTROLLERS = ("pi_star", "hcontrol_rbinit", "hcontrol_rbinit_go")
HCONTROLS = CONTROLLERS[1:]
ROOT = Path(__file__).resolve().parent.parent
LABELS = {
    "pi_star": "π*",
    "hcontrol_rbinit": "H-control + init. (π*, π1 + init.)",
    "hcontrol_rbinit_go": "H-control + init. + scripted full throttle (bound)",
}


@dataclass(frozen=True)
class Job:
    scenario: Scenario
    models: Path
    configs: int
    allow_other_scenario: bool


def run_seed(job: Job, seed: int) -> dict[str, list[EpisodeResult]]:
    """Every controller on the configurations of one seed (the same episodes for all)."""
    sim = Simulator(job.scenario)
    p = load_policies(job.scenario, job.models, ["pi_star", "pi1_rbinit"],
                      job.allow_other_scenario)
    initial = sample_initial_configurations(sim, job.configs, seed)
    return {
        "pi_star": run_policy(sim, p["pi_star"], initial, seed),
        "hcontrol_rbinit": run_hcontrol(sim, [p["pi_star"], p["pi1_rbinit"]], initial, seed,
                                        planner=ContingencyPlanner(sim)),
        "hcontrol_rbinit_go": run_hcontrol(sim, [p["pi_star"], p["pi1_rbinit"], go_policy(sim)],
                                           initial, seed, planner=ContingencyPlanner(sim)),
    }


def _mean(xs: list[float]) -> float | None:
    return float(np.mean(xs)) if xs else None


def decompose(pi_star: list[EpisodeResult], hcontrol: list[EpisodeResult],
              step_reward: float) -> dict[str, Any]:
    """Split paired episodes by outcome; the rescue's extra cost in decisions."""
    if len(pi_star) != len(hcontrol):
        raise ValueError(f"unpaired episodes: {len(pi_star)} != {len(hcontrol)}")
    both = [(a.score, b.score) for a, b in zip(pi_star, hcontrol, strict=True)
            if a.success and b.success]
    rescued = [b.score for a, b in zip(pi_star, hcontrol, strict=True)
               if b.success and not a.success]
    lost = sum(a.success and not b.success for a, b in zip(pi_star, hcontrol, strict=True))
    pi_both = _mean([a for a, _ in both])
    h_both = _mean([b for _, b in both])
    h_rescued = _mean(rescued)
    cost = (None if pi_both is None or h_rescued is None
            else (h_rescued - pi_both) / step_reward)
    return {"both_succeed": len(both), "pi_star_score_both": pi_both,
            "hcontrol_score_both": h_both, "rescued": len(rescued),
            "hcontrol_score_rescued": h_rescued, "rescue_cost_decisions": cost,
            "pi_star_only_succeeds": int(lost)}


def analyse(runs: list[dict[str, list[EpisodeResult]]], step_reward: float) -> dict[str, Any]:
    flat = {c: [r for run in runs for r in run[c]] for c in CONTROLLERS}
    summaries = {c: Summary.of(flat[c]) for c in CONTROLLERS}
    ref = summaries["pi_star"].avg_score
    controllers: dict[str, Any] = {}
    for c, s in summaries.items():
        score = None if np.isnan(s.avg_score) else s.avg_score
        gap = None if score is None or np.isnan(ref) else ref - score
        controllers[c] = {"success_rate": s.success_rate, "avg_score": score,
                          "collision_rate": s.collision_rate, "episodes": s.episodes,
                          "score_gap_to_pi_star": gap}
    split = {c: decompose(flat["pi_star"], flat[c], step_reward) for c in HCONTROLS}
    return {"controllers": controllers, "rescues": split}


def repository_path(path: Path) -> str:
    """``path`` relative to the repository root when it lies inside the repository (the JSON
    names no folder of the machine that wrote it); otherwise as given."""
    try:
        return path.resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return str(path)


def _f(x: float | None, fmt: str = ".3f") -> str:
    return "–" if x is None else format(x, fmt)


def markdown(result: dict[str, Any]) -> str:
    rows = ["| controller | success | score | gap to π* |", "|---|---|---|---|"]
    for c in CONTROLLERS:
        e = result["controllers"][c]
        rows.append(f"| {LABELS[c]} | {e['success_rate']:.3f} | {_f(e['avg_score'])} | "
                    f"{_f(e['score_gap_to_pi_star'])} |")
    rows += ["", "| controller | both succeed: n, π*, H-control | rescued: n, H-control | "
             "rescue cost (decisions) | only π* succeeds |", "|---|---|---|---|---|"]
    for c in HCONTROLS:
        d = result["rescues"][c]
        rows.append(f"| {LABELS[c]} | {d['both_succeed']}: {_f(d['pi_star_score_both'])}, "
                    f"{_f(d['hcontrol_score_both'])} | {d['rescued']}: "
                    f"{_f(d['hcontrol_score_rescued'])} | "
                    f"{_f(d['rescue_cost_decisions'], '.1f')} | {d['pi_star_only_succeeds']} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=Path, default=DEFAULT_MODELS, help="checkpoint directory")
    ap.add_argument("--scenario", type=Path, default=None,
                    help="scenario YAML (default: the packaged one)")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="FIELD=VALUE", help="override a scenario value (dotted path); repeat")
    ap.add_argument("--seeds", type=int, nargs="+", default=[10, 11, 12, 13],
                    help="evaluation seeds (default 10 11 12 13, the validation seeds)")
    ap.add_argument("--configs", type=int, default=200, help="configurations per seed")
    ap.add_argument("--jobs", type=int, default=default_jobs(),
                    help="worker processes, one seed each")
    ap.add_argument("--json", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    if args.configs < 1:
        ap.error(f"--configs must be >= 1, got {args.configs}")
    try:
        scenario = load_scenario(args.scenario, args.overrides)
        other = bool(args.overrides) or args.scenario is not None   # not the policies' own
        job = Job(scenario, args.models, args.configs, other)
        load_policies(scenario, args.models, ["pi_star", "pi1_rbinit"], other)
    except (ValueError, ScenarioError, CheckpointError) as exc:
        print(f"rescue_analysis: {exc}", file=sys.stderr)
        return 2
    jobs = max(1, min(args.jobs, len(args.seeds)))
    bar = tqdm(total=len(args.seeds), desc="seeds", unit="seed")
    runs: list[dict[str, list[EpisodeResult]]] = []
    if jobs == 1:
        for s in args.seeds:
            runs.append(run_seed(job, s))
            bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for run in pool.map(run_seed, [job] * len(args.seeds), args.seeds):
                runs.append(run)
                bar.update(1)
    bar.close()
    result = analyse(runs, scenario.reward.step)
    result.update({"seeds": args.seeds, "configs": args.configs, "overrides": args.overrides,
                   "models": repository_path(args.models), "scenario_sha256": scenario.digest()})
    print(markdown(result))
    line = json.dumps(result)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
