"""How SUMO's cooperative driver differs from the project's cooperative model.

One cooperative target meets the ego in both worlds, on the same initial states:

* ``turn``: the ego turns at full throttle from the start; the target would reach the conflict
  point ``--lags`` seconds after the ego's centre does (at its desired speed);
* ``halt``: the ego cruises at its initial speed and brakes to a stop with its footprint
  across the oncoming lane; the target starts ``--halt-distances`` metres away.

The world scenario decides every physics step (``timing.decision_dt_s`` = ``physics_dt_s``),
so each sub-step is seen. Per run: when the target starts to brake (the first step it
decelerates by more than ``BRAKE_THRESHOLD_MPS2``, above the 0.75 m/s^2 that Krauss' sigma
alone can take off) as its distance d to the conflict point, its time to it at its speed then,
and the ego's arc length then; its minimum speed; the smallest gap between the two footprints
(0: they touched); and collisions. The packaged model is deterministic (one run per case);
SUMO runs ``--runs`` seeds per case. Writes ``docs/data/sumo_cooperative.json`` and prints the
table that ``docs/sumo.md`` copies:

    .venv/bin/python scripts/sumo_cooperative_table.py
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from contingency_ros.geometry import rectangle_corners, rectangles_overlap  # noqa: E402
from contingency_ros.scenario import Scenario, load_scenario  # noqa: E402
from contingency_ros.simulator import COOPERATIVE, SimState, Simulator  # noqa: E402
from contingency_ros.worlds import PackagedWorld, World  # noqa: E402
from contingency_ros.worlds.sumo import SumoWorld  # noqa: E402

OUT = REPO / "docs" / "data" / "sumo_cooperative.json"
BRAKE_THRESHOLD_MPS2 = 1.0
TARGET_SPEED_MPS = 9.0
LAGS_S = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
HALT_DISTANCES_M = (40.0, 60.0)
HALT_BRAKING_S_M = 25.0            # cruising at 6 m/s, braking from here stops at s = 31.5 m
EPISODE_S = 20.0


@dataclass(frozen=True)
class Run:
    brake_d_m: float | None           # target's d when it starts to brake
    brake_time_to_conflict_s: float | None
    brake_ego_s_m: float | None
    min_speed_mps: float
    min_gap_m: float
    collided: bool


def per_step_scenario(scenario: Scenario) -> Scenario:
    dt = scenario.timing.physics_dt_s
    return scenario.replace(**{"timing.decision_dt_s": dt,
                               "timing.max_decisions": round(EPISODE_S / dt)})


def ego_conflict_time_s(sim: Simulator, action: int) -> float:
    """When the ego's centre reaches the conflict point under a constant action."""
    sc = sim.scenario
    s, v, t, dt = 0.0, sc.ego.initial_speed_mps, 0.0, sc.timing.physics_dt_s
    a = float(sim.accelerations_mps2[action])
    while s < sim.path.conflict_s_m:
        v1 = min(max(v + a * dt, 0.0), sc.ego.max_speed_mps)
        s, v, t = s + 0.5 * (v + v1) * dt, v1, t + dt
    return t


def one_target(sc: Scenario, d_m: float) -> SimState:
    v = np.full((1, 1), TARGET_SPEED_MPS)
    return SimState(np.zeros(1), np.full(1, sc.ego.initial_speed_mps), np.array([[d_m]]),
                    v, v.copy(), np.full((1, 1), COOPERATIVE, dtype=np.int8),
                    np.zeros(1, dtype=np.int64), np.zeros(1))


def footprint_gap_m(sim: Simulator, s_m: float, d_m: float) -> float:
    """Distance between the ego's and the target's footprints (0 where they overlap)."""
    length, width = sim.scenario.vehicles.length_m, sim.scenario.vehicles.width_m
    x, y, h = sim.path.pose(np.array([s_m]))
    tx, ty = sim.path.target_centre(np.array([d_m]))
    a = rectangle_corners(float(x[0]), float(y[0]), float(h[0]), length, width)
    b = rectangle_corners(float(tx[0]), float(ty[0]), -math.pi / 2.0, length, width)
    if rectangles_overlap(a, b):
        return 0.0
    return min(_point_segment_m(p, q, r) for poly, other in ((a, b), (b, a))
               for p in poly for q, r in itertools.pairwise([*other, other[0]]))


def _point_segment_m(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0))
    return float(np.linalg.norm(a + t * ab - p))


def drive(world: World, initial: SimState, seed: int, episode: int,
          action_of: Callable[[SimState], int]) -> Run:
    sim = world.sim
    dt = sim.scenario.timing.physics_dt_s
    state = world.reset(initial, seed, episode)
    v_prev = float(state.target_v_mps[0, 0])
    brake: tuple[float, float, float] | None = None
    min_speed, min_gap, collided = v_prev, math.inf, False
    while True:
        d_before = float(world.state.target_d_m[0, 0])
        out = world.step(action_of(world.state))
        state = world.state
        d, v, s = float(state.target_d_m[0, 0]), float(state.target_v_mps[0, 0]), float(
            state.ego_s_m[0])
        if d_before >= sim.table.clear_d_m:            # until it has passed the zone
            min_speed = min(min_speed, v)
            min_gap = min(min_gap, footprint_gap_m(sim, s, d))
            if brake is None and (v - v_prev) / dt <= -BRAKE_THRESHOLD_MPS2:
                brake = (d_before, d_before / max(v_prev, 1e-9), s)
        v_prev = v
        collided |= bool(out.collided[0])
        if out.terminated[0] or out.truncated[0] or d < sim.table.clear_d_m - 20.0:
            break
    brake_d, brake_ttc, brake_s = (None, None, None) if brake is None else brake
    return Run(brake_d, brake_ttc, brake_s, min_speed, min_gap, collided)


def cases(sim: Simulator, lags: tuple[float, ...], halts: tuple[float, ...],
          ) -> list[tuple[str, float, SimState, Callable[[SimState], int]]]:
    go = int(np.argmax(sim.accelerations_mps2))
    hold = int(np.flatnonzero(sim.accelerations_mps2 == 0.0)[0])
    brake = int(np.argmin(sim.accelerations_mps2))
    t_ego = ego_conflict_time_s(sim, go)
    out: list[tuple[str, float, SimState, Callable[[SimState], int]]] = []
    for lag in lags:
        out.append(("turn", lag, one_target(sim.scenario, TARGET_SPEED_MPS * (t_ego + lag)),
                    lambda st: go))
    for d0 in halts:
        out.append(("halt", d0, one_target(sim.scenario, d0),
                    lambda st: hold if st.ego_s_m[0] < HALT_BRAKING_S_M else brake))
    return out


def summarise(case: str, value: float, world: str, runs: list[Run]) -> dict[str, Any]:
    def mean(xs: list[float | None]) -> float | None:
        ys = [x for x in xs if x is not None]
        return float(np.mean(ys)) if ys else None

    return {
        "case": case, ("lag_s" if case == "turn" else "start_d_m"): value, "world": world,
        "runs": len(runs),
        "braked": sum(r.brake_d_m is not None for r in runs),
        "brake_d_m": mean([r.brake_d_m for r in runs]),
        "brake_time_to_conflict_s": mean([r.brake_time_to_conflict_s for r in runs]),
        "brake_ego_s_m": mean([r.brake_ego_s_m for r in runs]),
        "min_speed_mps": mean([r.min_speed_mps for r in runs]),
        "min_speed_mps_lowest": float(min(r.min_speed_mps for r in runs)),
        "min_gap_m": mean([r.min_gap_m for r in runs]),
        "min_gap_m_smallest": float(min(r.min_gap_m for r in runs)),
        "collisions": sum(r.collided for r in runs),
    }


def markdown(rows: list[dict[str, Any]]) -> str:
    def f(x: float | None, digits: int = 1) -> str:
        return "–" if x is None else f"{x:.{digits}f}"

    lines = ["| case | world | runs | braked | brakes at d (m) | time to conflict (s) | "
             "ego s then (m) | min speed (m/s) | min footprint gap (m) | collisions |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        case = (f"turn, target {r['lag_s']:g} s behind" if r["case"] == "turn"
                else f"halt, target from {r['start_d_m']:g} m")
        lines.append(
            f"| {case} | {r['world']} | {r['runs']} | {r['braked']} | {f(r['brake_d_m'])} | "
            f"{f(r['brake_time_to_conflict_s'], 2)} | {f(r['brake_ego_s_m'])} | "
            f"{f(r['min_speed_mps'], 2)} (lowest {f(r['min_speed_mps_lowest'], 2)}) | "
            f"{f(r['min_gap_m'], 2)} (smallest {f(r['min_gap_m_smallest'], 2)}) | "
            f"{r['collisions']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=10, help="SUMO seeds per case (10)")
    parser.add_argument("--lags", type=float, nargs="+", default=list(LAGS_S),
                        help="turn cases: the target's arrival after the ego's, s")
    parser.add_argument("--halt-distances", type=float, nargs="+",
                        default=list(HALT_DISTANCES_M), help="halt cases: start d, m")
    parser.add_argument("--out", type=Path, default=OUT, help=f"JSON file ({OUT})")
    args = parser.parse_args(argv)

    scenario = per_step_scenario(load_scenario())
    packaged = PackagedWorld(scenario)
    rows = []
    with SumoWorld(scenario) as sumo:
        for case, value, initial, action_of in cases(packaged.sim, tuple(args.lags),
                                                     tuple(args.halt_distances)):
            ours = [drive(packaged, initial, 0, 0, action_of)]
            theirs = [drive(sumo, initial, seed, 0, action_of) for seed in range(args.runs)]
            rows.append(summarise(case, value, "project (packaged)", ours))
            rows.append(summarise(case, value, "SUMO cooperative", theirs))
    table = markdown(rows)
    print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "command": "scripts/sumo_cooperative_table.py",
        "scenario_sha256": load_scenario().digest(),
        "brake_threshold_mps2": BRAKE_THRESHOLD_MPS2, "target_speed_mps": TARGET_SPEED_MPS,
        "halt_braking_s_m": HALT_BRAKING_S_M, "sumo_runs": args.runs,
        "rows": rows}, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
