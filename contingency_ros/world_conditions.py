"""The world-only conditions of docs/results.md ("In a world the planner did not write").

Each changes the world and nothing else (``contingency-eval --world-set``): the policies and the
planner keep the packaged scenario as their model. The magnitudes were fixed before any of them
was evaluated, and no parameter of the planner or the estimator was chosen on them (validation
used other magnitudes and other seeds: ``docs/planner.md``). ``scripts/evaluate_worlds.py`` runs
them; ``scripts/render_results.py`` renders their tables.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class WorldCondition:
    name: str                       # the JSON file under docs/results/worlds/
    label: str                      # what changes, as the table says it
    world_overrides: tuple[str, ...]
    world: str = "packaged"


WORLD_CONDITIONS = (
    WorldCondition("slower", "drivers slower than the model's range: desired 6–8 m/s (model 8–10)",
                   ("targets.desired_speed_min_mps=6", "targets.desired_speed_max_mps=8")),
    WorldCondition("faster", "drivers faster than the model's range: desired 10–12 m/s",
                   ("targets.desired_speed_min_mps=10", "targets.desired_speed_max_mps=12")),
    WorldCondition("denser", "denser traffic: 12 targets, headways 1.0–3.0 s (model 8, 1.5–5 s)",
                   ("targets.count=12", "targets.time_headway_min_s=1.0",
                    "targets.time_headway_max_s=3.0")),
    WorldCondition("mostly_aggressive", "mostly aggressive traffic: p(aggressive) = 0.8 "
                   "(model 0.5)", ("traffic.p_aggressive=0.8",)),
    WorldCondition("mostly_cooperative", "mostly cooperative traffic: p(aggressive) = 0.2",
                   ("traffic.p_aggressive=0.2",)),
    WorldCondition("yield_later", "cooperative drivers yield later: within 30 m of the "
                   "conflict point (model 60 m)", ("targets.cooperative.yield_range_m=30",)),
    WorldCondition("yield_less", "cooperative drivers yield less: slow to 5 m/s at 2 m/s² "
                   "(model 2 m/s at 4 m/s²)",
                   ("targets.cooperative.yield_speed_mps=5",
                    "targets.cooperative.yield_deceleration_mps2=2")),
    WorldCondition("noisier_sensor", "a sensor noisier than it states: σ_d = 1.0 m, σ_v = "
                   "0.5 m/s, reported as 0.5 m and 0.25 m/s",
                   ("perception.position_noise_std_m=1.0", "perception.speed_noise_std_mps=0.5",
                    "perception.reported_position_noise_std_m=0.5",
                    "perception.reported_speed_noise_std_mps=0.25")),
)
SUMO_CONDITION = WorldCondition("sumo", "Eclipse SUMO's drivers (world: sumo)", (), "sumo")

OCCLUDED_CORNER_POLYGON_M = ((0.3, 6.0), (2.8, 6.0), (2.8, 16.0), (0.3, 16.0), (0.3, 6.0))
"""A truck stopped in the north road's northbound lane just beyond the junction (x 0.3–2.8 m,
y 6–16 m in ``map``): from the ego's approach it hides the oncoming lane beyond a few tens of
metres (docs/scenario.md draws it)."""

SENSING_CONDITIONS = (
    *(WorldCondition(f"sensing_{r}", f"sensing range {r} m (model: unlimited)",
                     (f"perception.sensing_range_m={r}",)) for r in (25, 40, 60)),
    WorldCondition("occluded_corner", "an occluded corner: a truck beyond the junction "
                   "(x 0.3–2.8 m, y 6–16 m)",
                   ("perception.occluders=[{name: truck, polygon_m: "
                    f"{[list(v) for v in OCCLUDED_CORNER_POLYGON_M]}}}]",)),
)
"""What the sensors cannot see (docs/results.md, "Traffic the car cannot see"): world-only, like
the conditions above; the planner and the policies are not told of the range or the occluder."""

GROUPS = {"worlds": (*WORLD_CONDITIONS, SUMO_CONDITION), "sensing": SENSING_CONDITIONS}


def by_name(name: str) -> WorldCondition:
    every = [c for group in GROUPS.values() for c in group]
    for c in every:
        if c.name == name:
            return c
    known = ", ".join(c.name for c in every)
    raise ValueError(f"unknown world condition '{name}'; known: {known}")
