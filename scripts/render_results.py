"""Renders the results tables of docs/results.md from the JSON files contingency-eval wrote
(docs/results/*.json), so that no figure there is typed by hand.

Each table sits between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` in docs/results.md and
is replaced by its rendering; everything outside the markers is left alone.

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

from contingency_ros.evaluation import LABELS, PAPER_TABLE1, PRIVILEGED

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
DOC = ROOT / "docs" / "results.md"

SHORT = {"pi_star": "π*", "pi1": "π1", "pi1_rbinit": "π1 + init.", "hcontrol": "H-control",
         "hcontrol_rbinit": "H-control + init.", PRIVILEGED: "H-control + init., privileged"}

# Generalisation conditions: (JSON file, what changes, the scenario override).
CONDITIONS = (
    ("table1", "none (Table 1)", ""),
    ("speed_noise_0.25", "speed noise σ_v = 0.25 m/s", "perception.speed_noise_std_mps=0.25"),
    ("speed_noise_0.5", "speed noise σ_v = 0.5 m/s", "perception.speed_noise_std_mps=0.5"),
    ("speed_noise_1.0", "speed noise σ_v = 1.0 m/s", "perception.speed_noise_std_mps=1.0"),
    ("position_noise_0.5", "position noise σ_d = 0.5 m", "perception.position_noise_std_m=0.5"),
    ("position_noise_1.0", "position noise σ_d = 1.0 m", "perception.position_noise_std_m=1.0"),
    ("more_targets", "12 targets (trained with 8)", "targets.count=12"),
    ("faster_targets", "faster targets, 10–12 m/s (trained 8–10)",
     "targets.desired_speed_min_mps=10, targets.desired_speed_max_mps=12"),
    ("slower_targets", "slower targets, 6–8 m/s", "targets.desired_speed_min_mps=6, "
     "targets.desired_speed_max_mps=8"),
)


def load(name: str) -> dict[str, Any]:
    path = RESULTS / f"{name}.json"
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError) as exc:
        raise SystemExit(f"render_results: cannot read {path}: {exc}") from None


def f3(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def table1(name: str) -> str:
    result = load(name)
    rows = ["| Controller | Success rate | Average score | Paper: success | Paper: score |",
            "|---|---|---|---|---|"]
    best = max(e["success_rate"] for e in result["controllers"].values())
    for c, e in result["controllers"].items():
        paper = PAPER_TABLE1.get(c)
        success = f3(e["success_rate"])
        if e["success_rate"] == best:
            success = f"**{success}**"
        rows.append(f"| {LABELS[c]} | {success} | {f3(e['avg_score'])} | "
                    f"{'—' if paper is None else f3(paper[0])} | "
                    f"{'—' if paper is None else f3(paper[1])} |")
    n = result["configs"] * len(result["seeds"])
    seeds = ", ".join(map(str, result["seeds"]))
    rows.append("")
    rows.append(f"{len(result['seeds'])} runs (seeds {seeds}) × {result['configs']} "
                f"configurations = {n} episodes per controller; `docs/results/{name}.json`.")
    return "\n".join(rows)


def failures(name: str) -> str:
    result = load(name)
    rows = ["| Controller | collisions | timeouts | decisions / episode | π*'s share of "
            "decisions | switches / episode | success per run |",
            "|---|---|---|---|---|---|---|"]
    for c, e in result["controllers"].items():
        share = e.get("share_of_decisions_by_pi_star")
        switches = e.get("policy_switches_per_episode")
        per_run = ", ".join(f"{x:.3f}" for x in e["success_rate_per_seed"])
        rows.append(f"| {SHORT[c]} | {e['collision_rate']:.3f} | {e['timeout_rate']:.3f} | "
                    f"{e['avg_decisions']:.1f} | {'–' if share is None else f'{share:.2f}'} | "
                    f"{'–' if switches is None else f'{switches:.2f}'} | {per_run} |")
    return "\n".join(rows)


def generalisation(_: str) -> str:
    order = ("pi_star", "pi1", "pi1_rbinit", "hcontrol", "hcontrol_rbinit", PRIVILEGED)
    head = " | ".join(SHORT[c] for c in order)
    rows = [f"| condition | {head} | H-control + init. the safest? |",
            "|---|" + "---|" * len(order) + "---|"]
    for name, what, _override in CONDITIONS:
        entries = load(name)["controllers"]
        rates = {c: entries[c]["success_rate"] for c in order if c in entries}
        deployable = {c: r for c, r in rates.items() if c != PRIVILEGED}
        best = max(deployable.values())
        cells = []
        for c in order:
            if c not in rates:
                cells.append("–")
                continue
            text = f"{rates[c]:.3f}"
            cells.append(f"**{text}**" if c != PRIVILEGED and rates[c] == best else text)
        safest = rates.get("hcontrol_rbinit", -1.0) == best
        tied = sum(1 for r in deployable.values() if r == best) > 1
        verdict = ("yes (tied)" if tied else "yes") if safest else "no"
        rows.append(f"| {what} | " + " | ".join(cells) + f" | {verdict} |")
    return "\n".join(rows)


def scores(_: str) -> str:
    rows = ["| condition | π* score | H-control + init. score | gap | privileged score |",
            "|---|---|---|---|---|"]
    for name, what, _override in CONDITIONS:
        e = load(name)["controllers"]
        star, hc = e["pi_star"]["avg_score"], e["hcontrol_rbinit"]["avg_score"]
        gap = "n/a" if star is None or hc is None else f"{star - hc:.3f}"
        priv = e.get(PRIVILEGED, {}).get("avg_score")
        rows.append(f"| {what} | {f3(star)} | {f3(hc)} | {gap} | {f3(priv)} |")
    return "\n".join(rows)


def targets(_: str) -> str:
    """The planner's targets, each against its figure."""
    t1 = load("table1")["controllers"]
    rows = ["| target | measured | met? |", "|---|---|---|"]
    hc, star = t1["hcontrol_rbinit"], t1["pi_star"]
    ok = hc["success_rate"] >= 0.995
    rows.append(f"| exact perception: H-control + init. success ≥ 0.995 | "
                f"{f3(hc['success_rate'])} | {'yes' if ok else '**no**'} |")
    gap = star["avg_score"] - hc["avg_score"]
    rows.append(f"| ... and its average score within 0.1 of π*'s | {f3(hc['avg_score'])} "
                f"against {f3(star['avg_score'])}: {gap:.3f} | "
                f"{'yes' if gap <= 0.1 else '**no**'} |")
    for name, sigma, floor in (("speed_noise_0.5", "0.5", 0.99), ("speed_noise_1.0", "1.0", None)):
        e = load(name)["controllers"]
        deployable = {c: v["success_rate"] for c, v in e.items() if c != PRIVILEGED}
        mine = deployable["hcontrol_rbinit"]
        safest = mine == max(deployable.values())
        runner = max(v for c, v in deployable.items() if c != "hcontrol_rbinit")
        want = "the safest of the five" + (f", at ≥ {floor}" if floor else "")
        ok = safest and (floor is None or mine >= floor)
        rows.append(f"| σ_v = {sigma} m/s: H-control + init. {want} | {f3(mine)} (next best "
                    f"{f3(runner)}) | {'yes' if ok else '**no**'} |")
    return "\n".join(rows)


def compare(pairs: tuple[tuple[str, str], ...]) -> Callable[[str], str]:
    """H-control rows of several result files side by side."""
    def render(_: str) -> str:
        rows = ["| setting | H-control success | H-control score | H-control + init. success "
                "| H-control + init. score |", "|---|---|---|---|---|"]
        for name, what in pairs:
            e = load(name)["controllers"]
            h, hr = e["hcontrol"], e["hcontrol_rbinit"]
            rows.append(f"| {what} (`{name}.json`) | {f3(h['success_rate'])} | "
                        f"{f3(h['avg_score'])} | {f3(hr['success_rate'])} | "
                        f"{f3(hr['avg_score'])} |")
        return "\n".join(rows)
    return render


BLOCKS: dict[str, tuple[Callable[[str], str], str]] = {
    "table1": (table1, "table1"),
    "table1_failures": (failures, "table1"),
    "validation": (table1, "validation"),
    "generalisation": (generalisation, ""),
    "targets": (targets, ""),
    "scores": (scores, ""),
    "belief_update": (compare((
        ("table1", "likelihood belief (default), exact perception"),
        ("consistency", "the paper's ε_v filter, exact perception"),
        ("speed_noise_0.5", "likelihood belief, σ_v = 0.5 m/s"),
        ("speed_noise_0.5_consistency", "the paper's ε_v filter, σ_v = 0.5 m/s"),
        ("ties_to_pi_star", "ties to π* (Algorithm 2 read literally), exact perception"))), ""),
}

_BLOCK = re.compile(r"(<!-- BEGIN (\w+) -->\n)(.*?)(<!-- END \2 -->)", re.S)


def render(text: str) -> str:
    def one(m: re.Match[str]) -> str:
        name = m.group(2)
        if name not in BLOCKS:
            raise SystemExit(f"render_results: unknown block {name!r} in {DOC}")
        fn, arg = BLOCKS[name]
        return f"{m.group(1)}{fn(arg)}\n{m.group(4)}"
    return _BLOCK.sub(one, text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true",
                    help="do not write; exit 1 if docs/results.md differs from its JSON")
    args = ap.parse_args(argv)
    text = DOC.read_text()
    new = render(text)
    if args.check:
        if new != text:
            print("render_results: docs/results.md differs from docs/results/*.json; run "
                  "scripts/render_results.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(new)
    print(f"rendered {len(_BLOCK.findall(text))} tables into {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
