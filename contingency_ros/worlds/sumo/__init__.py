"""Eclipse SUMO as a world (``make_world("sumo", scenario)``; the ``sumo`` extra).

- ``network``: the left-turn network generated from the scenario with netconvert (cached);
- ``vtypes``: SUMO's drivers (the ego, cooperative and aggressive vTypes) and the routes;
- ``world``: ``SumoWorld``, the ``World`` over libsumo;
- ``collisions``: what it records of a collision (SUMO's detector and the footprints');
- ``report``: SUMO's geometry against the scenario's.

Importing this package does not import SUMO: building a ``SumoWorld`` does, and a missing
install is a ``WorldError`` that says how to install it. ``docs/sumo.md`` describes it all.
"""

from __future__ import annotations

from .backend import INSTALL_HINT
from .collisions import CollisionCounts, CollisionRecord
from .network import SumoNetwork, build_network
from .report import ConflictArea, GeometryReport, geometry_report, sumo_conflict_area
from .vtypes import SumoDrivers
from .world import SumoWorld

__all__ = ["INSTALL_HINT", "CollisionCounts", "CollisionRecord", "ConflictArea",
           "GeometryReport", "SumoDrivers", "SumoNetwork", "SumoWorld", "build_network",
           "geometry_report", "sumo_conflict_area"]
