"""What the nodes' plain classes (the planner's ``planner_scenes``, ``planner_policies``,
``planner_decisions``; the sim's ``sim_session``, ``sim_start``) hand back for their node to do,
in order: a problem for /diagnostics, or a line for its log. They never report themselves, so a
unit test reads what they decided from the values they return."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from .arbitration import Refusal
from .diagnostics import WARN


@dataclass(frozen=True)
class Problem:
    """One ``Diagnostics.problem(kind, text, level, values)``."""

    kind: str
    text: str
    level: int = WARN
    values: Mapping[str, object] = field(default_factory=dict)

    @classmethod
    def of(cls, refusal: Refusal) -> Problem:
        """An input arbitration dropped (a WARN problem)."""
        return cls(refusal.kind, refusal.text)


@dataclass(frozen=True)
class Log:
    """One line for the node's log at INFO."""

    text: str
