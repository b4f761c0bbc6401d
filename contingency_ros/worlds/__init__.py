"""Worlds the ego drives in, apart from the model the planner plans with.

A *world* is where the episode happens: it owns the true state of the traffic, steps it under
the ego's commands and reports outcomes. The planner and the policies never touch it: they see
what ``perception.Perception`` makes of the world's state (a ``PerceivedScene``), and they plan
with their own model (a ``Simulator`` of the model scenario). Backends:

- ``packaged`` (default): the project's simulator, built from the *world* scenario;
- ``sumo``: Eclipse SUMO's car-following and junction models (``worlds.sumo``; the ``sumo``
  extra).

``make_world`` builds one by name; an unknown name is an error naming it.
"""

from __future__ import annotations

from .base import WORLDS, World, WorldError, make_world
from .packaged import PackagedWorld

__all__ = ["WORLDS", "PackagedWorld", "World", "WorldError", "make_world"]
