"""The compiled kernels' packed constants: every kernel reads ``params`` through the named
indices derived from ``STEP_PARAMS`` / ``OBSERVATION_PARAMS``, so reordering a tuple cannot
silently make a kernel read the wrong constant; and the simulator behaves as it did before the
indices were named."""

from __future__ import annotations

import ast
import hashlib
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numba
import numpy as np
import pytest
from builders import load_module
from numpy.typing import NDArray

from contingency_ros import dynamics, rollouts, scripted
from contingency_ros.rollouts import Policy
from contingency_ros.simulator import Simulator

PACKAGE = Path(dynamics.__file__).resolve().parent
TUPLES = {"P_": "STEP_PARAMS", "OBS_": "OBSERVATION_PARAMS"}
PACKERS = {"STEP_PARAMS": "pack_step_params", "OBSERVATION_PARAMS": "pack_observation_params"}

# ``behaviour_digest(sim)`` on the packaged scenario, computed on the code before the indices
# were named (positional ``params[i]``). Any change to the dynamics, the rewards, the episode
# ends, the observation, the rollouts or the scripted policies changes it.
BEHAVIOUR_DIGEST = "9c87fff7afe655bda609365caf5f9562943163da05c821684eff8d9385512604"


def constants(module: ModuleType, prefix: str) -> dict[str, int]:
    pattern = re.compile(rf"^{prefix}[A-Z0-9_]+$")
    return {k: v for k, v in vars(module).items() if pattern.match(k)}


# ------------------------------------------------------------------------------ the names
@pytest.mark.parametrize("prefix", list(TUPLES))
def test_constants_cover_every_name_exactly_once(prefix: str) -> None:
    names: tuple[str, ...] = getattr(dynamics, TUPLES[prefix])
    assert len({n.upper() for n in names}) == len(names)
    want = {f"{prefix}{n.upper()}": i for i, n in enumerate(names)}
    assert constants(dynamics, prefix) == want
    assert all(type(v) is int for v in constants(dynamics, prefix).values())


@pytest.mark.parametrize("prefix", list(TUPLES))
def test_each_constant_reads_its_own_names_value(prefix: str) -> None:
    names: tuple[str, ...] = getattr(dynamics, TUPLES[prefix])
    packed = getattr(dynamics, PACKERS[TUPLES[prefix]])(
        **{n: 1000.0 + i for i, n in enumerate(names)})
    for i, n in enumerate(names):
        assert packed[getattr(dynamics, f"{prefix}{n.upper()}")] == 1000.0 + i, n
    # The same through numba, which freezes module-level ints into the compiled code as the
    # kernels use them.
    body = ", ".join(f"params[dynamics.{prefix}{n.upper()}]" for n in names)
    scope: dict[str, Any] = {"dynamics": dynamics}
    exec(f"def read(params):\n    return ({body},)\n", scope)
    read = numba.njit(scope["read"])
    assert read(packed) == tuple(1000.0 + i for i in range(len(names)))


@pytest.mark.parametrize("path", [PACKAGE / "dynamics.py", PACKAGE / "rollouts.py"],
                         ids=["dynamics", "rollouts"])
def test_kernels_index_params_only_by_name(path: Path) -> None:
    """No ``params[20]``: an index into a packed array is its tuple's named constant."""
    allowed = {"params": set(constants(dynamics, "P_")),
               "obs_params": set(constants(dynamics, "OBS_"))}
    reads = 0
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) \
                and node.value.id in allowed:
            reads += 1
            index = node.slice
            assert isinstance(index, ast.Name) and index.id in allowed[node.value.id], (
                f"{path.name}:{node.lineno}: {ast.unparse(node)} indexes {node.value.id} by "
                f"position; use its named constant")
    assert reads > 0


def test_no_module_indexes_packed_params_by_position() -> None:
    """Anywhere in the package (a new kernel elsewhere included): no ``params[3]``,
    ``step_params[20]``, ``sim.observation_params[6]``."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Subscript):
                continue
            base = node.value
            name = base.id if isinstance(base, ast.Name) else (
                base.attr if isinstance(base, ast.Attribute) else "")
            index = node.slice
            if name.endswith("params") and isinstance(index, ast.Constant) \
                    and isinstance(index.value, int):
                found.append(f"{path.relative_to(PACKAGE)}:{node.lineno}: {ast.unparse(node)}")
    assert not found, "index packed params by their named constants: " + "; ".join(found)


# ------------------------------------------------------------------ a reordered tuple
def reordered_dynamics(tmp_path: Path, orders: Mapping[str, Sequence[str]],
                       sabotage: tuple[str, str] | None = None) -> ModuleType:
    """A copy of ``dynamics.py`` with its parameter tuples rewritten in ``orders`` (compiled
    afresh, no disk cache), imported as its own module; ``sabotage`` is a (old, new) text
    replacement applied to the copy."""
    source = Path(dynamics.__file__).read_text()
    lines = source.splitlines(keepends=True)
    assigns: dict[str, ast.Assign] = {}
    for node in ast.parse(source).body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1:
            target = node.targets[0]
            if isinstance(target, ast.Name) and target.id in orders:
                assigns[target.id] = node
    assert assigns.keys() == orders.keys()
    for name, a in sorted(assigns.items(), key=lambda item: -item[1].lineno):
        assert a.end_lineno is not None and a.col_offset == 0
        lines[a.lineno - 1:a.end_lineno] = [f"{name} = {tuple(orders[name])!r}\n"]
    text = "".join(lines)
    assert text.count("cache=True") > 3
    text = text.replace("cache=True", "cache=False")
    if sabotage is not None:
        assert sabotage[0] in text
        text = text.replace(sabotage[0], sabotage[1])
    module_name = f"reordered_dynamics_{tmp_path.name}"
    path = tmp_path / f"{module_name}.py"
    path.write_text(text)
    return load_module(path, module_name)


def distinct_values(names: tuple[str, ...], packed: NDArray[np.float64]) -> dict[str, float]:
    """The scenario's constants by name, nudged apart where two coincide (the ego's top speed
    and the IDM's hardest braking are both 9, ...): a kernel reading the wrong one of two
    equal constants would go unnoticed."""
    values: dict[str, float] = {}
    for name, value in zip(names, packed.tolist(), strict=True):
        while value in values.values():
            value *= 1.0625
        values[name] = value
    return values


def run_batch(module: ModuleType, sim: Simulator, step_values: dict[str, float],
              obs_values: dict[str, float]) -> list[NDArray[Any]]:
    """Every output of ``module``'s kernels over a seeded batch of episodes."""
    step_params = module.pack_step_params(**step_values)
    obs_params = module.pack_observation_params(**obs_values)
    rng = np.random.default_rng(77)
    b = 96
    s = sim.sample_initial_state(rng, b, p_aggressive=0.5)
    active = np.ones(b, dtype=bool)
    braking = np.arange(b) % 3 == 0                  # stand before the zone: truncated
    record: list[NDArray[Any]] = []
    while active.any():
        obs = np.empty((b, sim.observation_size), dtype=np.float32)
        module.observation_kernel(s.ego_s_m, s.ego_v_mps, s.target_d_m, s.target_v_mps, obs,
                                  obs_params)
        yielding = np.empty(s.target_d_m.shape, dtype=bool)
        module.yielding_kernel(s.ego_s_m, s.ego_v_mps, s.target_d_m, s.behaviour, yielding,
                               step_params)
        action = np.where(braking, 0, rng.integers(0, sim.n_actions, b))
        out = [np.empty(b, dtype=bool) for _ in range(3)] + [np.empty(b)]
        module.step_kernel(s.ego_s_m, s.ego_v_mps, s.target_d_m, s.target_v_mps,
                           s.target_desired_v_mps, s.behaviour, sim.accelerations_mps2[action],
                           active, *out, s.decision_index, s.score, sim.table.d_lo_m,
                           sim.table.d_hi_m, step_params)
        record += [obs, yielding, *out, s.ego_s_m.copy(), s.target_d_m.copy(),
                   s.target_v_mps.copy(), s.score.copy()]
        active &= ~(out[0] | out[1] | out[2])
    return record


@pytest.fixture(scope="module")
def original_run(sim: Simulator) -> tuple[dict[str, float], dict[str, float],
                                          list[NDArray[Any]]]:
    step_values = distinct_values(dynamics.STEP_PARAMS, sim.step_params)
    obs_values = distinct_values(dynamics.OBSERVATION_PARAMS, sim.observation_params)
    return step_values, obs_values, run_batch(dynamics, sim, step_values, obs_values)


def rotated(names: tuple[str, ...]) -> tuple[str, ...]:
    """Every name one place on: no index stays where it was."""
    return names[1:] + names[:1]


def test_the_original_run_exercises_every_branch(
        original_run: tuple[dict[str, float], dict[str, float], list[NDArray[Any]]]) -> None:
    step_values, obs_values, record = original_run
    assert len(set(step_values.values())) == len(step_values)
    assert len(set(obs_values.values())) == len(obs_values)
    per_step = 10
    collided, success, truncated = (np.concatenate(record[i::per_step]) for i in (2, 3, 4))
    yielding = np.concatenate(record[1::per_step])
    padded = np.concatenate(record[0::per_step])[:, -1] == np.float32(
        obs_values["absent_v"] / obs_values["speed_scale"])
    assert collided.sum() and success.sum() and truncated.sum() and yielding.sum()
    assert padded.sum()                               # some slots hold the filler


def test_kernels_follow_a_reordered_tuple(
        tmp_path: Path, sim: Simulator,
        original_run: tuple[dict[str, float], dict[str, float], list[NDArray[Any]]]) -> None:
    step_values, obs_values, want = original_run
    orders = {"STEP_PARAMS": rotated(dynamics.STEP_PARAMS),
              "OBSERVATION_PARAMS": rotated(dynamics.OBSERVATION_PARAMS)}
    moved = reordered_dynamics(tmp_path, orders)
    for prefix in TUPLES:
        ours, theirs = constants(dynamics, prefix), constants(moved, prefix)
        assert ours.keys() == theirs.keys()
        assert all(ours[k] != theirs[k] for k in ours)            # every index moved ...
    got = run_batch(moved, sim, step_values, obs_values)
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):                       # ... and nothing else
        np.testing.assert_array_equal(a, b)


def test_a_positional_index_breaks_the_reordered_run(
        tmp_path: Path, sim: Simulator,
        original_run: tuple[dict[str, float], dict[str, float], list[NDArray[Any]]]) -> None:
    """The previous test can fail: a kernel still reading ``obs_params[6]`` (absent_v's
    place before the reordering) gives other observations."""
    step_values, obs_values, want = original_run
    position = dynamics.OBSERVATION_PARAMS.index("absent_v")
    orders = {"STEP_PARAMS": dynamics.STEP_PARAMS,
              "OBSERVATION_PARAMS": rotated(dynamics.OBSERVATION_PARAMS)}
    broken = reordered_dynamics(tmp_path, orders,
                                ("obs_params[OBS_ABSENT_V]", f"obs_params[{position}]"))
    got = run_batch(broken, sim, step_values, obs_values)
    assert any(not np.array_equal(a, b) for a, b in zip(got, want, strict=True))


# ------------------------------------------------------------------ behaviour unchanged
def behaviour_digest(sim: Simulator) -> str:
    """SHA-256 of everything a seeded batch of episodes and one planner rollout produce."""
    h = hashlib.sha256()

    def put(*arrays: NDArray[Any]) -> None:
        for a in arrays:
            a = np.ascontiguousarray(a)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())

    rng = np.random.default_rng(20240611)
    b = 96
    state = sim.sample_initial_state(rng, b, p_aggressive=0.5)
    start = state.copy()
    active = np.ones(b, dtype=bool)
    # A third of the egos brake throughout: they stand before the zone and reach the episode
    # limit (max_decisions, the truncation reward), the others collide or get through.
    braking = np.arange(b) % 3 == 0
    while active.any():
        put(sim.observation(state), sim.cooperative_yielding(state))
        actions = np.where(braking, 0, rng.integers(0, sim.n_actions, b))
        out = sim.step(state, actions, active)
        put(out.reward, out.collided, out.success, out.truncated)
        active &= ~(out.terminated | out.truncated)
    for name in ("ego_s_m", "ego_v_mps", "target_d_m", "target_v_mps", "decision_index",
                 "score"):
        put(getattr(state, name))
    # The planner's rollouts near the episode limit, so that max_decisions ends some.
    late = start.take(np.array([1]))
    late.decision_index[:] = sim.scenario.timing.max_decisions - 12
    mu = (rng.random((64, late.target_count)) < 0.5).astype(np.int8)
    policies: list[Policy] = [scripted.go_policy(sim), scripted.StopBeforeConflictPolicy(sim),
                scripted.GapAcceptancePolicy(sim, gap_s=1.0), scripted.SafeFallbackPolicy(sim)]
    res = rollouts.rollout(sim, late, mu, np.ones(64), policies, horizon_decisions=30)
    assert res.decisions == 12                       # the episode limit ended the rollouts
    put(res.configurations, res.weights, res.collided, res.clear_decisions,
        np.array([res.decisions, res.simulated_rows, res.shared_rows, res.policy_rows]))
    return h.hexdigest()


def test_simulator_behaviour_is_unchanged(sim: Simulator) -> None:
    assert behaviour_digest(sim) == BEHAVIOUR_DIGEST
