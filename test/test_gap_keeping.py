"""The planner's allowance for followers that keep their gap (``planner.unexplained_gap_keeping``):
IDM brakes a follower already near its desired gap, a Krauss driver (SUMO's) keeps its speed
there. Once the estimator finds a target whose motion the model did not predict, the planner
also rolls out with every target that can still reach the ego braking only inside the desired
gap, and judges each policy by the worse of the two; the simulator and the estimator never use
it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from builders import make_state

from contingency_ros.belief import Belief
from contingency_ros.controller import HierarchicalController
from contingency_ros.dynamics import advance_env
from contingency_ros.episodes import (
    episode_initial_state,
    perception_rng,
    planner_rng,
    run_hcontrol_episode,
)
from contingency_ros.estimation import SceneEstimator
from contingency_ros.evaluation import HCONTROL_POLICIES, load_policies
from contingency_ros.model_error import ModelErrorReport
from contingency_ros.planner import ContingencyPlanner
from contingency_ros.rollouts import rollout
from contingency_ros.scenario import load_scenario
from contingency_ros.scripted import StopBeforeConflictPolicy, go_policy
from contingency_ros.simulator import AGGRESSIVE, Simulator

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator(load_scenario())


def follower_speed_after(sim: Simulator, gap_m: float, keeping: bool) -> float:
    """The follower's speed after one decision: leader and follower at 9.1 m/s (desired 9.2),
    ``gap_m`` bumper to bumper, the ego standing far from the conflict point."""
    n = sim.scenario.targets.count
    length = sim.scenario.vehicles.length_m
    d = [50.0, 50.0 + length + gap_m] + [200.0 + 20.0 * k for k in range(n - 2)]
    st = make_state(0.0, 0.0, d, [AGGRESSIVE] * n, v=9.1)
    st.target_desired_v_mps[0, :2] = 9.2
    flags = np.zeros(n)
    flags[1] = 1.0 if keeping else 0.0
    advance_env(0, st.ego_s_m, st.ego_v_mps, st.target_d_m, st.target_v_mps,
                st.target_desired_v_mps, st.behaviour, 0.0, sim.table.d_lo_m, sim.table.d_hi_m,
                sim.step_params, np.empty(n), np.zeros(n, dtype=np.bool_), np.zeros(n), flags)
    return float(st.target_v_mps[0, 1])


def test_a_gap_keeping_follower_keeps_its_speed_where_idm_brakes(sim: Simulator) -> None:
    # 13 m at 9.1 m/s: more than IDM's desired gap s0 + vT = 11.1 m, yet IDM brakes.
    assert follower_speed_after(sim, 13.0, keeping=False) < 9.1 - 0.2
    assert follower_speed_after(sim, 13.0, keeping=True) >= 9.1
    # Inside the desired gap both brake; the gap keeper by a ∙ ((s*/g)² − 1), less than IDM.
    idm, keeper = (follower_speed_after(sim, 6.0, keeping=k) for k in (False, True))
    assert idm < keeper < 9.1


def test_rollouts_see_a_gap_keeping_follower_arrive_sooner(sim: Simulator) -> None:
    """The state one decision before a SUMO collision (validation seed 1000): the ego at
    13.4 m, 8.5 m/s going for the gap ahead of an aggressive follower 23.9 m out. Under IDM the
    follower brakes for its leader and the gap holds; keeping its gap, it does not."""
    n = sim.scenario.targets.count
    st = make_state(13.4, 8.5, [5.3, 23.9] + [80.0 + 20.0 * k for k in range(n - 2)],
                    [AGGRESSIVE] * n)
    st.target_v_mps[0, :2] = [9.8, 9.1]
    st.target_desired_v_mps[0, :2] = [9.8, 9.2]
    mu = np.ones((1, n), dtype=np.int8)
    follower = np.arange(n) == 1
    go = [go_policy(sim)]
    assert rollout(sim, st, mu, np.ones(1), go, 20).collision_rates()[0] == 0.0
    assert rollout(sim, st, mu, np.ones(1), go, 20,
                   gap_keeping=follower).collision_rates()[0] == 1.0
    with pytest.raises(ValueError, match="gap_keeping must be"):
        rollout(sim, st, mu, np.ones(1), go, 20, gap_keeping=follower[:3])


def test_a_model_in_doubt_is_judged_by_the_worse_of_two_drivers(sim: Simulator) -> None:
    """Once some target's motion is unpredicted, each policy's estimate is the worse of IDM and
    every target that can still reach the ego keeping its gap: here the leader is flagged and
    the follower (not flagged) is the one that keeps its gap and closes the ego's gap."""
    n = sim.scenario.targets.count
    st = make_state(13.4, 8.5, [5.3, 23.9] + [80.0 + 20.0 * k for k in range(n - 2)],
                    [AGGRESSIVE] * n)
    st.target_v_mps[0, :2] = [9.8, 9.1]
    st.target_desired_v_mps[0, :2] = [9.8, 9.2]
    belief = Belief(np.tile([[1e-6, 1.0 - 1e-6]], (n, 1)), 0.01)
    leader = np.arange(n) == 0
    policies = [go_policy(sim), StopBeforeConflictPolicy(sim)]

    def rates(planner: ContingencyPlanner, unpredicted: np.ndarray) -> np.ndarray:
        report = ModelErrorReport(np.where(unpredicted, 1.0, -1.0), unpredicted, unpredicted)
        return planner.decide(st, belief, policies, np.random.default_rng(0),
                              model_error=report).collision_rate

    on = ContingencyPlanner(sim)
    off = ContingencyPlanner(Simulator(load_scenario(
        None, ["planner.unexplained_gap_keeping=false"])))
    np.testing.assert_array_equal(rates(on, np.zeros(n, dtype=bool)), [0.0, 0.0])  # IDM
    np.testing.assert_array_equal(rates(off, leader), [0.0, 0.0])     # switched off: IDM
    doubt = rates(on, leader)
    assert doubt[0] > 0.5 and doubt[1] == 0.0    # going collides with a gap keeper; waiting not
    # The worse of the two models, policy by policy: never below IDM's estimate.
    relevant = st.target_d_m[0] >= sim.table.clear_d_m
    mu = np.ones((1, n), dtype=np.int8)
    kept = rollout(sim, st, mu, np.ones(1), policies, 20, gap_keeping=relevant)
    idm = rollout(sim, st, mu, np.ones(1), policies, 20)
    assert (kept.collision_rates() >= idm.collision_rates()).all()


def test_gap_keeping_changes_nothing_where_the_model_is_exact() -> None:
    """The packaged world with exact readings never flags a target, so H-control + init. (π*,
    π1, π2) drives the same episodes with and without it (validation seed 1001)."""
    results = []
    for keeping in ("true", "false"):
        model = Simulator(load_scenario(None, [f"planner.unexplained_gap_keeping={keeping}"]))
        policies = list(load_policies(model.scenario, MODELS,
                                      HCONTROL_POLICIES["hcontrol_rbinit_pi1_pi2"]).values())
        ctrl = HierarchicalController(model, policies, np.random.default_rng(0),
                                      ContingencyPlanner(model), SceneEstimator(model))
        world = Simulator(load_scenario())
        out = []
        for k in range(6):
            ctrl.rng = planner_rng(1001, k)
            out.append(run_hcontrol_episode(world, ctrl, episode_initial_state(world, 1001, k),
                                            k, perception_rng(1001, k), seed=1001))
        results.append(out)
    assert results[0] == results[1]
    assert any(r.success for r in results[0])
