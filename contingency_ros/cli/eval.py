"""contingency-eval: the paper's Table 1 from the trained policies.

Controllers: pi*, pi1 without and with replay-buffer initialisation, and H-control with each
(pi* + pi1), Table 1's five; then pi2 with replay-buffer initialisation, a second contingency
policy, and H-control + init. with both (pi*, pi1 and pi2 with init.). H-control plans from what
the ego perceives only (``perception`` in the scenario: noisy positions and speeds of the
targets in range), estimating desired speeds and behaviours; ``--privileged`` adds the ablation
row of the planner that is given every target's true desired speed, the unperceived targets and
the paper's epsilon_v filter. Every controller drives the same sampled configurations: per seed,
``--configs`` scenarios with every target's behaviour drawn uniformly from {cooperative,
aggressive}. Prints the table in Markdown next to the paper's numbers; ``--json`` writes the
figures.

Generalisation beyond the training distribution: ``--set targets.count=12``,
``--set targets.desired_speed_min_mps=10 --set targets.desired_speed_max_mps=12``,
``--set perception.speed_noise_std_mps=0.5``, ``--set perception.position_noise_std_m=1.0``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from .. import paper_literal
from ..checkpoint import CheckpointError
from ..evaluation import (
    DEFAULT_CONTROLLERS,
    KNOWN_CONTROLLERS,
    PRIVILEGED,
    TWO,
    EvalSpec,
    available_controllers,
    default_jobs,
    evaluate,
    markdown_table,
    needed_policies,
)
from ..runs import RunsError, evaluate_runs, find_runs, runs_markdown
from ..scenario import ScenarioError, load_scenario
from .demo import DEFAULT_MODELS


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="contingency-eval", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3],
                    help="evaluation seeds, each drawing --configs configurations (default: "
                         "0 1 2 3, as the paper's 4 runs)")
    ap.add_argument("--configs", type=int, default=200,
                    help="sampled environment configurations per run (default 200)")
    ap.add_argument("--models", type=Path, default=DEFAULT_MODELS,
                    help=f"checkpoint directory of one training run (default {DEFAULT_MODELS})")
    ap.add_argument("--runs", type=Path, default=None, metavar="DIR",
                    help="evaluate every training run DIR/seed<S>/ (contingency-train --seeds) "
                         "on the same episodes: Table 1 as mean ± 95%% confidence interval "
                         "over runs beside the paper's column, then the per-run tables; the "
                         "JSON holds the aggregate ('aggregate') and each run ('runs')")
    ap.add_argument("--final-weights", action="store_true",
                    help="with --runs: each run's final weights (DIR/seed<S>/final/) instead of "
                         "its selected checkpoints, to measure what checkpoint selection does")
    ap.add_argument("--controllers", nargs="+", default=None, choices=KNOWN_CONTROLLERS,
                    help="subset of controllers to evaluate (default: the five of Table 1, "
                         f"pi2_rbinit and {TWO}, H-control + init. with both contingency "
                         "policies, less those whose checkpoints the models lack)")
    ap.add_argument("--privileged", action="store_true",
                    help=f"also evaluate {PRIVILEGED}: H-control + init. given the true desired "
                         "speeds, every target and the epsilon_v filter (what perception costs)")
    ap.add_argument("--samples", type=int, default=None,
                    help="planner M per policy (default: the scenario's planner.samples)")
    ap.add_argument("--scenario", type=Path, default=None, help="scenario YAML (default packaged)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a scenario value (dotted path), e.g. targets.count=12")
    ap.add_argument("--jobs", type=int, default=default_jobs(),
                    help="worker processes (default: up to 2)")
    ap.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    ap.add_argument("--paper-literal", action="store_true",
                    help="the paper's planner choices where the defaults differ (ties to pi*, "
                         "the epsilon_v filter, no uncertainty margin: "
                         + ", ".join(paper_literal.SCENARIO_OVERRIDES) + "), before any --set; "
                         "evaluate it on policies trained with contingency-train "
                         "--paper-literal (docs/deviations.md)")
    args = ap.parse_args(argv)
    if args.paper_literal:
        args.overrides = [*paper_literal.SCENARIO_OVERRIDES, *args.overrides]
    if args.configs < 1:
        ap.error(f"--configs must be >= 1, got {args.configs}")
    try:
        scenario = load_scenario(args.scenario, args.overrides)
    except ScenarioError as exc:
        print(f"contingency-eval: {exc}", file=sys.stderr)
        return 2
    try:
        runs = find_runs(args.runs, args.final_weights) if args.runs is not None else []
    except RunsError as exc:
        print(f"contingency-eval: {exc}", file=sys.stderr)
        return 2
    controllers = args.controllers
    if controllers is None:
        controllers, missing = available_controllers(
            [d for _, d in runs] or [args.models], DEFAULT_CONTROLLERS)
        if missing:
            lacking = [n for n in needed_policies(missing)
                       if n not in needed_policies(controllers)]
            print(f"contingency-eval: leaving out {', '.join(missing)}: no checkpoint of "
                  f"{', '.join(lacking)} in the models", file=sys.stderr)
    controllers = list(dict.fromkeys(controllers + ([PRIVILEGED] if args.privileged else [])))
    spec = EvalSpec(scenario, args.models, tuple(args.seeds), args.configs,
                    tuple(controllers), args.samples,
                    allow_other_scenario=bool(args.overrides))
    t0 = time.perf_counter()
    try:
        if args.runs is not None:
            result = evaluate_runs(spec, runs, jobs=args.jobs)
        else:
            result = evaluate(spec, jobs=args.jobs)
    except (CheckpointError, RunsError) as exc:
        print(f"contingency-eval: {exc}", file=sys.stderr)
        return 2
    result["elapsed_s"] = round(time.perf_counter() - t0, 1)
    result["overrides"] = args.overrides
    n = len(args.seeds) * args.configs
    print(f"Table 1: {len(args.seeds)} evaluation seeds x {args.configs} configurations = {n} "
          f"episodes per controller"
          + (f" and training run ({len(result['runs'])} runs: {args.runs})"
             if args.runs is not None else "")
          + f" ({result['elapsed_s']} s)"
          + (f"; scenario overrides: {', '.join(args.overrides)}" if args.overrides else ""))
    print()
    print(runs_markdown(result) if args.runs is not None else markdown_table(result))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
