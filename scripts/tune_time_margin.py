#!/usr/bin/env python3
"""Sweep the time_margin baseline's two parameters on the validation seeds (10-13, the seeds the
repository uses for mixed-traffic choices; never Table 1's 0-3) and print the table.

Every cell is contingency-eval's evaluation of the controller ``time_margin`` on the same
episodes (the packaged scenario, mixed traffic). The choice puts safety first: the fewest
collisions, then the highest success rate, then the highest average score (over successful
episodes only), then the larger margin.

    .venv/bin/python scripts/tune_time_margin.py            # 4 seeds x 200 episodes per cell
    .venv/bin/python scripts/tune_time_margin.py --json docs/results/sweeps/time_margin.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from contingency_ros.baselines import TIME_MARGIN, TimeMarginParams  # noqa: E402
from contingency_ros.evaluation import EvalSpec, evaluate  # noqa: E402
from contingency_ros.scenario import load_scenario  # noqa: E402

VALIDATION_SEEDS = (10, 11, 12, 13)
TABLE1_SEEDS = (0, 1, 2, 3)
MARGINS_S = (0.05, 0.1, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0)
COMFORT_DECELS_MPS2 = (1.0, 2.0, 3.0, 4.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(VALIDATION_SEEDS))
    ap.add_argument("--configs", type=int, default=200)
    ap.add_argument("--margins", type=float, nargs="+", default=list(MARGINS_S))
    ap.add_argument("--decels", type=float, nargs="+", default=list(COMFORT_DECELS_MPS2))
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if set(args.seeds) & set(TABLE1_SEEDS):
        ap.error(f"seeds {sorted(set(args.seeds) & set(TABLE1_SEEDS))} are Table 1's "
                 "evaluation seeds: tune on validation seeds (default 10-13)")
    scenario = load_scenario(None)
    rows = []
    for margin, decel in itertools.product(args.margins, args.decels):
        params = TimeMarginParams(margin, decel)
        spec = EvalSpec(scenario, REPO / "models", tuple(args.seeds), args.configs,
                        (TIME_MARGIN,), time_margin=params)
        e = evaluate(spec, jobs=args.jobs)["controllers"][TIME_MARGIN]
        rows.append({"margin_s": margin, "comfort_decel_mps2": decel,
                     "success_rate": e["success_rate"], "collision_rate": e["collision_rate"],
                     "timeout_rate": e["timeout_rate"], "avg_score": e["avg_score"],
                     "avg_decisions": e["avg_decisions"]})
    best = max(rows, key=lambda r: (-r["collision_rate"], r["success_rate"],
                                    -1e9 if r["avg_score"] is None else r["avg_score"],
                                    r["margin_s"]))
    print(f"time_margin sweep: seeds {' '.join(map(str, args.seeds))} x {args.configs} "
          "configurations per cell (packaged scenario, mixed traffic)\n")
    print("| margin_s | comfort_decel_mps2 | success | collisions | timeouts | avg score "
          "| avg decisions |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        mark = " **(chosen)**" if r is best else ""
        score = "n/a" if r["avg_score"] is None else f"{r['avg_score']:.3f}"
        print(f"| {r['margin_s']:g} | {r['comfort_decel_mps2']:g} | {r['success_rate']:.4f}"
              f"{mark} | {r['collision_rate']:.4f} | {r['timeout_rate']:.4f} | {score} | "
              f"{r['avg_decisions']:.1f} |")
    default = TimeMarginParams()
    print(f"\nchosen: margin_s={best['margin_s']:g}, comfort_decel_mps2="
          f"{best['comfort_decel_mps2']:g} (the defaults now: margin_s={default.margin_s:g}, "
          f"comfort_decel_mps2={default.comfort_decel_mps2:g})")
    out = {"seeds": args.seeds, "configs": args.configs, "rows": rows,
           "chosen": {"margin_s": best["margin_s"],
                      "comfort_decel_mps2": best["comfort_decel_mps2"]}}
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out["chosen"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
