"""The baselines of contingency-eval: the time-margin gap-acceptance rule and pomdp-py's POMCP.

Every test drives the project's simulator with the shipped pi* (models/), no stand-ins."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from contingency_ros.baselines import (
    POMCP,
    TIME_MARGIN,
    PomcpParams,
    TimeMarginParams,
    TimeMarginRule,
    run_baseline_episode,
)
from contingency_ros.baselines.pomcp import PomcpController
from contingency_ros.checkpoint import load_policy
from contingency_ros.cli.eval import main
from contingency_ros.episodes import sample_initial_configurations, state_digest
from contingency_ros.evaluation import EvalSpec, evaluate
from contingency_ros.perception import Perception
from contingency_ros.planner import Policy
from contingency_ros.scenario import Scenario
from contingency_ros.simulator import AGGRESSIVE, SimState, Simulator

MODELS = Path(__file__).resolve().parents[1] / "models"
FAR_M = 400.0       # a target this far from the conflict point is no threat for the episode


@pytest.fixture(scope="module")
def pi_star(scenario: Scenario) -> Policy:
    return load_policy(MODELS / "pi_star.safetensors", scenario)


def scene_state(sim: Simulator, ego_s_m: float, ego_v_mps: float,
                targets: Sequence[tuple[float, float, int]]) -> SimState:
    """A state of batch 1: the ego at (s, v); each target (d, v, behaviour) at its desired
    speed, the scenario's other targets far away and aggressive."""
    s = sim.sample_initial_state(np.random.default_rng(0), 1)
    n = s.target_count
    d = np.full(n, FAR_M) + 50.0 * np.arange(n)
    v = np.full(n, 9.0)
    b = np.full(n, AGGRESSIVE, dtype=np.int8)
    for i, (d_i, v_i, b_i) in enumerate(targets):
        d[i], v[i], b[i] = d_i, v_i, b_i
    s.ego_s_m[:] = ego_s_m
    s.ego_v_mps[:] = ego_v_mps
    s.target_d_m[0] = d
    s.target_v_mps[0] = v
    s.target_desired_v_mps[0] = v
    s.behaviour[0] = b
    return s


# ------------------------------------------------------------------------------ time margin
def test_rule_commits_on_an_empty_road(sim: Simulator) -> None:
    rule = TimeMarginRule(sim)
    state = scene_state(sim, 0.0, sim.scenario.ego.initial_speed_mps, [])
    assert rule.act(Perception(sim).sense(state, None)) == rule.go_action
    result = run_baseline_episode(sim, rule, state, 0, 0)
    assert result.success and not result.collided
    assert len(result.decision_s) == result.decisions and min(result.decision_s) >= 0.0


def test_rule_waits_for_a_close_fast_target_then_goes(sim: Simulator) -> None:
    rule = TimeMarginRule(sim)
    # 28 m before the conflict point at 10 m/s: it is in the zone from about 2.3 s to 3.3 s,
    # while the accelerating ego, 24.5 m before the zone, would be in it from about 2.9 s.
    state = scene_state(sim, 0.0, 6.0, [(28.0, 10.0, AGGRESSIVE)])
    action = rule.act(Perception(sim).sense(state, None))
    assert action != rule.go_action
    assert sim.accelerations_mps2[action] <= 0.0
    result = run_baseline_episode(sim, rule, state, 0, 0)
    assert result.success and not result.collided
    # Going at once would have collided: the wait is what kept it safe.
    always_go = state.copy()
    while True:
        out = sim.step(always_go, np.array([rule.go_action]))
        if out.terminated[0] or out.truncated[0]:
            break
    assert out.collided[0]


def test_rule_brakes_harder_only_where_stopping_needs_it(sim: Simulator) -> None:
    rule = TimeMarginRule(sim, TimeMarginParams(margin_s=1.0, comfort_decel_mps2=1.0))
    enter = rule.zone_enter_s_m
    # Far from the zone: keeps its speed; 6 m from it at 6 m/s: needs 3 m/s^2, brakes at -4.
    assert rule.brake_action(0.0, 6.0) == rule.hold_action
    assert sim.accelerations_mps2[rule.brake_action(enter - 6.0, 6.0)] == -4.0
    # Stopped: waits in place.
    assert rule.brake_action(enter - 1.0, 0.0) == rule.hold_action
    # In the zone, it keeps going even with a target in the way.
    state = scene_state(sim, enter + 0.5, 3.0, [(6.0, 10.0, AGGRESSIVE)])
    assert rule.act(Perception(sim).sense(state, None)) == rule.go_action


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "1", True])
def test_rule_parameters_are_validated(bad: object) -> None:
    with pytest.raises(ValueError, match="positive number"):
        TimeMarginParams(margin_s=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="positive number"):
        TimeMarginParams(comfort_decel_mps2=bad)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------ POMCP
def about_to_cross(sim: Simulator) -> SimState:
    """The ego 4 m before the zone at 4 m/s; a target 8 m before the conflict point at 10 m/s
    occupies the zone from about 0.3 s to 1.3 s. The ego is too slow for a cooperative target
    to yield, so it crosses whatever its behaviour: only braking (-2 or -4 m/s^2) is safe."""
    return scene_state(sim, sim.table.zone_enter_s_m - 4.0, 4.0, [(8.0, 10.0, AGGRESSIVE)])


def test_only_braking_is_safe_in_the_crossing_scene(sim: Simulator) -> None:
    for action, accel in enumerate(sim.accelerations_mps2):
        state = about_to_cross(sim)
        collided = False
        for _ in range(6):      # this action for 3 s, the target has gone by then
            out = sim.step(state, np.array([action]))
            collided |= bool(out.collided[0])
        assert collided == (accel > -2.0), accel


def test_pomcp_waits_for_an_aggressive_target_about_to_cross(sim: Simulator,
                                                             pi_star: Policy) -> None:
    pomcp = PomcpController(sim, pi_star, PomcpParams(num_sims=300, particles=50))
    pomcp.reset_stream(0, np.random.default_rng(7))
    pomcp.reset()
    state = about_to_cross(sim)
    action = pomcp.act(Perception(sim).sense(state, None))
    assert sim.accelerations_mps2[action] <= -2.0
    pomcp.reset_stream(0, np.random.default_rng(7))
    result = run_baseline_episode(sim, pomcp, state, 0, 0)
    assert not result.collided and result.success


def test_pomcp_tree_holds_the_budget(sim: Simulator, pi_star: Policy) -> None:
    for budget in (40, 120):
        pomcp = PomcpController(sim, pi_star, PomcpParams(num_sims=budget, particles=20))
        pomcp.reset_stream(0, np.random.default_rng(1))
        pomcp.reset()
        state = sample_initial_configurations(sim, 1, 10)
        pomcp.act(Perception(sim).sense(state, None))
        assert pomcp.last_num_sims == budget
        tree = pomcp.last_tree
        assert tree is not None
        # The first simulation creates the root (pomdp-py counts no visit for it, and starts
        # every node at 0 visits); each later one passes through the root once and through
        # exactly one of its actions.
        visits = sum(tree[a].num_visits for a in tree.children)  # type: ignore[attr-defined]
        assert len(tree.children) == sim.n_actions  # type: ignore[attr-defined]
        assert visits == tree.num_visits == budget - 1  # type: ignore[attr-defined]


def test_pomcp_time_budget_bounds_the_decision(sim: Simulator, pi_star: Policy) -> None:
    pomcp = PomcpController(sim, pi_star, PomcpParams(time_s=0.05, particles=20))
    pomcp.reset_stream(0, np.random.default_rng(1))
    pomcp.reset()
    result = run_baseline_episode(sim, pomcp, sample_initial_configurations(sim, 1, 11), 0, 11)
    assert result.decisions == len(result.decision_s)
    # pomdp-py searches until the budget is spent, finishing the simulation under way (on this
    # shared machine that can take a while longer, hence the loose upper bound).
    assert 0.05 <= min(result.decision_s) and float(np.median(result.decision_s)) < 2.0


@pytest.mark.parametrize("kwargs", [{"num_sims": 0}, {"num_sims": -3}, {"time_s": 0.0},
                                    {"time_s": -0.5}, {"particles": 0},
                                    {"num_sims": 10, "time_s": 1.0}])
def test_pomcp_budget_is_validated(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        PomcpParams(**kwargs)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------- evaluation
def test_baselines_drive_the_same_initial_configurations(scenario: Scenario, sim: Simulator,
                                                         tmp_path: Path) -> None:
    seed, configs = 10, 2
    out = tmp_path / "eval.json"
    rc = main(["--controllers", "pi_star", "hcontrol_rbinit", TIME_MARGIN, POMCP,
               "--seeds", str(seed), "--configs", str(configs), "--samples", "20",
               "--pomcp-sims", "20", "--jobs", "1", "--models", str(MODELS),
               "--json", str(out)])
    assert rc == 0
    table = json.loads(out.read_text())["controllers"]
    digests = {c: e["initial_states_sha256"] for c, e in table.items()}
    assert len(set(digests.values())) == 1, digests
    # ... and they are the episodes of the evaluation distribution, recomputed here.
    initial = sample_initial_configurations(sim, configs, seed)
    h = hashlib.sha256()
    for i in range(configs):
        h.update(state_digest(initial.take(np.array([i]))).encode())
    assert digests[TIME_MARGIN] == h.hexdigest()
    for c in ("hcontrol_rbinit", TIME_MARGIN, POMCP):
        e = table[c]
        assert 0.0 <= e["decision_ms_p50"] <= e["decision_ms_p99"]
        for key in ("success_rate", "collision_rate", "timeout_rate", "avg_score"):
            assert key in e
    assert table[POMCP]["pomcp_budget"] == "20 sims"
    # A different episode set gives a different digest: the check can fail.
    other = evaluate(EvalSpec(scenario, MODELS, (seed + 1,), configs, (TIME_MARGIN,)))
    assert other["controllers"][TIME_MARGIN]["initial_states_sha256"] != digests[TIME_MARGIN]


@pytest.mark.parametrize("argv, named", [
    (["--pomcp-sims", "0"], "'0'"),
    (["--pomcp-sims", "-5"], "'-5'"),
    (["--pomcp-sims", "many"], "'many'"),
    (["--pomcp-time-s", "0"], "'0'"),
    (["--pomcp-time-s", "-0.5"], "'-0.5'"),
    (["--time-margin-s", "abc"], "'abc'"),
    (["--time-margin-s", "nan"], "'nan'"),
    (["--time-margin-s", "0"], "'0'"),
    (["--comfort-decel", "-2"], "'-2'"),
    (["--comfort-decel", "fast"], "'fast'"),
])
def test_bad_baseline_input_is_refused_naming_the_value(
        argv: list[str], named: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--controllers", TIME_MARGIN, "--configs", "1", "--seeds", "10"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert named in err and argv[0] in err, err


# ------------------------------------------------------------------------- the tuning script
TUNE = Path(__file__).resolve().parents[1] / "scripts" / "tune_time_margin.py"


def test_tuning_refuses_table1_seeds() -> None:
    proc = subprocess.run([sys.executable, str(TUNE), "--seeds", "3", "10"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "[3]" in proc.stderr and "Table 1" in proc.stderr


def test_tuning_prints_its_table_and_choice(tmp_path: Path) -> None:
    out = tmp_path / "sweep.json"
    proc = subprocess.run([sys.executable, str(TUNE), "--seeds", "10", "--configs", "3",
                           "--margins", "0.5", "3", "--decels", "1", "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("| 0.5 | 1 |") == 1 and proc.stdout.count("| 3 | 1 |") == 1
    sweep = json.loads(out.read_text())
    assert len(sweep["rows"]) == 2 and sweep["seeds"] == [10]
    assert sweep["chosen"] in [{"margin_s": r["margin_s"],
                                "comfort_decel_mps2": r["comfort_decel_mps2"]}
                               for r in sweep["rows"]]
