"""World and model apart: world-only changes reach the world and never the planner's model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from contingency_ros import evaluation
from contingency_ros.cli import eval as eval_cli
from contingency_ros.episodes import run_hcontrol, sample_initial_configurations
from contingency_ros.evaluation import (
    EvalSpec,
    check_world_matches_model,
    evaluate,
    evaluate_run,
    load_policies,
)
from contingency_ros.perception import Perception
from contingency_ros.planner import ContingencyPlanner
from contingency_ros.scenario import ScenarioError, load_scenario
from contingency_ros.simulator import Simulator
from contingency_ros.worlds import PackagedWorld, WorldError, make_world

MODELS = Path(__file__).resolve().parents[1] / "models"
SLOWER = ["targets.desired_speed_min_mps=6", "targets.desired_speed_max_mps=8"]


def test_world_only_overrides_leave_the_planners_model_untouched(monkeypatch):
    model = load_scenario()
    world = load_scenario(None, SLOWER)
    built: list[tuple[str, str]] = []   # (what, scenario digest) of every model-side object
    for name in ("ContingencyPlanner", "SceneEstimator"):
        cls = getattr(evaluation, name)

        def spy(sim, *a, _cls=cls, _name=name, **kw):
            built.append((_name, sim.scenario.digest()))
            return _cls(sim, *a, **kw)
        monkeypatch.setattr(evaluation, name, spy)
    spec = EvalSpec(model, MODELS, (5,), 4, ("pi1_rbinit", "hcontrol_rbinit"),
                    world_scenario=world)
    result = evaluate(spec)
    assert built and {d for _, d in built} == {model.digest()}
    assert result["scenario_sha256"] == model.digest() == load_scenario().digest()
    assert result["world_scenario_sha256"] == world.digest() != model.digest()
    # The world drew its own traffic: the slower drivers of the world scenario.
    initial = sample_initial_configurations(Simulator(world), 4, 5)
    assert initial.target_desired_v_mps.max() <= 8.0


def test_the_planners_rollouts_do_not_depend_on_the_world():
    """The same estimate gives the same rollouts (collision rates, bit for bit) whatever world
    the episode runs in: the planner reads only its model."""
    model = Simulator(load_scenario())
    state = sample_initial_configurations(model, 1, 11)
    from contingency_ros.estimation import SceneEstimator

    policies = list(load_policies(model.scenario, MODELS, ["pi_star", "pi1_rbinit"]).values())
    rates = []
    for world_scenario in (model.scenario, load_scenario(None, SLOWER)):
        world = Simulator(world_scenario)
        estimator = SceneEstimator(model)
        estimate = estimator.update(Perception(world).sense(state, None))
        decision = ContingencyPlanner(model).decide(estimate.state, estimate.belief, policies,
                                                    np.random.default_rng(3))
        rates.append(decision.collision_rate)
    np.testing.assert_array_equal(rates[0], rates[1])


def test_world_equal_to_model_reproduces_the_single_scenario_results():
    model = load_scenario()
    base = EvalSpec(model, MODELS, (2,), 6, ("pi_star", "hcontrol_rbinit"))
    same = EvalSpec(model, MODELS, (2,), 6, ("pi_star", "hcontrol_rbinit"),
                    world_scenario=load_scenario())
    a, b = evaluate_run(base, 2), evaluate_run(same, 2)
    assert a == b


def test_a_world_only_change_changes_the_episodes():
    model = load_scenario()
    policies = load_policies(model, MODELS, ["pi_star", "pi1_rbinit"])
    sim = Simulator(model)
    slower = PackagedWorld(load_scenario(None, SLOWER))
    init_model = sample_initial_configurations(sim, 6, 4)
    init_world = sample_initial_configurations(slower.sim, 6, 4)
    same = run_hcontrol(sim, list(policies.values()), init_model, 4)
    other = run_hcontrol(slower, list(policies.values()), init_world, 4, model=sim)
    assert [r.score for r in same] != [r.score for r in other]


def test_traffic_mix_is_a_world_setting():
    world = Simulator(load_scenario(None, ["traffic.p_aggressive=1.0"]))
    assert sample_initial_configurations(world, 20, 0).behaviour.all()
    with pytest.raises(ScenarioError, match=r"traffic\.p_aggressive"):
        load_scenario(None, ["traffic.p_aggressive=1.5"])
    # The mix is not part of what the policies were trained on.
    assert world.scenario.policy_digest() == load_scenario().policy_digest()


def test_a_sensor_noisier_than_it_states_reports_the_stated_variance():
    sim = Simulator(load_scenario(None, ["perception.speed_noise_std_mps=0.5",
                                         "perception.reported_speed_noise_std_mps=0.25"]))
    state = sample_initial_configurations(sim, 1, 0)
    scene = Perception(sim).sense(state, np.random.default_rng(0))
    np.testing.assert_allclose(scene.target_v_var_m2ps2, 0.25 ** 2)
    assert np.abs(scene.target_v_mps - state.target_v_mps[0, scene.target_id]).max() > 0.3


# ----------------------------------------------------------------------------- bad input
def test_an_unknown_world_is_named():
    with pytest.raises(WorldError, match=r"unknown world 'mars'.*packaged, sumo"):
        make_world("mars", load_scenario())
    spec = EvalSpec(load_scenario(), MODELS, (0,), 1, ("pi_star",), world="mars")
    with pytest.raises(WorldError, match="mars"):
        evaluate(spec)


def test_a_world_whose_observation_layout_differs_is_refused(capsys):
    with pytest.raises(ScenarioError, match=r"observation.targets_observed' = 3 .* model's 4"):
        check_world_matches_model(load_scenario(None, ["observation.targets_observed=3"]),
                                  load_scenario())
    code = eval_cli.main(["--configs", "1", "--seeds", "0", "--world-set",
                          "observation.absent_target_distance_m=80"])
    assert code == 2
    assert "observation.absent_target_distance_m' = 80" in capsys.readouterr().err


def test_sumo_driver_needs_the_sumo_world():
    spec = EvalSpec(load_scenario(), MODELS, (0,), 1, ("sumo_driver",))
    with pytest.raises(WorldError, match="sumo_driver drives only in world 'sumo'"):
        evaluate(spec)


def test_a_packaged_world_refuses_a_missing_action():
    world = PackagedWorld(load_scenario())
    with pytest.raises(WorldError, match="call reset first"):
        _ = world.state
    world.reset(sample_initial_configurations(world.sim, 1, 0), 0, 0)
    with pytest.raises(WorldError, match="no driver of its own"):
        world.step(None)
    with pytest.raises(WorldError, match="action index 9 out of range"):
        world.step(9)


def test_eval_cli_writes_world_and_model(tmp_path):
    out = tmp_path / "r.json"
    assert eval_cli.main(["--configs", "2", "--seeds", "0", "--controllers", "pi_star",
                          "--world-set", "targets.count=10", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["world_overrides"] == ["targets.count=10"]
    assert result["scenario_sha256"] == load_scenario().digest()
    assert result["world_scenario_sha256"] == load_scenario(None, ["targets.count=10"]).digest()


def test_hcontrol_in_sumo_makes_the_same_decisions_twice():
    pytest.importorskip("libsumo", reason="SUMO is not installed: pip install "
                        "'contingency_ros[sumo]'")
    model = Simulator(load_scenario())
    policies = list(load_policies(model.scenario, MODELS,
                                  ["pi_star", "pi1_rbinit", "pi2_rbinit"]).values())
    world = make_world("sumo", model.scenario)
    try:
        initial = sample_initial_configurations(world.sim, 4, 21)
        first = run_hcontrol(world, policies, initial, 21, model=model)
        again = run_hcontrol(world, policies, initial, 21, model=model)
    finally:
        world.close()
    assert first == again
    assert all(r.decisions > 0 for r in first)
