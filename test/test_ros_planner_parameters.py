"""planner_node's parameters as data (``contingency_ros.ros.planner_parameters``): names,
defaults, descriptors in declaration order, the values parsed from them, and which ones a
running node accepts changes of."""

from __future__ import annotations

import pytest

from contingency_ros.ros import qos
from contingency_ros.ros.planner_parameters import (
    DYNAMIC,
    PLANNER_PARAMETERS,
    PlannerParameters,
)
from contingency_ros.ros.registry import DEFAULT_POLICIES
from contingency_ros.ros.runtime import ParameterError


def defaults() -> dict[str, object]:
    return {name: default for name, default, _ in PLANNER_PARAMETERS}


def test_names_defaults_and_descriptors() -> None:
    assert defaults() == {
        "scenario": "", "action_deadline_s": 0.05, "graph_poll_period_s": 0.25, "samples": 0,
        "liveliness_lease_s": qos.POLICY_LIVELINESS_REQUESTED_S,
        "max_weights_bytes": 16 << 20, "seed": 0, "allow_other_scenario": False,
        "diagnostics_period_s": 1.0, "policies": list(DEFAULT_POLICIES),
        "allow_unlisted_policies": False}
    desc = {name: d for name, _, d in PLANNER_PARAMETERS}
    writable = {name for name, d in desc.items() if not d.read_only}
    assert writable == set(DYNAMIC)
    floats = {name: (r.from_value, r.to_value) for name, d in desc.items()
              for r in d.floating_point_range}
    assert floats == {"action_deadline_s": (0.0, 10.0), "graph_poll_period_s": (0.01, 10.0),
                      "liveliness_lease_s": (0.05, 60.0),
                      "diagnostics_period_s": (0.05, 3600.0)}
    ints = {name: (r.from_value, r.to_value) for name, d in desc.items()
            for r in d.integer_range}
    assert ints == {"samples": (0, 1_000_000), "max_weights_bytes": (1, 1 << 30),
                    "seed": (0, 2**31 - 1)}
    assert desc["policies"].description.startswith(
        "The policies allowed to drive, one 'name:role[:sha256prefix]' entry each")
    assert all(d.description for d in desc.values())


def test_values_and_changes() -> None:
    params = PlannerParameters.from_values({**defaults(), "seed": 4,
                                            "policies": ["pi1:contingency:abcdef12"]})
    assert params.seed == 4 and params.action_deadline_s == 0.05
    assert str(params.allowed) == "pi1:contingency:abcdef12"
    assert params.allowed.admits("pi1") and not params.allowed.admits("pi_star")
    assert PlannerParameters.from_values(
        {**defaults(), "allow_unlisted_policies": True}).allowed.admits("anything")
    params.change("action_deadline_s", 0.2)
    params.change("seed", 9)                  # read-only: not applied at run time
    assert params.action_deadline_s == 0.2 and params.seed == 4
    with pytest.raises(ParameterError, match=r"parameter 'policies': .*boss"):
        PlannerParameters.from_values({**defaults(), "policies": ["pi1:boss"]})
