"""SUMO's drivers: the vehicle types (car-following and junction model parameters) and routes.

Three vTypes, written into the route file next to the network:

- ``ego``: the ego. Under ``SumoWorld.step(action)`` SUMO's checks are off (speed mode 0) and
  only its footprint and odometer matter; under ``step(None)`` these parameters are SUMO's own
  driver of the ego.
- ``cooperative``: an oncoming driver that respects the ego as SUMO's junction model does (it
  brakes for a vehicle already inside the junction on a crossing path).
- ``aggressive``: an oncoming driver that ignores the ego (``jmIgnoreJunctionFoeProb`` = 1 and
  every other "ignore foe" knob at its maximum).

Both target types drive SUMO's Krauss car-following model with driver imperfection
(``sigma``); the scenario's IDM constants supply what they have in common (acceleration,
braking, time headway, standstill gap). Desired speeds are exact: ``speedFactor`` 1,
``speedDev`` 0, and each target's ``maxSpeed`` is set to its sampled desired speed at reset.
``docs/sumo.md`` lists every value.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

from ...scenario import Scenario

EGO_TYPE = "ego"
COOPERATIVE_TYPE = "cooperative"
AGGRESSIVE_TYPE = "aggressive"
EGO_ROUTE = "ego_left"
TARGET_ROUTE = "target_straight"

# jmIgnoreFoeSpeed of the aggressive driver: foes slower than this are ignored (all of them).
IGNORE_ALL_FOES_SPEED_MPS = 1000.0


@dataclass(frozen=True)
class SumoDrivers:
    """What SUMO's drivers need beyond the scenario (SUMO's defaults where SUMO has one)."""

    car_follow_model: str = "Krauss"
    target_sigma: float = 0.5       # Krauss driver imperfection of the oncoming drivers
    ego_sigma: float = 0.5          # ... of SUMO's own driver of the ego (step(None))
    ego_impatience: float = 0.0     # SUMO's default: the ego's driver never loses patience


def _fmt(value: float | str) -> str:
    return value if isinstance(value, str) else f"{float(value):.6g}"


def vtype_attributes(scenario: Scenario, drivers: SumoDrivers) -> dict[str, dict[str, str]]:
    """Every vType attribute, by type id (as written into the route file)."""
    v, idm, ego = scenario.vehicles, scenario.targets.idm, scenario.ego
    common: dict[str, float | str] = {
        "vClass": "passenger",
        "carFollowModel": drivers.car_follow_model,
        "length": v.length_m,
        "width": v.width_m,
        "minGap": idm.minimum_gap_m,
        "speedFactor": 1.0,
        "speedDev": 0.0,
    }
    target: dict[str, float | str] = {
        **common,
        "accel": idm.max_acceleration_mps2,
        "decel": idm.comfortable_deceleration_mps2,
        "apparentDecel": idm.comfortable_deceleration_mps2,
        "emergencyDecel": idm.max_deceleration_mps2,
        "tau": idm.time_headway_s,
        "sigma": drivers.target_sigma,
        "maxSpeed": scenario.targets.desired_speed_max_mps,
    }
    cooperative = {
        **target,
        # SUMO's defaults, written out: the junction model as SUMO's drivers have it.
        "jmIgnoreJunctionFoeProb": 0.0,
        "jmIgnoreFoeProb": 0.0,
        "jmIgnoreFoeSpeed": 0.0,
        "impatience": 0.0,
    }
    aggressive = {
        **target,
        "jmIgnoreJunctionFoeProb": 1.0,     # drives on through a vehicle inside the junction
        "jmIgnoreFoeProb": 1.0,             # ignores foes with right of way, every step ...
        "jmIgnoreFoeSpeed": IGNORE_ALL_FOES_SPEED_MPS,   # ... whatever their speed
        "impatience": 1.0,                  # and would force its way on a minor link
    }
    hardest = -min(ego.accelerations_mps2)
    ego_type = {
        **common,
        "accel": max(ego.accelerations_mps2),
        "decel": hardest,
        "apparentDecel": hardest,
        "emergencyDecel": max(hardest, idm.max_deceleration_mps2),
        "tau": idm.time_headway_s,
        "sigma": drivers.ego_sigma,
        "maxSpeed": ego.max_speed_mps,
        "impatience": drivers.ego_impatience,
    }
    types = {EGO_TYPE: ego_type, COOPERATIVE_TYPE: cooperative, AGGRESSIVE_TYPE: aggressive}
    return {name: {k: _fmt(x) for k, x in attrs.items()} for name, attrs in types.items()}


def routes_xml(scenario: Scenario, drivers: SumoDrivers, ego_edges: tuple[str, ...],
               target_edges: tuple[str, ...]) -> str:
    """The route file: the three vTypes and the two routes (vehicles are added at reset)."""
    root = ET.Element("routes")
    for name, attrs in vtype_attributes(scenario, drivers).items():
        ET.SubElement(root, "vType", {"id": name, **attrs})
    ET.SubElement(root, "route", {"id": EGO_ROUTE, "edges": " ".join(ego_edges)})
    ET.SubElement(root, "route", {"id": TARGET_ROUTE, "edges": " ".join(target_edges)})
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"
