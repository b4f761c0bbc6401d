"""planner_node's parameters as data: each one's name, default and descriptor
(``PLANNER_PARAMETERS``, in declaration order), and the values the node runs with
(``PlannerParameters``). The node declares each entry with ``runtime.declare``; ``DYNAMIC``
names the ones a running node accepts changes of."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor

from . import qos
from .registry import DEFAULT_POLICIES, POLICY_ENTRY_FORMAT, PolicyList, PolicyListError
from .runtime import ParameterError, describe

DYNAMIC = ("action_deadline_s", "graph_poll_period_s", "diagnostics_period_s")

PLANNER_PARAMETERS: tuple[tuple[str, Any, ParameterDescriptor], ...] = (
    ("scenario", "", describe(
        "Scenario YAML the planner models; empty = the packaged left turn.", read_only=True)),
    ("action_deadline_s", 0.05, describe(
        "Wall seconds after a scene to wait for the chosen node's action; then the mirror's "
        "action is used.", float_range=(0.0, 10.0))),
    ("graph_poll_period_s", 0.25, describe(
        "Wall seconds between looks at the graph for policies arriving or leaving.",
        float_range=(0.01, 10.0))),
    ("samples", 0, describe(
        "M, configurations rolled out per policy; 0 = the scenario's planner.samples.",
        read_only=True, int_range=(0, 1_000_000))),
    ("liveliness_lease_s", qos.POLICY_LIVELINESS_REQUESTED_S, describe(
        "Liveliness lease requested on policy action topics: a policy whose node stops "
        "asserting for this long is dropped.", read_only=True, float_range=(0.05, 60.0))),
    ("max_weights_bytes", 16 << 20, describe(
        "Largest weights message accepted (bytes).", read_only=True, int_range=(1, 1 << 30))),
    ("seed", 0, describe(
        "Seed of the planner's own sampling stream: episode k samples with "
        "planner_rng(seed, k). Independent of the sim's seed (the same value reproduces "
        "offline H-control).", read_only=True, int_range=(0, 2**31 - 1))),
    ("allow_other_scenario", False, describe(
        "Mirror checkpoints trained on another scenario digest.", read_only=True)),
    ("diagnostics_period_s", 1.0, describe(
        "Wall seconds between status summaries on /diagnostics.", float_range=(0.05, 3600.0))),
    ("policies", list(DEFAULT_POLICIES), describe(
        f"The policies allowed to drive, one '{POLICY_ENTRY_FORMAT}' entry each (role: "
        "optimal, contingency or other; sha256prefix: 8 to 64 hex digits the weights' "
        "digest must start with). An unlisted policy is ignored, a listed one declaring "
        "another role or weights is refused.", read_only=True)),
    ("allow_unlisted_policies", False, describe(
        "Experiments only: mirror and plan with policies not in 'policies' too, with the "
        "role they declare (listed ones are still checked).", read_only=True)),
)


@dataclass
class PlannerParameters:
    """The values the planner runs with; ``allowed`` is the parsed ``policies`` list (with
    ``allow_unlisted_policies``)."""

    scenario: str
    action_deadline_s: float
    graph_poll_period_s: float
    samples: int
    liveliness_lease_s: float
    max_weights_bytes: int
    seed: int
    allow_other_scenario: bool
    diagnostics_period_s: float
    allowed: PolicyList

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> PlannerParameters:
        """From the declared values by name; a malformed policy entry raises ParameterError."""
        try:
            allowed = PolicyList.parse(values["policies"], values["allow_unlisted_policies"])
        except PolicyListError as exc:
            raise ParameterError(f"parameter 'policies': {exc}") from None
        return cls(
            values["scenario"], values["action_deadline_s"], values["graph_poll_period_s"],
            values["samples"], values["liveliness_lease_s"], values["max_weights_bytes"],
            values["seed"], values["allow_other_scenario"], values["diagnostics_period_s"],
            allowed)

    def change(self, name: str, value: Any) -> None:
        """A change accepted at run time (``DYNAMIC``); others are read-only."""
        if name in DYNAMIC:
            setattr(self, name, float(value))
