"""Renders the results tables of docs/results.md and docs/deviations.md from the JSON files
contingency-eval wrote (docs/results/*.json, each an evaluation of every training run of
models/runs with ``--runs``), so that no figure there is typed by hand.

Each table sits between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` and is replaced by its
rendering; everything outside the markers is left alone (and holds no measured figure:
test/test_results_docs.py checks both).

    .venv/bin/python scripts/render_results.py            # rewrite the tables in place
    .venv/bin/python scripts/render_results.py --check    # exit 1 if a table differs
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from contingency_ros.evaluation import (
    CONTROLLERS,
    HCONTROL_RBINIT_PI2,
    LABELS,
    PAPER_TABLE1,
    PI2_RBINIT,
    PRIVILEGED,
    SUMO_DRIVER,
    TIME_MARGIN,
    canonical_controller,
    canonical_result,
)
from contingency_ros.scenario import load_scenario, parse_overrides
from contingency_ros.world_conditions import (
    SENSING_CONDITIONS,
    SUMO_CONDITION,
    WORLD_CONDITIONS,
    WorldCondition,
)

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
DOCS = (ROOT / "docs" / "results.md", ROOT / "docs" / "deviations.md")

SHORT = {"pi_star": "π*", "pi1": "π1", "pi1_rbinit": "π1 + init.", "hcontrol": "H-control",
         "hcontrol_rbinit": "H-control + init. (pair)",
         PRIVILEGED: "H-control + init. (pair), privileged",
         PI2_RBINIT: "π2 + init.", HCONTROL_RBINIT_PI2: "H-control + init., π1 and π2",
         SUMO_DRIVER: "SUMO's own driver", TIME_MARGIN: "time-margin rule"}
SINGLE = ("pi_star", "pi1", "pi1_rbinit", PI2_RBINIT)
H = "hcontrol_rbinit"       # the paper's pair (pi*, pi1 + init.): what the variants change
PROJECT = HCONTROL_RBINIT_PI2   # the project's H-control + init.: both contingency policies
DEPLOYABLE = (*CONTROLLERS, PI2_RBINIT, HCONTROL_RBINIT_PI2)  # all but the privileged ablation
# The world tables also hold the time-margin baseline where scripts/evaluate_worlds.py
# --controllers time_margin wrote it into <group>_time_margin (on the same episodes: their
# digests are checked).
WORLD_DEPLOYABLE = (*DEPLOYABLE, TIME_MARGIN)
WORLD_GROUPS: dict[str, tuple[WorldCondition, ...]] = {"worlds": WORLD_CONDITIONS,
                                                        "sensing": SENSING_CONDITIONS}
# The sensing targets hold for ranges of 30-60 m and the occluded corner.
SENSING_TARGET_MIN_RANGE_M = 30.0

# Generalisation conditions: (JSON file, what changes).
CONDITIONS = (
    ("table1", "none (Table 1)"),
    ("speed_noise_0.25", "speed noise σ_v = 0.25 m/s"),
    ("speed_noise_0.5", "speed noise σ_v = 0.5 m/s"),
    ("speed_noise_1.0", "speed noise σ_v = 1.0 m/s"),
    ("position_noise_0.5", "position noise σ_d = 0.5 m"),
    ("position_noise_1.0", "position noise σ_d = 1.0 m"),
    ("more_targets", "12 targets (trained with 8)"),
    ("faster_targets", "faster targets, 10–12 m/s (trained 8–10)"),
    ("slower_targets", "slower targets, 6–8 m/s"),
)

# Where the project departs from the paper: (what, the paper, the project, why, JSON of the
# variant that undoes it, or None where no evaluation isolates it[, JSON of the project's
# defaults under the same condition; default table1]).
DEVIATIONS = (
    ("Contingency policies", "one, π1 (learned without and with replay-buffer init.)",
     "a second with init., π2 + init., penalised against the nearer of π* and π1 + init. and "
     "learned after it; H-control + init. plans with π*, π1 + init. and π2 + init.",
     "the pair's failures on the validation seeds are episodes that both of its policies drive "
     "into unsafe states; a third policy pushed away from both covers some of them",
     "second_contingency"),
    ("Equally safe policies", "the first of Π, π* (Algorithm 2's argmin)",
     "the one that clears the conflict zone soonest (`planner.break_ties_by_progress`)",
     "with exact models both policies are often certain to be safe; π* then keeps driving "
     "into states where only π1 can still stop", "ties_to_pi_star"),
    ("Belief p(μ|τ)", "the ε_v consistency filter, uniform over the consistent behaviours",
     "Bayes with the sensor model, robust (`belief.update: likelihood`)",
     "under sensor noise the filter eliminates the true behaviour", "consistency"),
    ("Belief p(μ|τ), speed noise σ_v = 0.5 m/s", "as above", "as above", "as above",
     "speed_noise_0.5_consistency", "speed_noise_0.5"),
    ("Planner inputs", "the simulator's state (desired speeds known)",
     "perception only: positions and speeds, desired speeds estimated",
     "a vehicle knows no other driver's desired speed", "privileged"),
    ("Checkpoint", "the final weights",
     "the best checkpoint by the learner's own objective on held-out all-aggressive episodes",
     "a run's final weights can be one of its worse checkpoints", "final_weights"),
    ("φ for the trajectory metric", "the ego speed over the whole episode",
     "the ego speed over the approach only (`--penalty-phase approach`)",
     "after the turn every policy drives alike; counting it dilutes the difference that makes "
     "a contingency", "penalty_phase_episode"),
    ("Discount of the contingency learners", "one γ for every learner",
     "γ = 0.99 for π1 (π* 0.95; `--contingency-gamma`)",
     "R_pen arrives only at an episode's end; a short horizon lets π1 escape it by not "
     "finishing", "single_gamma"),
    ("Collision-interval margin", "none",
     f"widened by {load_scenario().planner.uncertainty_margin_sigmas:g}σ of the estimated "
     "position (`planner.uncertainty_margin_sigmas`)",
     "position noise; no effect with exact perception", None),
    ("Training schedule", "learners alternate whole episodes",
     "learners alternate batched decisions of 16 environments each",
     "speed (vectorised simulator); the alternation is kept, at the decision level", None),
)

# Deviations measured within the defaults' own evaluation: the row with the paper's choice, the
# project's row it is compared with, and the name shown as its source.
ROWS_OF_TABLE1 = {"privileged": (PRIVILEGED, H, "privileged"),
                  "second_contingency": (H, PROJECT, "table1")}


def load(name: str) -> dict[str, Any]:
    path = RESULTS / f"{name}.json"
    try:
        # files written before a controller's rename keep its former name (hcontrol_rbinit2)
        return dict(canonical_result(json.loads(path.read_text())))
    except (OSError, ValueError) as exc:
        raise SystemExit(f"render_results: cannot read {path}: {exc}") from None


def exists(name: str) -> bool:
    return (RESULTS / f"{name}.json").is_file()


def f3(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def pm(stat: dict[str, Any]) -> str:
    if stat["mean"] is None:
        return "n/a"
    return f3(stat["mean"]) if stat["ci95"] is None else f"{stat['mean']:.3f} ± {stat['ci95']:.3f}"


def mean_of(result: dict[str, Any], c: str, key: str = "success_rate") -> float | None:
    return result["aggregate"][c][key]["mean"]


def _mean(values: list[Any]) -> float:
    return sum(values) / len(values)


def per_run(result: dict[str, Any], c: str, key: str = "success_rate") -> list[Any]:
    return [r["controllers"][c][key] for r in result["runs"].values()]


def footer(name: str, result: dict[str, Any]) -> str:
    seeds = ", ".join(map(str, result["seeds"]))
    n = result["configs"] * len(result["seeds"])
    return (f"{len(result['runs'])} training runs (seeds "
            f"{', '.join(map(str, result['training_seeds']))}), each on the same {n} episodes "
            f"(evaluation seeds {seeds} × {result['configs']} configurations); mean ± 95 % "
            f"confidence interval over runs; `docs/results/{name}.json`.")


def table1(name: str) -> str:
    result = load(name)
    agg = result["aggregate"]
    rows = ["| Controller | Success rate | Average score | Paper: success | Paper: score |",
            "|---|---|---|---|---|"]
    controllers = [c for c in agg if c in LABELS]
    best = max(agg[c]["success_rate"]["mean"] for c in controllers)
    for c in controllers:
        paper = PAPER_TABLE1.get(c)
        success = pm(agg[c]["success_rate"])
        if agg[c]["success_rate"]["mean"] == best:
            success = f"**{success}**"
        rows.append(f"| {LABELS[c]} | {success} | {pm(agg[c]['avg_score'])} | "
                    f"{'—' if paper is None else f3(paper[0])} | "
                    f"{'—' if paper is None else f3(paper[1])} |")
    rows += ["", footer(name, result)]
    return "\n".join(rows)


def table1_per_run(name: str) -> str:
    result = load(name)
    runs = list(result["runs"])
    controllers = [c for c in result["aggregate"] if c in LABELS]
    head = "| " + " | ".join(runs) + " |"
    rule = "|---" * (len(runs) + 1) + "|"
    rows = ["| Success rate | " + head[2:], rule]
    for c in controllers:
        rows.append(f"| {SHORT[c]} | " + " | ".join(f3(x) for x in per_run(result, c)) + " |")
    star = [r["pi_star_training_distribution"]["success_rate"] for r in result["runs"].values()]
    rows.append("| π* on its training distribution | " + " | ".join(f3(x) for x in star) + " |")
    rows += ["", "| Average score | " + head[2:], rule]
    for c in controllers:
        rows.append(f"| {SHORT[c]} | " + " | ".join(f3(x) for x in per_run(result, c,
                                                                          "avg_score")) + " |")
    return "\n".join(rows)


def failures(name: str) -> str:
    result = load(name)
    rows = ["| Controller | collisions | timeouts | decisions / episode | π*'s share of "
            "decisions | switches / episode |", "|---|---|---|---|---|---|"]

    def mean(c: str, key: str) -> str:
        xs = [r["controllers"][c].get(key) for r in result["runs"].values()]
        if any(x is None for x in xs):
            return "–"
        return f"{sum(xs) / len(xs):.{1 if key == 'avg_decisions' else 3}f}"
    for c in [c for c in result["aggregate"] if c in LABELS]:
        rows.append(f"| {SHORT[c]} | {mean(c, 'collision_rate')} | {mean(c, 'timeout_rate')} | "
                    f"{mean(c, 'avg_decisions')} | {mean(c, 'share_of_decisions_by_pi_star')} | "
                    f"{mean(c, 'policy_switches_per_episode')} |")
    rows += ["", "Means over the runs."]
    return "\n".join(rows)


def safest_single(result: dict[str, Any], run: str) -> tuple[str, float]:
    e = result["runs"][run]["controllers"]
    c = max((k for k in SINGLE if k in e), key=lambda k: e[k]["success_rate"])
    return c, e[c]["success_rate"]


def targets(name: str) -> str:
    """Table 1's targets, each against its figure, for H-control + init. with both contingency
    policies and with the paper's pair."""
    result = load(name)
    rows = ["| target | measured | met? |", "|---|---|---|"]

    def yes(ok: bool) -> str:
        return "yes" if ok else "**no**"
    for h in (PROJECT, H):
        for run, r in result["runs"].items():
            v = r["controllers"][h]["success_rate"]
            c, s = safest_single(result, run)
            rows.append(f"| {SHORT[h]}, {run}: ≥ 0.99, and at least as safe as the run's safest "
                        f"single policy | {f3(v)} ({SHORT[c]}: {f3(s)}) | "
                        f"{yes(v >= 0.99 and v >= s)} |")
        m = mean_of(result, h) or 0.0
        rows.append(f"| {SHORT[h]}, mean over runs: ≥ 0.995 | "
                    f"{pm(result['aggregate'][h]['success_rate'])} | {yes(m >= 0.995)} |")
        star, hs = mean_of(result, "pi_star", "avg_score"), mean_of(result, h, "avg_score")
        gap = None if star is None or hs is None else star - hs
        rows.append(f"| {SHORT[h]}, mean over runs: average score at most 0.1 below π*'s | "
                    f"{f3(hs)} against {f3(star)}: {f3(gap)} | "
                    f"{yes(gap is not None and gap <= 0.1)} |")
    return "\n".join(rows)


def generalisation(_: str) -> str:
    order = (*DEPLOYABLE, PRIVILEGED)
    rows = [f"| condition | {' | '.join(SHORT[c] for c in order)} | the safest | "
            f"{SHORT[PROJECT]} at least as safe as every single policy |",
            "|---|" + "---|" * len(order) + "---|---|"]
    for name, what in CONDITIONS:
        result = load(name)
        cells, safest, _best = _world_row(result, order, DEPLOYABLE)
        runs_ok = sum(1 for run in result["runs"]
                      if result["runs"][run]["controllers"][PROJECT]["success_rate"]
                      >= safest_single(result, run)[1])
        rows.append(f"| {what} | " + " | ".join(cells) + f" | {safest} | in {runs_ok} of "
                    f"{len(result['runs'])} runs |")
    return "\n".join(rows)


def scores(_: str) -> str:
    rows = [f"| condition | π* score | {SHORT[PROJECT]} score | gap (π* − {SHORT[PROJECT]}) "
            f"| {SHORT[H]} score | privileged score |",
            "|---|---|---|---|---|---|"]
    for name, what in CONDITIONS:
        result = load(name)
        star, hc = mean_of(result, "pi_star", "avg_score"), mean_of(result, PROJECT, "avg_score")
        gap = None if star is None or hc is None else star - hc
        priv = (mean_of(result, PRIVILEGED, "avg_score") if PRIVILEGED in result["aggregate"]
                else None)
        rows.append(f"| {what} | {f3(star)} | {f3(hc)} | {f3(gap)} | "
                    f"{f3(mean_of(result, H, 'avg_score'))} | {f3(priv)} |")
    rows += ["", "Means over the runs; the average score is over successful episodes."]
    return "\n".join(rows)


def paper_literal(_: str) -> str:
    rows = ["| setting | H-control + init. success | its score | π1 + init. success | π* success "
            "| H-control + init. the safest in every run? |", "|---|---|---|---|---|---|"]
    for name, h, what in (
            ("table1", PROJECT, "the project's defaults (two contingency policies)"),
            ("table1", H, "the project's defaults, the paper's pair (π*, π1 + init.)"),
            ("paper_literal", H, "paper-literal (`--paper-literal`, trained and evaluated)")):
        if not exists(name):
            continue
        r = load(name)
        agg = r["aggregate"]
        every = all(r["runs"][run]["controllers"][h]["success_rate"]
                    >= safest_single(r, run)[1] for run in r["runs"])
        rows.append(f"| {what} | {pm(agg[h]['success_rate'])} | {pm(agg[h]['avg_score'])} | "
                    f"{pm(agg['pi1_rbinit']['success_rate'])} | "
                    f"{pm(agg['pi_star']['success_rate'])} | {'yes' if every else 'no'} |")
    return "\n".join(rows)


def subset_mean(result: dict[str, Any], c: str, key: str, runs: list[str]) -> float | None:
    xs = [result["runs"][r]["controllers"][c][key] for r in runs]
    return None if any(x is None for x in xs) else sum(xs) / len(xs)


def deviations(_: str) -> str:
    table1 = load("table1")
    rows = ["| | the paper | the project | why | H-control + init. with the paper's choice "
            "(success, score) | change from the project's, same runs |",
            "|---|---|---|---|---|---|"]
    for what, paper, ours, why, variant, *against in DEVIATIONS:
        base = load(against[0]) if against else table1
        if variant is None or not (variant in ROWS_OF_TABLE1 or exists(variant)):
            effect, delta = "not isolated", "–"
        else:
            r, (c, baseline, source) = ((base, ROWS_OF_TABLE1[variant]) if variant in
                                        ROWS_OF_TABLE1 else (load(variant), (H, H, variant)))
            runs = list(r["runs"])
            s, v = mean_of(r, c), mean_of(r, c, "avg_score")
            s0, v0 = (subset_mean(base, baseline, "success_rate", runs),
                      subset_mean(base, baseline, "avg_score", runs))
            effect = (f"{pm(r['aggregate'][c]['success_rate'])}, {f3(v)} "
                      f"({len(runs)} runs, `{source}`)")
            delta = ("n/a" if s is None or v is None or s0 is None or v0 is None
                     else f"{s - s0:+.3f} success, {v - v0:+.3f} score")
        rows.append(f"| {what} | {paper} | {ours} | {why} | {effect} | {delta} |")
    rows += ["", "Each variant changes one choice back to the paper's, everything else as the "
             "project's defaults; the change is against the project's defaults on the same "
             "training runs and the same episodes (Table 1's, exact perception unless the row "
             "says otherwise). Its JSON is "
             "`docs/results/<variant>.json`; `privileged` is the ablation row of Table 1 (the "
             "planner given the truth). The first row compares the paper's pair with "
             f"{SHORT[PROJECT]}; every other row is measured on the pair (π*, π1 + init.), the "
             "controller the paper's choices are about, and its variants train no π2."]
    return "\n".join(rows)


def selection(_: str) -> str:
    rows = ["| weights | " + " | ".join(SHORT[c] for c in DEPLOYABLE) + " |",
            "|---" * (len(DEPLOYABLE) + 1) + "|"]
    for name, what in (("table1", "selected checkpoints (shipped)"),
                       ("final_weights", "final weights")):
        if not exists(name):
            continue
        agg = load(name)["aggregate"]
        rows.append(f"| {what} | " + " | ".join(pm(agg[c]["success_rate"]) for c in DEPLOYABLE
                                                if c in agg) + " |")
    rows += ["", "Success rates on Table 1's episodes; `table1.json`, `final_weights.json`."]
    return "\n".join(rows)


def _world_row(result: dict[str, Any], order: tuple[str, ...],
               counted: tuple[str, ...] | None = None) -> tuple[list[str], str, float]:
    """A condition's success cells over ``order`` (the safest of ``counted``, default all of
    ``order``, in bold), the safest's names and the best mean among ``counted``."""
    agg = result["aggregate"]
    deployable = {c: agg[c]["success_rate"]["mean"] for c in (counted or order) if c in agg}
    best = max(deployable.values())
    cells = []
    for c in order:
        if c not in agg:
            cells.append("–")
            continue
        text = pm(agg[c]["success_rate"])
        cells.append(f"**{text}**" if deployable.get(c) == best else text)
    safest = ", ".join(SHORT[c] for c, v in deployable.items() if v == best)
    return cells, safest, best


def load_world(name: str, group: str = "worlds") -> dict[str, Any]:
    """A condition's results from ``group``, with the baseline's from ``<group>_time_margin``
    merged in where that file exists (it must have driven the same initial states in every
    run)."""
    result = load(f"{group}/{name}")
    baselines = f"{group}_time_margin"
    if not exists(f"{baselines}/{name}"):
        return result
    extra = load(f"{baselines}/{name}")
    for run, r in extra["runs"].items():
        ours = result["runs"][run]["controllers"]
        want = ours[PROJECT].get("initial_states_sha256")
        for c, entry in r["controllers"].items():
            if want is not None and entry.get("initial_states_sha256") != want:
                raise SystemExit(f"render_results: {baselines}/{name}.json, {run}, {c}: "
                                 "not the episodes of the world's table; evaluate it again")
            ours[c] = entry
    result["aggregate"].update({c: v for c, v in extra["aggregate"].items()
                                if c in WORLD_DEPLOYABLE})
    return result


def worlds(_: str) -> str:
    """The world-only conditions: success of every deployable controller, the safest, and the
    targets (the project's H-control the safest, at >= 0.98 mean)."""
    rows = [f"| world (the model stays the packaged scenario) | "
            f"{' | '.join(SHORT[c] for c in WORLD_DEPLOYABLE)} | the safest | target: "
            f"{SHORT[PROJECT]} the safest and ≥ 0.98 |",
            "|---|" + "---|" * len(WORLD_DEPLOYABLE) + "---|---|"]
    for c in WORLD_CONDITIONS:
        result = load_world(c.name)
        cells, safest, best = _world_row(result, WORLD_DEPLOYABLE)
        mine = result["aggregate"][PROJECT]["success_rate"]["mean"]
        met = mine == best and mine >= 0.98
        rows.append(f"| {c.label} | " + " | ".join(cells) + f" | {safest} | "
                    f"{'yes' if met else '**no**'} |")
    rows += ["", footer("worlds/<condition>", load(f"worlds/{WORLD_CONDITIONS[0].name}"))]
    return "\n".join(rows)


def _safest_in_every_run(result: dict[str, Any]) -> list[str]:
    """The runs in which some deployable controller succeeds more often than the project's."""
    beaten = []
    for run, r in result["runs"].items():
        e = r["controllers"]
        mine = e[PROJECT]["success_rate"]
        if any(e[c]["success_rate"] > mine for c in WORLD_DEPLOYABLE if c in e and c != PROJECT):
            beaten.append(run)
    return beaten


def sensing(_: str) -> str:
    """Sensing ranges and the occluded corner, with their targets: the project's H-control the
    safest deployable controller in every run, >= 0.98 mean and >= 0.97 in every run, for
    ranges of 30-60 m and the occluded corner."""
    rows = [f"| what the sensors cannot see (the model is not told) | "
            f"{' | '.join(SHORT[c] for c in WORLD_DEPLOYABLE)} | the safest | lowest run of "
            f"{SHORT[PROJECT]} | target: the safest in every run, ≥ 0.98 mean, ≥ 0.97 every "
            "run |", "|---|" + "---|" * len(WORLD_DEPLOYABLE) + "---|---|---|"]
    for c in SENSING_CONDITIONS:
        result = load_world(c.name, "sensing")
        cells, safest, _best = _world_row(result, WORLD_DEPLOYABLE)
        mine = result["aggregate"][PROJECT]["success_rate"]["mean"]
        runs = per_run(result, PROJECT)
        lowest = min(runs)
        r = parse_overrides(c.world_overrides).get("perception.sensing_range_m")
        if r is not None and r < SENSING_TARGET_MIN_RANGE_M:
            verdict = f"– (below {SENSING_TARGET_MIN_RANGE_M:g} m)"
        else:
            beaten = _safest_in_every_run(result)
            ok = not beaten and mine >= 0.98 and lowest >= 0.97
            verdict = "yes" if ok else "**no**" + (
                f" (not the safest in {', '.join(beaten)})" if beaten else "")
        rows.append(f"| {c.label} | " + " | ".join(cells) + f" | {safest} | {f3(lowest)} | "
                    f"{verdict} |")
    rows += ["", footer("sensing/<condition>", load(f"sensing/{SENSING_CONDITIONS[0].name}"))]
    return "\n".join(rows)


def sensing_failures(_: str) -> str:
    """How the project's H-control fails in each sensing condition: collisions and timeouts,
    the lowest and highest run."""
    rows = [f"| condition | {SHORT[PROJECT]}: collisions (lowest–highest run) | timeouts |",
            "|---|---|---|"]
    for c in SENSING_CONDITIONS:
        result = load_world(c.name, "sensing")
        cells = []
        for key in ("collision_rate", "timeout_rate"):
            v = per_run(result, PROJECT, key)
            cells.append(f"{f3(min(v))}–{f3(max(v))}")
        rows.append(f"| {c.name} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def worlds_per_run(group: str) -> str:
    """Per run: the project's H-control against the run's safest single policy."""
    conditions = WORLD_GROUPS[group]
    first = load(f"{group}/{conditions[0].name}")
    runs = list(first["runs"])
    rows = [f"| {'world' if group == 'worlds' else 'condition'} | {' | '.join(runs)} |",
            "|---" * (len(runs) + 1) + "|"]
    for c in conditions:
        result = load(f"{group}/{c.name}")
        cells = []
        for run in runs:
            v = result["runs"][run]["controllers"][PROJECT]["success_rate"]
            k, best = safest_single(result, run)
            cells.append(f"{f3(v)} ({SHORT[k]} {f3(best)})")
        rows.append(f"| {c.name} | " + " | ".join(cells) + " |")
    rows += ["", f"{SHORT[PROJECT]}'s success rate per run, and in brackets the run's safest "
             "single policy."]
    return "\n".join(rows)


def sumo(_: str) -> str:
    """The SUMO world: every deployable controller and SUMO's own driver, with the targets."""
    name = f"worlds/{SUMO_CONDITION.name}"
    result = load_world(SUMO_CONDITION.name)
    order = (*WORLD_DEPLOYABLE, SUMO_DRIVER)
    agg = result["aggregate"]
    rows = ["| Controller | Success rate | Average score | collisions | timeouts | per run |",
            "|---|---|---|---|---|---|"]
    _cells, safest, best = _world_row(result, order)
    for c in order:
        if c not in agg:
            continue
        text = pm(agg[c]["success_rate"])
        if agg[c]["success_rate"]["mean"] == best:
            text = f"**{text}**"
        rows.append(f"| {SHORT[c]} | {text} | {pm(agg[c]['avg_score'])} | "
                    f"{f3(_mean(per_run(result, c, 'collision_rate')))} | "
                    f"{f3(_mean(per_run(result, c, 'timeout_rate')))} | "
                    + ", ".join(f3(x) for x in per_run(result, c)) + " |")
    mine = agg[PROJECT]["success_rate"]
    worst = min(per_run(result, PROJECT))
    score, theirs = mean_of(result, PROJECT, "avg_score"), mean_of(result, SUMO_DRIVER,
                                                                    "avg_score")
    beaten = []          # runs where another controller is safer: "run (controller rate)"
    for run, r in result["runs"].items():
        ctl = r["controllers"]
        top = max((c for c in order if c in ctl), key=lambda c: ctl[c]["success_rate"])
        if ctl[top]["success_rate"] > ctl[PROJECT]["success_rate"]:
            beaten.append(f"{run} ({SHORT[top]} {f3(ctl[top]['success_rate'])})")
    measured = f"safest on the mean: {safest}" + (
        f"; not the safest in {', '.join(beaten)}" if beaten else "")
    rows += ["", "| target | measured | met? |", "|---|---|---|",
             f"| {SHORT[PROJECT]} the safest deployable controller in every run, "
             f"{SHORT[SUMO_DRIVER]} included | {measured} | "
             f"{'**no**' if beaten else 'yes'} |",
             f"| mean ≥ 0.99 | {pm(mine)} | {'yes' if mine['mean'] >= 0.99 else '**no**'} |",
             f"| ≥ 0.98 in every run | lowest {f3(worst)} | "
             f"{'yes' if worst >= 0.98 else '**no**'} |",
             f"| average score better than {SHORT[SUMO_DRIVER]}'s | {f3(score)} against "
             f"{f3(theirs)} | "
             f"{'yes' if score is not None and theirs is not None and score > theirs else '**no**'}"
             " |",
             "", footer(name, result) + f" Wall time of the evaluation: {result['elapsed_s']} s."]
    return "\n".join(rows)


def baselines(name: str) -> str:
    """bench/baselines.py: success against compute of the baselines and H-control on the same
    episodes (POMCP on fewer, as each row says), from ``docs/results/<name>.json``."""
    result = load(name)
    rows = ["| controller | episodes | success | collisions | timeouts | average score | "
            "CPU ms per decision p50 | p99 |", "|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        rows.append(f"| {r['label']} | {r['episodes']} | {f3(r['success_rate'])} | "
                    f"{f3(r['collision_rate'])} | {f3(r['timeout_rate'])} | "
                    f"{f3(r['avg_score'])} | {r['decision_cpu_ms_p50']:.2f} | "
                    f"{r['decision_cpu_ms_p99']:.2f} |")
    seeds = ", ".join(map(str, result["seeds"]))
    changed = result.get("overrides") or []
    scenario = (" with " + ", ".join(f"`{o}`" for o in changed) + " (the world and the model)"
                if changed else "")
    rows += ["", f"Evaluation seeds {seeds} × {result['configs_per_seed']} configurations"
             f"{scenario} "
             f"(POMCP on the first episodes of them, the count in its row), models "
             f"`{result['models']}`; `docs/results/{name}.json`, "
             f"{result['elapsed_s']} s of wall time (load average "
             f"{result['load_average_before_after'][0]} before the run)."]
    return "\n".join(rows)


BASELINE_BENCH_LIMIT_S = 20 * 60    # bench/baselines.py with its defaults, on this machine
P99_RATIO_TARGET = 100              # H-control's p99 at most 1/100 of POMCP's closest budget's
BENCH_DEFAULT_POMCP_CONFIGS = (40, 15, 8)   # bench/baselines.py --pomcp-configs default


def baselines_targets(name: str) -> str:
    """The baselines' targets, from the same rows: the project's H-control + init. at the
    scenario's M against POMCP at every budget (on POMCP's own episodes: its
    reference_success_rate) and against the rule; its p99 against the p99 of the POMCP budget
    whose success comes closest to H-control's on the same episodes (ties: the cheapest), from
    ``docs/results/<name>.json``."""
    result = load(name)
    m = load_scenario().planner.samples
    rows = result["rows"]
    mine = next(r for r in rows if canonical_controller(r["controller"]) == PROJECT
                and r["samples"] == m)
    rule = next(r for r in rows if r["controller"] == TIME_MARGIN)
    pomcp = [r for r in rows if r["controller"] == "pomcp"]
    as_safe = all(r["reference_success_rate"] >= r["success_rate"] for r in pomcp)
    closest = min(pomcp, key=lambda r: (abs(r["success_rate"] - r["reference_success_rate"]),
                                        r["decision_cpu_ms_p99"]))
    cpu_ratio = closest["decision_cpu_ms_p99"] / mine["decision_cpu_ms_p99"]
    wall_ratio = closest["decision_ms_p99"] / mine["decision_ms_p99"]
    pomcp_cells = "; ".join(f"{r['pomcp_sims']} sims ({r['episodes']} episodes): POMCP "
                            f"{f3(r['success_rate'])}, H-control "
                            f"{f3(r['reference_success_rate'])}" for r in pomcp)
    out = ["| target | measured | met? |", "|---|---|---|",
           f"| {SHORT[PROJECT]} (M = {m}) at least as safe as POMCP at every budget, on "
           f"POMCP's episodes | {pomcp_cells} | {'yes' if as_safe else '**no**'} |",
           f"| at least as safe as the rule | {f3(mine['success_rate'])} against "
           f"{f3(rule['success_rate'])} | "
           f"{'yes' if mine['success_rate'] >= rule['success_rate'] else '**no**'} |",
           f"| average score no worse than the rule's | {f3(mine['avg_score'])} against "
           f"{f3(rule['avg_score'])} | "
           f"{'yes' if mine['avg_score'] >= rule['avg_score'] else '**no**'} |",
           f"| p99 decision time ≤ 1/{P99_RATIO_TARGET} of the closest POMCP budget's "
           f"({closest['pomcp_sims']} sims) | CPU {mine['decision_cpu_ms_p99']:.2f} against "
           f"{closest['decision_cpu_ms_p99']:.2f} ms (1/{cpu_ratio:.1f}); wall "
           f"{mine['decision_ms_p99']:.2f} against {closest['decision_ms_p99']:.2f} ms "
           f"(1/{wall_ratio:.1f}) | "
           f"{'yes' if min(cpu_ratio, wall_ratio) >= P99_RATIO_TARGET else '**no**'} |",
           bench_time_row(result, [r["configs_per_seed"] for r in pomcp])]
    return "\n".join(out)


def bench_time_row(result: dict[str, Any], pomcp_configs: list[int]) -> str:
    """The wall-time target is for bench/baselines.py's defaults; a run with other POMCP
    episode counts reports its time without a verdict."""
    limit = f"≤ {BASELINE_BENCH_LIMIT_S // 60} min"
    changed = result.get("overrides") or []
    if pomcp_configs != list(BENCH_DEFAULT_POMCP_CONFIGS) or changed:
        how = (f"POMCP on {', '.join(map(str, pomcp_configs))} configurations per seed"
               if pomcp_configs != list(BENCH_DEFAULT_POMCP_CONFIGS)
               else "with " + ", ".join(changed))
        return (f"| `bench/baselines.py` with its defaults {limit} | this run ({how}, not the "
                f"defaults): {result['elapsed_s']} s | — |")
    met = "yes" if result["elapsed_s"] <= BASELINE_BENCH_LIMIT_S else "**no**"
    return (f"| `bench/baselines.py` with its defaults {limit} | {result['elapsed_s']} s | "
            f"{met} |")


BLOCKS: dict[str, tuple[Callable[[str], str], str]] = {
    "table1": (table1, "table1"),
    "table1_per_run": (table1_per_run, "table1"),
    "table1_failures": (failures, "table1"),
    "targets": (targets, "table1"),
    "validation": (table1, "validation"),
    "generalisation": (generalisation, ""),
    "scores": (scores, ""),
    "paper_literal": (paper_literal, ""),
    "selection": (selection, ""),
    "deviations": (deviations, ""),
    "worlds": (worlds, ""),
    "worlds_per_run": (worlds_per_run, "worlds"),
    "sensing": (sensing, ""),
    "sensing_per_run": (worlds_per_run, "sensing"),
    "sensing_failures": (sensing_failures, ""),
    "sumo": (sumo, ""),
    "baselines": (baselines, "baselines"),
    "baselines_targets": (baselines_targets, "baselines"),
    "baselines_sumo": (baselines, "baselines_sumo"),
    "baselines_sumo_targets": (baselines_targets, "baselines_sumo"),
    "baselines_noise": (baselines, "baselines_noise"),
    "baselines_noise_targets": (baselines_targets, "baselines_noise"),
}

_BLOCK = re.compile(r"(<!-- BEGIN (\w+) -->\n)(.*?)(<!-- END \2 -->)", re.S)


def render(text: str) -> str:
    def one(m: re.Match[str]) -> str:
        name = m.group(2)
        if name not in BLOCKS:
            raise SystemExit(f"render_results: unknown block {name!r}")
        fn, arg = BLOCKS[name]
        return f"{m.group(1)}{fn(arg)}\n{m.group(4)}"
    return _BLOCK.sub(one, text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true",
                    help="do not write; exit 1 if a document differs from its JSON")
    args = ap.parse_args(argv)
    stale = []
    for doc in DOCS:
        text = doc.read_text()
        new = render(text)
        if new != text:
            stale.append(doc)
            if not args.check:
                doc.write_text(new)
        print(f"{'differs' if args.check and new != text else 'rendered'}: "
              f"{len(_BLOCK.findall(text))} tables in {doc.relative_to(ROOT)}")
    if args.check and stale:
        print("render_results: run scripts/render_results.py", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
