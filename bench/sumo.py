"""The SUMO world against the packaged simulator: speed and outcomes on the same episodes.

Every world drives the same sampled episodes (``episodes.episode_initial_state(sim, seed, k)``,
the evaluation mix of behaviours) with the same scripted policies (``contingency_ros.scripted``:
gap acceptance, full throttle "go"), and SUMO's own driver drives them too (``sumo_driver``,
SUMO only). Timed with ``time.perf_counter`` in this one process:

* *world ms/episode*: ``reset`` + every ``step`` (SUMO: a reload, the placement, the steps),
  wall clock, and in brackets this process's CPU time for the same (``time.process_time``:
  what the figure is without the other processes on the machine's cores);
* *reset ms*: ``reset`` alone (SUMO: ``libsumo.load`` with the episode's seed, placement);
* *µs/physics step*: step time over the physics sub-steps taken (SUMO: ``simulationStep``
  plus the getters and the collision checks of one sub-step);
* *decisions/s*: decisions over the whole loop, the policy and perception included.

SUMO's collisions are counted by both detectors (``SumoWorld.collision_log``): SUMO's own
junction collision check and the scenario's footprints (``ConflictTable``). Prints a Markdown
table, then one JSON line.

    .venv/bin/python bench/sumo.py --episodes 100
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
# This file shares its name with eclipse-sumo's ``sumo`` package: keep its folder off the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(REPO))

from contingency_ros.episodes import episode_initial_state  # noqa: E402
from contingency_ros.perception import Perception  # noqa: E402
from contingency_ros.scenario import load_scenario  # noqa: E402
from contingency_ros.scripted import GapAcceptancePolicy, go_policy  # noqa: E402
from contingency_ros.simulator import SimState, Simulator  # noqa: E402
from contingency_ros.worlds import PackagedWorld, World  # noqa: E402
from contingency_ros.worlds.sumo import CollisionCounts, CollisionRecord, SumoWorld  # noqa: E402

POLICIES = ("gap", "go")
SUMO_DRIVER = "sumo_driver"


def make_policy(name: str, sim: Simulator, gap_s: float) -> Callable[[np.ndarray], np.ndarray]:
    if name == "gap":
        return GapAcceptancePolicy(sim, gap_s)
    if name == "go":
        return go_policy(sim)
    raise SystemExit(f"unknown policy '{name}'; known: {', '.join(POLICIES)}")


def run(world: World, name: str, policy: Callable[[np.ndarray], np.ndarray] | None,
        initial: list[SimState], seed: int,
        physics_steps: Callable[[], int] | None = None) -> dict[str, Any]:
    """One row: every episode of ``initial`` in ``world``. ``physics_steps`` counts the
    world's physics sub-steps (None: decisions x sub-steps, what the packaged world takes
    short of a collision's freeze)."""
    perception = Perception(world.sim)
    reset_s = step_s = cpu_s = 0.0
    decisions = success = collided = truncated = 0
    steps0 = 0 if physics_steps is None else physics_steps()
    t0 = time.perf_counter()
    for k, state0 in enumerate(initial):
        t, c = time.perf_counter(), time.process_time()
        world.reset(state0, seed, k)
        reset_s += time.perf_counter() - t
        cpu_s += time.process_time() - c
        while True:
            action = None if policy is None else int(
                policy(perception.sense_batch(world.state, None))[0])
            t, c = time.perf_counter(), time.process_time()
            out = world.step(action)
            step_s += time.perf_counter() - t
            cpu_s += time.process_time() - c
            decisions += 1
            if out.terminated[0] or out.truncated[0]:
                break
        success += bool(out.success[0])
        collided += bool(out.collided[0])
        truncated += bool(out.truncated[0])
    total_s = time.perf_counter() - t0
    n = len(initial)
    steps = (decisions * world.scenario.timing.substeps if physics_steps is None
             else physics_steps() - steps0)
    return {
        "world": type(world).__name__, "policy": name, "episodes": n, "decisions": decisions,
        "physics_steps": steps,
        "world_ms_per_episode": 1e3 * (reset_s + step_s) / n,
        "world_cpu_ms_per_episode": 1e3 * cpu_s / n,
        "reset_ms": 1e3 * reset_s / n,
        "us_per_physics_step": 1e6 * step_s / max(steps, 1),
        "decisions_per_s": decisions / total_s,
        "episodes_per_s": n / total_s,
        "success": success, "collisions": collided, "truncated": truncated,
    }


def collision_counts(records: list[CollisionRecord]) -> dict[str, Any]:
    c = CollisionCounts.of(records)
    return {"collisions_sumo": c.sumo, "collisions_footprint": c.footprint,
            "collisions_both": c.both, "sumo_later_s_mean": c.sumo_later_s_mean,
            "sumo_later_s_max": c.sumo_later_s_max}


def markdown(rows: list[dict[str, Any]]) -> str:
    head = ("| world | policy | episodes | decisions | world ms/episode (CPU) | reset ms | "
            "µs/physics step | decisions/s | success | collisions | truncated | "
            "SUMO saw | footprints saw |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        lines.append(
            f"| {r['world']} | {r['policy']} | {r['episodes']} | {r['decisions']} | "
            f"{r['world_ms_per_episode']:.2f} ({r['world_cpu_ms_per_episode']:.2f}) | "
            f"{r['reset_ms']:.2f} | "
            f"{r['us_per_physics_step']:.1f} | {r['decisions_per_s']:.0f} | {r['success']} | "
            f"{r['collisions']} | {r['truncated']} | {r.get('collisions_sumo', '–')} | "
            f"{r.get('collisions_footprint', '–')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=100, help="episodes per row (100)")
    parser.add_argument("--seed", type=int, default=1, help="run seed of the episodes (1)")
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES,
                        help="scripted policies to drive with (gap go)")
    parser.add_argument("--gap-s", type=float, default=1.0,
                        help="gap acceptance margin, s (1.0)")
    parser.add_argument("--no-sumo-driver", action="store_true",
                        help="skip the row of SUMO's own driver")
    args = parser.parse_args(argv)

    scenario = load_scenario()
    packaged = PackagedWorld(scenario)
    initial = [episode_initial_state(packaged.sim, args.seed, k) for k in range(args.episodes)]
    rows = []
    with SumoWorld(scenario) as sumo:
        warm = [episode_initial_state(packaged.sim, args.seed + 1, k) for k in range(3)]
        for world in (packaged, sumo):          # numba's cache, SUMO's first loads
            run(world, "warm-up", go_policy(packaged.sim), warm, args.seed + 1)
        for name in args.policies:
            policy = make_policy(name, packaged.sim, args.gap_s)
            rows.append(run(packaged, name, policy, initial, args.seed))
            mark = len(sumo.collision_log)
            row = run(sumo, name, policy, initial, args.seed, lambda: sumo.physics_steps)
            rows.append({**row, **collision_counts(sumo.collision_log[mark:])})
        if not args.no_sumo_driver:
            mark = len(sumo.collision_log)
            row = run(sumo, SUMO_DRIVER, None, initial, args.seed, lambda: sumo.physics_steps)
            rows.append({**row, **collision_counts(sumo.collision_log[mark:])})
        target_collisions = sumo.target_collisions
    print(markdown(rows))
    print(json.dumps({"bench": "sumo", "episodes": args.episodes, "seed": args.seed,
                      "target_collisions": target_collisions, "rows": rows},
                     separators=(",", ":")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
