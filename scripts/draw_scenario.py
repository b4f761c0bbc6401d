#!/usr/bin/env python3
"""Draw the left-turn scenario and refresh the numbers of docs/scenario.md from the code.

Writes ``docs/img/intersection.png`` (a seeded scene with mixed behaviours at t = 0, the same
episode a few decisions later, and the ego's s-d conflict table) and ``docs/img/sensing.png``
(the same scenes with the occluded corner of ``world_conditions``, and at t = 0 with a 40 m
sensing range: the occluder and the stretch of the oncoming lane the ego sees), prints the
derived numbers as a Markdown table, and rewrites in ``docs/scenario.md``

* the block between ``<!-- derived:begin -->`` and ``<!-- derived:end -->`` (derived numbers),
* the value cell of every table row that starts with a dotted YAML key, e.g.
  ``| `targets.count` | 8 | ...``, so that the documented values follow the YAML.

It warns about YAML values that no table row documents, and rows naming no YAML value.
``--check`` changes nothing and draws nothing: it prints the block and exits 1 if the doc is
stale. Usage::

    .venv/bin/python scripts/draw_scenario.py [--scenario FILE] [--seed N] [--check]
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from contingency_ros.drawing import draw_conflict_table, draw_scene, new_figure, save_figure
from contingency_ros.episodes import Summary, run_hcontrol, run_policy
from contingency_ros.scenario import (
    DEFAULT_SCENARIO_PATH,
    Scenario,
    load_scenario,
    parse_overrides,
)
from contingency_ros.scripted import GapAcceptancePolicy, StopBeforeConflictPolicy, go_policy
from contingency_ros.simulator import SimState, Simulator
from contingency_ros.world_conditions import SENSING_CONDITIONS, by_name

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "scenario.md"
PICTURE = REPO / "docs" / "img" / "intersection.png"
SENSING_PICTURE = REPO / "docs" / "img" / "sensing.png"
BEGIN, END = "<!-- derived:begin -->", "<!-- derived:end -->"
ROW = re.compile(r"^\| `(?P<key>[a-z0-9_.]+)` \| (?P<value>[^|]*?) \|")


def flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, name + "."))
        else:
            out[name] = v
    return out


def fmt_value(v: Any) -> str:
    if v is None:
        return "null"                       # as YAML writes it
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(fmt_value(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"     # as YAML writes it
    if isinstance(v, float):
        return f"{v:g}" if abs(v) >= 1e-3 or v == 0.0 else f"{v:.3e}"
    return str(v)


def pick_scene(sim: Simulator, seed: int) -> tuple[SimState, int]:
    """The first seeded initial state (from ``seed`` on) whose targets in view are mixed."""
    for k in range(seed, seed + 1000):
        state = sim.sample_initial_state(np.random.default_rng(k), 1, p_aggressive=0.5)
        near = state.target_d_m[0] < sim.scenario.targets.cooperative.yield_range_m + 20.0
        b = state.behaviour[0][near]
        if near.sum() >= 3 and b.min() != b.max():
            return state, k
    raise RuntimeError("no mixed scene found")


def scene_later(sim: Simulator, initial: SimState, decisions: int) -> list[SimState]:
    """The states of the episode driven by the stop-before-the-zone policy, decision by
    decision, for ``decisions`` decisions (the first is ``initial``)."""
    state = initial.copy()
    stop = StopBeforeConflictPolicy(sim)
    history = [state.copy()]
    for _ in range(decisions):
        out = sim.step(state, stop(sim.observation(state)))
        history.append(state.copy())
        if out.terminated[0] or out.truncated[0]:
            break
    return history


def time_to_travel(distance_m: float, v0: float, accel: float, v_max: float) -> float:
    """Seconds to cover ``distance_m`` from speed ``v0`` at ``accel`` (> 0) capped at ``v_max``."""
    t_cap = max(0.0, (v_max - v0) / accel)
    d_cap = v0 * t_cap + 0.5 * accel * t_cap ** 2
    if distance_m <= d_cap:
        return (-v0 + float(np.sqrt(v0 ** 2 + 2.0 * accel * distance_m))) / accel
    return t_cap + (distance_m - d_cap) / v_max


def derived_numbers(sim: Simulator) -> list[tuple[str, str, str]]:
    """(quantity, value, how it is computed) rows, all from the library."""
    sc: Scenario = sim.scenario
    path, table = sim.path, sim.table
    occupied = np.isfinite(table.d_lo_m)
    widths = (table.d_hi_m - table.d_lo_m)[occupied]
    front = float(table.d_hi_m[occupied].max())
    cx, cy = path.conflict_point
    acx, acy = path.arc_centre
    t, coop = sc.targets, sc.targets.cooperative
    hardest = -float(min(sc.ego.accelerations_mps2))
    best = float(max(sc.ego.accelerations_mps2))
    v_max = sc.ego.max_speed_mps
    g = sc.geometry
    crossing = table.zone_exit_s_m - (table.zone_enter_s_m - 0.5)
    sx, sy, _ = path.pose(np.array([0.0]))
    kappa, threshold = sc.belief.max_likelihood_ratio, sc.belief.support_threshold
    readings_to_decide = math.floor(math.log((1.0 - threshold) / threshold)
                                    / math.log(kappa)) + 1
    rows: list[tuple[str, str, str]] = [
        ("ego start position", f"({sx[0]:.2f}, {sy[0]:.2f}) m, heading north",
         "`EgoPath.pose(0)`"),
        ("turn arc centre", f"({acx:.2f}, {acy:.2f}) m", "`EgoPath.arc_centre`"),
        ("turn arc length", f"{path.arc_length_m:.3f} m", "R·π/2"),
        ("conflict point (x, y)", f"({cx:.3f}, {cy:.3f}) m",
         "ego path ∩ oncoming lane centre line"),
        ("conflict arc length `conflict_s`", f"{path.conflict_s_m:.3f} m",
         "approach + R·acos((R − w)/R)"),
        ("goal arc length `goal_s`", f"{path.goal_s_m:.3f} m", "approach + R·π/2 + exit"),
        ("conflict zone entered at ego s", f"{table.zone_enter_s_m:.2f} m",
         "`ConflictTable.zone_enter_s_m`: first s with any footprint overlap"),
        ("conflict zone left at ego s", f"{table.zone_exit_s_m:.2f} m",
         "`ConflictTable.zone_exit_s_m` (= `Simulator.passed_intersection`)"),
        ("zone length along the ego path", f"{table.zone_exit_s_m - table.zone_enter_s_m:.2f} m",
         "exit − enter"),
        ("clear distance `clear_d`", f"{table.clear_d_m:.3f} m",
         "a target with d below this can no longer hit the ego anywhere"),
        ("zone front (largest colliding d)", f"{front:.3f} m",
         "a target with d above this cannot hit the ego at any s"),
        ("colliding d-interval width", f"{widths.min():.2f} – {widths.max():.2f} m",
         "over the occupied cells of the table"),
        ("conflict table resolution", f"{table.ds_m:g} m, {table.d_lo_m.size} cells",
         "`ConflictTable.build(ds_m)`"),
        ("physics sub-steps per decision", f"{sc.timing.substeps}",
         "decision_dt / physics_dt"),
        ("episode limit", f"{sc.timing.max_decisions * sc.timing.decision_dt_s:g} s",
         "max_decisions × decision_dt"),
        ("observation size", f"{sc.observation.size}", "2 + 2K"),
        ("belief support at t = 0", f"2^{t.count} = {2 ** t.count}",
         "`Belief.uniform(N).size`"),
        ("behaviour probability after one reading, at least",
         f"1/(1 + κ) = {1.0 / (1.0 + kappa):.4f} (support threshold {threshold:g})",
         "κ = `belief.max_likelihood_ratio`: from p = 1/2, one reading moves the odds by ≤ κ"),
        ("revealing readings to decide a behaviour", f"{readings_to_decide}",
         "smallest n with 1/(1 + κ^n) < support threshold"),
        ("cooperative targets react once the ego passes s",
         f"{path.conflict_s_m - coop.ego_trigger_distance_m:.2f} m",
         "conflict_s − ego_trigger_distance"),
        ("stream spacing at spawn", f"{t.time_headway_min_s * t.desired_speed_min_mps:.1f} – "
         f"{t.time_headway_max_s * t.desired_speed_max_mps:.1f} m (centre to centre)",
         "headway × desired speed"),
        ("cooperative slow-down, fastest → yield speed",
         f"{(t.desired_speed_max_mps - coop.yield_speed_mps) / coop.yield_deceleration_mps2:.2f} s",
         "(v_max − v_yield) / yield_deceleration"),
        ("ego stopping distance from max speed",
         f"{sc.ego.max_speed_mps ** 2 / (2 * hardest):.2f} m", "v² / (2·4 m/s²)"),
        ("ego stopping distance from initial speed",
         f"{sc.ego.initial_speed_mps ** 2 / (2 * hardest):.2f} m", "v² / (2·4 m/s²)"),
        ("full throttle from the start to the conflict point",
         f"{time_to_travel(path.conflict_s_m, sc.ego.initial_speed_mps, best, v_max):.2f} s",
         "constant +2 m/s² from the initial speed, capped at max speed"),
        ("from rest before the zone to its exit, full throttle",
         f"{time_to_travel(crossing, 0.0, best, v_max):.2f} s",
         "from `StopBeforeConflictPolicy`'s rest point (zone entry − 0.5 m)"),
        ("lateral acceleration on the arc at max speed", f"{v_max ** 2 / g.turn_radius_m:.1f} m/s²",
         "v² / R (not modelled: the ego is longitudinal only)"),
    ]
    # Closed-loop reference numbers of the scripted policies.
    empty = sim.sample_initial_state(np.random.default_rng(0), 1)
    empty.target_d_m += 10_000.0
    [alone] = run_policy(sim, go_policy(sim), empty)
    rows.append(("full throttle on an empty road",
                 f"{alone.decisions} decisions, score {alone.score:.1f}",
                 "`run_policy(go_policy)`, targets moved away"))
    episodes = 1000
    for name, p_aggr in (("training (all aggressive)", 1.0), ("evaluation (b_i ~ U{0,1})", 0.5)):
        initial = sim.sample_initial_state(np.random.default_rng(1), episodes,
                                           p_aggressive=p_aggr)
        for label, policy in (("go", go_policy(sim)),
                              ("gap acceptance 1 s", GapAcceptancePolicy(sim, 1.0))):
            res = run_policy(sim, policy, initial)
            wins = [r.score for r in res if r.success]
            coll = sum(r.collided for r in res) / episodes
            avg = f"{np.mean(wins):.2f}" if wins else "n/a"
            rows.append((f"{label}, {name}",
                         f"{len(wins) / episodes:.1%} success, {coll:.1%} collisions, "
                         f"avg successful score {avg}",
                         f"{episodes} seeded episodes (seed 1)"))
    hc_episodes = 100
    initial = sim.sample_initial_state(np.random.default_rng(2), hc_episodes, p_aggressive=0.5)
    res = run_hcontrol(sim, [go_policy(sim), StopBeforeConflictPolicy(sim)], initial, seed=0)
    summary = Summary.of(res)
    rows.append(("H-control over [go, stop before the zone], evaluation",
                 f"{summary.success_rate:.1%} success, {summary.collision_rate:.1%} collisions, "
                 f"avg successful score {summary.avg_score:.2f}",
                 f"`run_hcontrol`, M = {sc.planner.samples}, {hc_episodes} seeded episodes"))
    return rows


def derived_block(rows: list[tuple[str, str, str]], scenario_path: Path, digest: str) -> str:
    try:
        shown = scenario_path.resolve().relative_to(REPO)
    except ValueError:
        shown = scenario_path
    lines = [BEGIN,
             f"Computed by `scripts/draw_scenario.py` from `{shown}` "
             f"(scenario digest `{digest[:12]}`). Re-run it after changing the YAML.",
             "",
             "| quantity | value | how |",
             "|---|---|---|"]
    lines += [f"| {q} | {v} | {h} |" for q, v, h in rows]
    lines.append(END)
    return "\n".join(lines)


def refresh_doc(text: str, values: dict[str, Any], block: str) -> tuple[str, list[str]]:
    notes: list[str] = []
    documented: set[str] = set()
    out_lines = []
    for line in text.splitlines():
        m = ROW.match(line)
        if m:
            key = m.group("key")
            if key in values:
                documented.add(key)
                new = fmt_value(values[key])
                line = line[:m.start("value")] + new + line[m.end("value"):]
            else:
                notes.append(f"doc row names no YAML value: {key}")
        out_lines.append(line)
    text = "\n".join(out_lines) + ("\n" if text.endswith("\n") else "")
    for key in sorted(set(values) - documented):
        notes.append(f"YAML value not documented in a table row: {key}")
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        text = head + block + tail
    else:
        notes.append(f"no {BEGIN} ... {END} block in the doc")
    return text, notes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO_PATH)
    ap.add_argument("--seed", type=int, default=4, help="first seed tried for the scene")
    ap.add_argument("--later", type=int, default=6, help="decisions to the second scene")
    ap.add_argument("--out", type=Path, default=PICTURE)
    ap.add_argument("--sensing-out", type=Path, default=SENSING_PICTURE)
    ap.add_argument("--doc", type=Path, default=DOC)
    ap.add_argument("--check", action="store_true",
                    help="change nothing and draw nothing: print the derived block, exit 1 "
                         "if the doc's numbers are stale (test/test_scenario_doc.py checks "
                         "the same)")
    args = ap.parse_args(argv)

    scenario = load_scenario(args.scenario)
    sim = Simulator(scenario)
    rows = derived_numbers(sim)
    block = derived_block(rows, args.scenario, scenario.digest())
    print(block)

    values = flatten(scenario.to_dict())
    status = 0
    if args.doc.exists():
        old = args.doc.read_text()
        new, notes = refresh_doc(old, values, block)
        for n in notes:
            print(f"warning: {n}", file=sys.stderr)
        if args.check:
            if new != old:
                print(f"{args.doc} is stale: run scripts/draw_scenario.py", file=sys.stderr)
                status = 1
        elif new != old:
            args.doc.write_text(new)
            print(f"updated {args.doc}", file=sys.stderr)
    else:
        print(f"warning: {args.doc} does not exist", file=sys.stderr)

    if not args.check:
        initial, seed = pick_scene(sim, args.seed)
        history = scene_later(sim, initial, args.later)
        later = history[-1]
        fig, (a0, a1, a2) = new_figure(3, width_in=17.0, height_in=10.0,
                                       width_ratios=[1.0, 1.0, 1.25])
        dt = scenario.timing.decision_dt_s
        draw_scene(sim, initial, ax=a0,
                   title=f"t = 0 s: seeded initial state (seed {seed}), mixed behaviours")
        t_later = float(later.decision_index[0]) * dt
        draw_scene(sim, later, ax=a1,
                   title=f"t = {t_later:g} s: ego braking to stop before the zone")
        draw_conflict_table(sim, ax=a2, state=later, history=history)
        a2.set_title(f"s-d conflict table (markers: the scene at t = {t_later:g} s)")
        fig.suptitle("Unprotected left turn across an oncoming stream "
                     f"({scenario.targets.count} targets, lane width "
                     f"{scenario.geometry.lane_width_m:g} m, vehicles "
                     f"{scenario.vehicles.length_m:g} × {scenario.vehicles.width_m:g} m, "
                     f"turn radius {scenario.geometry.turn_radius_m:g} m)", fontsize=12)
        print(f"wrote {save_figure(fig, args.out)}", file=sys.stderr)
        print(f"wrote {draw_sensing(scenario, initial, history, args.sensing_out)}",
              file=sys.stderr)
    return status


def draw_sensing(scenario: Scenario, initial: SimState, history: list[SimState],
                 out: Path) -> Path:
    """The scenes of the main figure seen through the occluded corner, and at t = 0 with a
    40 m sensing range."""
    corner = by_name("occluded_corner")
    ranged = next(c for c in SENSING_CONDITIONS if c.name == "sensing_40")
    occluded = Simulator(scenario.replace(**parse_overrides(corner.world_overrides)))
    limited = Simulator(scenario.replace(**parse_overrides(ranged.world_overrides)))
    later = history[-1]
    t_later = float(later.decision_index[0]) * scenario.timing.decision_dt_s
    fig, (a0, a1, a2) = new_figure(3, width_in=17.0, height_in=10.0)
    draw_scene(occluded, initial, ax=a0, title="occluded corner: t = 0 s")
    draw_scene(occluded, later, ax=a1, title=f"the same, t = {t_later:g} s")
    draw_scene(limited, initial, ax=a2, title="sensing range 40 m: t = 0 s")
    fig.suptitle("What the ego's sensors cannot see (the targets are drawn where they are)",
                 fontsize=12)
    return save_figure(fig, out)


if __name__ == "__main__":
    raise SystemExit(main())
