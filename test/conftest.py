"""Shared fixtures: the packaged scenario and one Simulator for the whole session.

Building a Simulator (its conflict table) costs ~50 ms and the first numba call compiles, so
both are built once. Neither is mutated by the tests: ``Scenario`` is frozen and ``Simulator``
keeps no episode state (``SimState`` is passed in).
"""

from __future__ import annotations

import sys
from collections.abc import Iterator

import numpy as np
import pytest

from contingency_ros.scenario import Scenario, load_scenario
from contingency_ros.simulator import Simulator


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    return load_scenario()


@pytest.fixture(scope="session")
def sim(scenario: Scenario) -> Simulator:
    return Simulator(scenario)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def _fail_on_node_exceptions(when: str) -> None:
    # Imported here: only tests that started a stack (and so imported rclpy) have probes.
    testing = sys.modules.get("contingency_testing.stack")
    if testing is None:
        return
    found = testing.unexpected_exceptions()
    if found:
        pytest.fail(f"nodes reported unexpected exceptions in callbacks {when}:\n"
                    + "\n".join(found), pytrace=False)


@pytest.fixture(autouse=True)
def no_unexpected_node_exceptions() -> Iterator[None]:
    """System tests fail if any node reported an unexpected exception in a callback (ERROR
    ``<node>: callback_exception`` on /diagnostics, received by a ``Probe``): expected bad input
    is a WARN refusal, an exception is a bug."""
    yield
    _fail_on_node_exceptions("during this test")


@pytest.fixture(scope="module", autouse=True)
def no_unexpected_node_exceptions_in_module() -> Iterator[None]:
    """The same after a module's fixtures are torn down (a module-scoped stack's last words)."""
    yield
    _fail_on_node_exceptions("while this module's stack ran")

