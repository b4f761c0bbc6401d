#!/usr/bin/env python3
"""Sweep scenario values over a grid and evaluate the shipped policies on every combination.

The policies are trained on aggressive targets only and exact perception, so the cooperative
model, the perception (noise, sensing range), the belief and the planner do not change the
trained weights: a sweep over those fields needs no retraining.
Each grid point is one ``contingency-eval`` run (the chosen controllers, ``--seeds`` x
``--configs`` episodes), written as one CSV row as soon as it finishes, so an interrupted sweep
keeps what it measured. Use evaluation seeds other than Table 1's (0-3) to choose a value, and
Table 1's only to report it.

Example (the sweep behind docs/results.md's choice of the cooperative model):

    .venv/bin/python scripts/sweep_scenario.py --seeds 10 11 12 13 \\
        --grid targets.cooperative.yield_range_m=25,35,45 \\
        --grid targets.cooperative.commit_distance_m=6,8,10 \\
        --out docs/results/cooperative_sweep.csv
"""

from __future__ import annotations

import argparse
import csv
import itertools
import sys
import time
from pathlib import Path
from typing import Any

import yaml
from tqdm import tqdm

from contingency_ros.checkpoint import CheckpointError
from contingency_ros.cli.demo import DEFAULT_MODELS
from contingency_ros.evaluation import (
    KNOWN_CONTROLLERS,
    EvalSpec,
    canonical_controller,
    default_jobs,
    evaluate,
)
from contingency_ros.scenario import ScenarioError, load_scenario


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        if not sep or not values:
            raise ValueError(f"--grid expects FIELD=V1,V2,..., got {item!r}")
        grid[key.strip()] = [yaml.safe_load(v) for v in values.split(",")]
    return grid


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grid", action="append", required=True, metavar="FIELD=V1,V2,...",
                    help="a scenario field (dotted path) and the values to try; repeat for a "
                         "product grid")
    ap.add_argument("--scenario", type=Path, default=None,
                    help="base scenario YAML (default: the packaged one)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[10, 11, 12, 13],
                    help="evaluation seeds (default 10 11 12 13, the validation seeds)")
    ap.add_argument("--configs", type=int, default=200, help="configurations per seed")
    ap.add_argument("--controllers", nargs="+", default=["pi_star", "hcontrol_rbinit"],
                    choices=KNOWN_CONTROLLERS, type=canonical_controller,
                    help="controllers to evaluate (former names are aliases)")
    ap.add_argument("--models", type=Path, default=DEFAULT_MODELS, help="checkpoint directory")
    ap.add_argument("--jobs", type=int, default=default_jobs(), help="worker processes")
    ap.add_argument("--out", type=Path, required=True, help="CSV file to write")
    args = ap.parse_args(argv)
    try:
        grid = parse_grid(args.grid)
        base = load_scenario(args.scenario)
        points = [dict(zip(grid, values, strict=True))
                  for values in itertools.product(*grid.values())]
        for point in points:      # refuse a bad value before spending minutes on the others
            base.replace(**point)
    except (ValueError, ScenarioError) as exc:
        print(f"sweep_scenario: {exc}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    columns = [*grid, *(f"{c}_{m}" for c in args.controllers
                        for m in ("success_rate", "avg_score", "collision_rate"))]
    with args.out.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for point in tqdm(points, desc="grid points", unit="point"):
            spec = EvalSpec(base.replace(**point), args.models, tuple(args.seeds), args.configs,
                            tuple(args.controllers), None, allow_other_scenario=True)
            t0 = time.perf_counter()
            try:
                result = evaluate(spec, jobs=args.jobs)["controllers"]
            except CheckpointError as exc:
                print(f"sweep_scenario: {exc}", file=sys.stderr)
                return 2
            row: dict[str, Any] = dict(point)
            for c in args.controllers:
                for m in ("success_rate", "avg_score", "collision_rate"):
                    value = result[c][m]
                    row[f"{c}_{m}"] = "" if value is None else round(float(value), 4)
            writer.writerow(row)
            fh.flush()
            tqdm.write(f"{point} -> " + ", ".join(
                f"{c} {result[c]['success_rate']:.3f}" for c in args.controllers)
                + f" ({time.perf_counter() - t0:.0f} s)")
    print(f"wrote {args.out} ({len(points)} grid points)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
