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

World and model apart: ``--set`` changes the scenario of both the world and the planner's model
(and the policies then run on a scenario they were not trained on); ``--world-set`` and
``--world-scenario`` change the world only, e.g. ``--world-set targets.desired_speed_min_mps=6
--world-set targets.desired_speed_max_mps=8`` (drivers slower than the model believes),
``--world-set traffic.p_aggressive=0.8``, ``--world-set perception.speed_noise_std_mps=0.5
--world-set perception.reported_speed_noise_std_mps=0.25`` (a sensor noisier than the variances
its reports state, which are all the planner is told). ``--world sumo`` drives every controller
among Eclipse SUMO's drivers, adding the row ``sumo_driver`` (SUMO's own ego driver).

Baselines (docs/baselines.md): ``--controllers time_margin`` (gap acceptance at the conflict zone,
``--time-margin-s``, ``--comfort-decel``) and ``--controllers pomcp`` (pomdp-py's POMCP over the
planner's model and belief; pip install 'contingency_ros[baselines]'; ``--pomcp-sims`` or
``--pomcp-time-s``). The JSON gives every controller's decision time (``decision_ms_p50``,
``decision_ms_p99``) where it is measured per decision: H-control and the baselines.

Generalisation beyond the training distribution: ``--set targets.count=12``,
``--set targets.desired_speed_min_mps=10 --set targets.desired_speed_max_mps=12``,
``--set perception.speed_noise_std_mps=0.5``, ``--set perception.position_noise_std_m=1.0``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from .. import paper_literal
from ..baselines import POMCP, PomcpParams, TimeMarginParams
from ..checkpoint import CheckpointError
from ..evaluation import (
    CONTROLLER_ALIASES,
    DEFAULT_CONTROLLERS,
    HCONTROL_RBINIT_PI2,
    KNOWN_CONTROLLERS,
    PRIVILEGED,
    SUMO_DRIVER,
    EvalSpec,
    available_controllers,
    canonical_controller,
    check_world_matches_model,
    default_jobs,
    evaluate,
    markdown_table,
    needed_policies,
)
from ..runs import RunsError, evaluate_runs, find_runs, runs_markdown
from ..scenario import ScenarioError, load_scenario
from ..worlds import WORLDS, WorldError
from .demo import DEFAULT_MODELS


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0; the error names the value given."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive number")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer > 0; the error names the value given."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive integer")
    return value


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
    aliases = "; ".join(f"{old} is an alias of {new}" for old, new in CONTROLLER_ALIASES.items())
    ap.add_argument("--controllers", nargs="+", default=None, choices=KNOWN_CONTROLLERS,
                    type=canonical_controller,
                    help="subset of controllers to evaluate (default: the five of Table 1, "
                         f"pi2_rbinit and {HCONTROL_RBINIT_PI2}, H-control + init. with both "
                         "contingency policies, less those whose checkpoints the models lack). "
                         f"{aliases} (its former name; evaluated and written under the new one)")
    ap.add_argument("--privileged", action="store_true",
                    help=f"also evaluate {PRIVILEGED}: H-control + init. given the true desired "
                         "speeds, every target and the epsilon_v filter (what perception costs)")
    ap.add_argument("--samples", type=int, default=None,
                    help="planner M per policy (default: the scenario's planner.samples)")
    ap.add_argument("--scenario", type=Path, default=None, help="scenario YAML (default packaged)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a scenario value (dotted path), e.g. targets.count=12")
    ap.add_argument("--world", default="packaged", choices=WORLDS,
                    help="the world the ego drives in: packaged (the project's simulator, "
                         "default) or sumo (Eclipse SUMO's drivers; pip install "
                         "'contingency_ros[sumo]'). The planner's model stays the scenario")
    ap.add_argument("--world-scenario", type=Path, default=None, metavar="FILE",
                    help="the world's scenario YAML (default: the model's, --scenario); the "
                         "policies and the planner keep the model's")
    ap.add_argument("--world-set", dest="world_overrides", action="append", default=[],
                    metavar="FIELD=VALUE",
                    help="override a value of the world only (after --set), e.g. "
                         "targets.desired_speed_min_mps=6: the planner's model is untouched")
    tm = TimeMarginParams()
    ap.add_argument("--time-margin-s", type=positive_float, default=tm.margin_s, metavar="S",
                    help="time_margin baseline: the gap in seconds the ego's occupancy of the "
                         f"conflict zone keeps to every target's (default {tm.margin_s:g})")
    ap.add_argument("--comfort-decel", type=positive_float, default=tm.comfort_decel_mps2,
                    metavar="MPS2",
                    help="time_margin baseline: the comfortable deceleration in m/s^2 it "
                         f"stops before the zone with (default {tm.comfort_decel_mps2:g})")
    budget = ap.add_mutually_exclusive_group()
    budget.add_argument("--pomcp-sims", type=positive_int, default=None, metavar="N",
                        help=f"{POMCP} baseline: simulations per decision (default "
                             f"{PomcpParams().sims})")
    budget.add_argument("--pomcp-time-s", type=positive_float, default=None, metavar="T",
                        help=f"{POMCP} baseline: seconds of search per decision instead")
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
        world_scenario = None
        if args.world_scenario is not None or args.world_overrides:
            world_scenario = load_scenario(args.world_scenario or args.scenario,
                                           [*args.overrides, *args.world_overrides])
            check_world_matches_model(world_scenario, scenario)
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
    if args.world == "sumo" and args.controllers is None:
        controllers.append(SUMO_DRIVER)
    spec = EvalSpec(scenario, args.models, tuple(args.seeds), args.configs,
                    tuple(controllers), args.samples,
                    allow_other_scenario=bool(args.overrides),
                    world_scenario=world_scenario, world=args.world,
                    time_margin=TimeMarginParams(args.time_margin_s, args.comfort_decel),
                    pomcp=PomcpParams(num_sims=args.pomcp_sims, time_s=args.pomcp_time_s))
    t0 = time.perf_counter()
    try:
        if args.runs is not None:
            result = evaluate_runs(spec, runs, jobs=args.jobs)
        else:
            result = evaluate(spec, jobs=args.jobs)
    except (CheckpointError, RunsError, WorldError) as exc:
        print(f"contingency-eval: {exc}", file=sys.stderr)
        return 2
    result["elapsed_s"] = round(time.perf_counter() - t0, 1)
    result["overrides"] = args.overrides
    result["world_overrides"] = args.world_overrides
    n = len(args.seeds) * args.configs
    print(f"Table 1: {len(args.seeds)} evaluation seeds x {args.configs} configurations = {n} "
          f"episodes per controller"
          + (f" and training run ({len(result['runs'])} runs: {args.runs})"
             if args.runs is not None else "")
          + f" ({result['elapsed_s']} s)"
          + (f"; scenario overrides: {', '.join(args.overrides)}" if args.overrides else "")
          + (f"; world {args.world}" if args.world != "packaged" else "")
          + (f"; world only: {', '.join(args.world_overrides)}" if args.world_overrides
             else ""))
    print()
    print(runs_markdown(result) if args.runs is not None else markdown_table(result))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
