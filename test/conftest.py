"""Shared fixtures: the packaged scenario and one Simulator for the whole session.

Building a Simulator (its conflict table) costs ~50 ms and the first numba call compiles, so
both are built once. Neither is mutated by the tests: ``Scenario`` is frozen and ``Simulator``
keeps no episode state (``SimState`` is passed in).
"""

from __future__ import annotations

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

