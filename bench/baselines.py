"""Success against compute: the baselines and H-control on the same episodes, one process.

Rows (every one contingency-eval's controller on the packaged scenario, mixed traffic):

* ``time_margin``: the gap-acceptance rule with its defaults (chosen on validation seeds
  10-13 by scripts/tune_time_margin.py).
* ``pomcp`` at budgets of --pomcp-sims simulations per decision (pomdp-py's POMCP, pi*
  rollouts). Budgets in simulations, not seconds: on a shared machine a time budget buys
  fewer simulations the busier it is, a simulation count is the same search everywhere. The
  default largest, 400, took 0.28 s of CPU per decision at the median in the run of
  docs/baselines.md (about 1 ms per simulation).
* ``hcontrol_rbinit`` (H-control + init.: pi*, pi1 + init.) and ``hcontrol_rbinit_pi1_pi2``
  (pi*, pi1 + init., pi2 + init.; formerly ``hcontrol_rbinit2``, the name --redraw still reads
  in an older --json) at planner sample counts M in --samples.

Episodes: configurations 0..n-1 of each seed in --seeds (an episode depends on (seed, index)
only, so a row with fewer configurations drives a prefix of the others' episodes). The POMCP
rows cost the most and run on fewer configurations (--pomcp-configs, one per budget); every
row states its episodes, and a POMCP row also gives H-control + init. (pi*, pi1, pi2) at the
scenario's M on exactly its episodes, for a like-for-like comparison.

Decision time: each decision's wall time and this process's CPU time in it (perception
excluded, estimator included), one process, one thread. The machine is shared: the wall time
includes waiting for a core, the CPU time does not, and the CPU p50 is the figure's x. The
JSON records the load average before and after.

Prints a Markdown table and a final JSON line; writes the JSON (--json) and the figure
(--figure, success against p50 decision time, log x).

    .venv/bin/python bench/baselines.py                    # the defaults: about 15 min
    .venv/bin/python bench/baselines.py --configs 5 --pomcp-configs 3 3 3 --json /tmp/b.json \
        --figure /tmp/b.png
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import platform
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from contingency_ros.baselines import POMCP, TIME_MARGIN, PomcpParams  # noqa: E402
from contingency_ros.episodes import EpisodeResult  # noqa: E402
from contingency_ros.evaluation import (  # noqa: E402
    HCONTROL_RBINIT_PI2,
    EvalSpec,
    canonical_result,
    evaluate_run,
)
from contingency_ros.scenario import ScenarioError, load_scenario  # noqa: E402
from contingency_ros.worlds.base import WORLDS  # noqa: E402

HCONTROL_RBINIT = "hcontrol_rbinit"
REFERENCE = HCONTROL_RBINIT_PI2      # at the scenario's M, on each POMCP row's episodes


@dataclass(frozen=True)
class Row:
    label: str
    controller: str
    configs: int
    samples: int | None = None
    pomcp: PomcpParams | None = None


def summary(results: list[EpisodeResult]) -> dict[str, Any]:
    n = len(results)
    wins = [r.score for r in results if r.success]
    times_ms = [1e3 * t for r in results for t in r.decision_s]
    cpu_ms = [1e3 * t for r in results for t in r.decision_cpu_s]
    return {
        "episodes": n,
        "success_rate": len(wins) / n,
        "collision_rate": sum(r.collided for r in results) / n,
        "timeout_rate": sum(not r.success and not r.collided for r in results) / n,
        "avg_score": float(np.mean(wins)) if wins else None,
        "decision_ms_p50": float(np.percentile(times_ms, 50)),
        "decision_ms_p99": float(np.percentile(times_ms, 99)),
        "decision_cpu_ms_p50": float(np.percentile(cpu_ms, 50)),
        "decision_cpu_ms_p99": float(np.percentile(cpu_ms, 99)),
        "decisions": len(times_ms),
    }


def run_row(row: Row, seeds: tuple[int, ...], base: EvalSpec,
            ) -> dict[int, list[EpisodeResult]]:
    spec = replace(base, configs=row.configs, controllers=(row.controller,),
                   samples=row.samples, pomcp=row.pomcp or base.pomcp)
    return {s: evaluate_run(spec, s)[row.controller] for s in seeds}


def _repository_path(path: Path) -> str:
    """``path`` relative to the repository when inside it (results files name no machine's
    folders), else as given."""
    try:
        return str(path.resolve().relative_to(REPO.resolve()))
    except ValueError:
        return str(path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1],
                    help="evaluation seeds (default 0 1: the first two of Table 1's runs; "
                         "nothing here is tuned on them)")
    ap.add_argument("--configs", type=int, default=100,
                    help="configurations per seed for the rule and H-control (default 100)")
    ap.add_argument("--samples", type=int, nargs="+", default=[50, 200, 1000],
                    help="planner M for the H-control rows (default 50 200 1000)")
    ap.add_argument("--pomcp-sims", type=int, nargs="+", default=[30, 100, 400],
                    help="POMCP simulations per decision (default 30 100 400)")
    ap.add_argument("--pomcp-configs", type=int, nargs="+", default=[40, 15, 8],
                    help="configurations per seed for each POMCP budget (default 40 15 8)")
    ap.add_argument("--world", choices=WORLDS, default="packaged",
                    help="the world the episodes drive in (default packaged; sumo: Eclipse "
                         "SUMO's drivers, the sumo extra), the planner's model staying the "
                         "packaged scenario, as contingency-eval --world")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="FIELD=VALUE",
                    help="change the scenario of the world and the model (as contingency-eval "
                         "--set), e.g. perception.speed_noise_std_mps=0.5: then --json and "
                         "--figure are required")
    ap.add_argument("--models", type=Path, default=REPO / "models")
    ap.add_argument("--json", type=Path, help="default docs/results/baselines.json "
                    "(--world sumo: baselines_sumo.json)")
    ap.add_argument("--figure", type=Path, help="default docs/img/baselines.png "
                    "(--world sumo: baselines_sumo.png)")
    ap.add_argument("--redraw", action="store_true",
                    help="only draw --figure again from the rows of an existing --json")
    args = ap.parse_args()
    if args.overrides and not (args.json and args.figure):
        ap.error("--set changes the scenario: name the results with --json and --figure")
    try:
        scenario = load_scenario(None, args.overrides)
    except ScenarioError as exc:
        ap.error(str(exc))
    suffix = "" if args.world == "packaged" else f"_{args.world}"
    args.json = args.json or REPO / "docs" / "results" / f"baselines{suffix}.json"
    args.figure = args.figure or REPO / "docs" / "img" / f"baselines{suffix}.png"
    if args.redraw:
        saved = canonical_result(json.loads(args.json.read_text()))
        draw(saved["rows"], args.figure, saved.get("world", "packaged"),
             saved.get("overrides", []))
        return 0
    if len(args.pomcp_configs) != len(args.pomcp_sims):
        ap.error("give one --pomcp-configs per --pomcp-sims")
    if min(args.pomcp_sims) < 1 or min(args.pomcp_configs) < 1 or args.configs < 1:
        ap.error("budgets and configuration counts must be positive")
    seeds = tuple(args.seeds)
    base = EvalSpec(scenario, args.models, seeds, args.configs, world=args.world,
                    allow_other_scenario=bool(args.overrides))
    default_m = base.scenario.planner.samples
    rows = [Row("time margin (rule)", TIME_MARGIN, args.configs)]
    rows += [Row(f"POMCP {k} sims/decision", POMCP, n, pomcp=PomcpParams(num_sims=k))
             for k, n in zip(args.pomcp_sims, args.pomcp_configs, strict=True)]
    rows += [Row(f"H-control + init. (π*, π1) M={m}", HCONTROL_RBINIT, args.configs, m)
             for m in args.samples]
    rows += [Row(f"H-control + init. (π*, π1, π2) M={m}", HCONTROL_RBINIT_PI2, args.configs, m)
             for m in args.samples]
    if default_m not in args.samples:
        rows.append(Row(f"H-control + init. (π*, π1, π2) M={default_m}", HCONTROL_RBINIT_PI2,
                        args.configs, default_m))
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    per_row: list[tuple[Row, dict[int, list[EpisodeResult]], float]] = []
    for row in rows:
        t = time.perf_counter()
        out = run_row(row, seeds, base)
        per_row.append((row, out, time.perf_counter() - t))
        print(f"  {row.label}: {time.perf_counter() - t:.0f} s", file=sys.stderr, flush=True)
    reference = next(out for row, out, _ in per_row
                     if row.controller == REFERENCE and row.samples == default_m)
    entries = []
    for row, out, wall in per_row:
        e = {"label": row.label, "controller": row.controller, "samples": row.samples,
             "pomcp_sims": None if row.pomcp is None else row.pomcp.num_sims,
             "configs_per_seed": row.configs, "wall_s": round(wall, 1),
             **summary([r for s in seeds for r in out[s]])}
        if row.controller == POMCP:
            ref = [r for s in seeds for r in reference[s][:row.configs]]
            e["reference_success_rate"] = summary(ref)["success_rate"]
        entries.append(e)
    print(f"Success against compute in the {args.world} world: seeds "
          f"{' '.join(map(str, seeds))}; rule and H-control "
          f"rows {args.configs} configurations per seed ({args.configs * len(seeds)} "
          "episodes); POMCP rows fewer, as the episodes column says (their episodes are the "
          "first configurations of the same seeds). Decision time per decision, one process "
          f"({platform.machine()}, {os.cpu_count()} cores, shared; load average "
          f"{load_before[0]:.1f} before, {os.getloadavg()[0]:.1f} after): CPU time, and wall "
          "time (which includes waiting for a core).\n")
    print("| Controller | Episodes | Success | Collisions | Timeouts | Avg score | "
          "CPU ms p50 | CPU ms p99 | wall ms p50 | wall ms p99 | H-control + init. "
          f"(π*, π1, π2), M={default_m}, same episodes |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for e in entries:
        score = "n/a" if e["avg_score"] is None else f"{e['avg_score']:.3f}"
        same = f"{e['reference_success_rate']:.3f}" if "reference_success_rate" in e else "—"
        print(f"| {e['label']} | {e['episodes']} | {e['success_rate']:.3f} | "
              f"{e['collision_rate']:.3f} | {e['timeout_rate']:.3f} | {score} | "
              f"{e['decision_cpu_ms_p50']:.2f} | {e['decision_cpu_ms_p99']:.2f} | "
              f"{e['decision_ms_p50']:.2f} | {e['decision_ms_p99']:.2f} | {same} |")
    result = {"world": args.world, "overrides": list(args.overrides), "seeds": list(seeds),
              "configs_per_seed": args.configs,
              "scenario_sha256": base.scenario.digest(), "models": _repository_path(args.models),
              "elapsed_s": round(time.perf_counter() - t0, 1),
              "load_average_before_after": [round(load_before[0], 2),
                                            round(os.getloadavg()[0], 2)],
              "rows": entries}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    draw(entries, args.figure, args.world, args.overrides)
    print(f"\nwrote {args.json} and {args.figure}")
    print(json.dumps({"elapsed_s": result["elapsed_s"],
                      **{e["label"]: [e["success_rate"], round(e["decision_cpu_ms_p50"], 3)]
                         for e in entries}}, ensure_ascii=False))
    return 0


def draw(entries: list[dict[str, Any]], path: Path, world: str,
         overrides: list[str] | None = None) -> None:
    """Success rate against p50 CPU time per decision (log x), one series per family."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    families = [(TIME_MARGIN, "time margin (rule)", "s"), (POMCP, "POMCP (sims budget)", "o"),
                (HCONTROL_RBINIT, "H-control + init. (π*, π1), M", "^"),
                (HCONTROL_RBINIT_PI2, "H-control + init. (π*, π1, π2), M", "v")]
    for controller, name, marker in families:
        es = [e for e in entries if e["controller"] == controller]
        if not es:
            continue
        x = [e["decision_cpu_ms_p50"] for e in es]
        y = [e["success_rate"] for e in es]
        ax.plot(x, y, marker=marker, label=name)
        for j, (e, xi, yi) in enumerate(zip(es, x, y, strict=True)):
            if controller == POMCP:
                tag, offset = f"{e['pomcp_sims']} sims, n={e['episodes']}", (-20, 8 - 18 * (j % 2))
            elif e["samples"] is not None:
                # The M of one family sit almost on one point: stacked labels.
                side = 6 if controller == HCONTROL_RBINIT_PI2 else -60
                tag, offset = f"M={e['samples']}", (side, -12 - 9 * j)
            else:
                tag, offset = "", (0, 0)
            if tag:
                ax.annotate(tag, (xi, yi), textcoords="offset points", xytext=offset,
                            fontsize=7, color=ax.lines[-1].get_color())
    ax.set_xscale("log")
    ax.margins(x=0.08, y=0.12)
    ax.set_xlabel("CPU time per decision, p50 [ms] (log)")
    ax.set_ylabel("success rate")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    changed = f", {', '.join(overrides)}" if overrides else ""
    ax.set_title(f"Success against compute ({world} world{changed}; same episodes; POMCP rows "
                 "on a prefix, n episodes)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
