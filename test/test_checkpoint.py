"""Policy checkpoints: safetensors weights + JSON metadata, verified on load."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from contingency_ros.checkpoint import (
    FORMAT,
    CheckpointError,
    load_checkpoint,
    load_policy,
    q_values_match,
    save_policy,
    weights_digest,
)
from contingency_ros.greedy_policy import GreedyQPolicy
from contingency_ros.qnetwork import QNetwork
from contingency_ros.scenario import Scenario

MODELS = Path(__file__).resolve().parents[1] / "models"
TRAINING = {"total_steps": 123, "learning_rate": 0.001, "hidden_sizes": [32, 16]}


@pytest.fixture
def net(scenario: Scenario) -> QNetwork:
    torch.manual_seed(4)
    return QNetwork(scenario.observation.size, len(scenario.ego.accelerations_mps2), (32, 16))


@pytest.fixture
def saved(tmp_path: Path, net: QNetwork, scenario: Scenario) -> Path:
    return save_policy(tmp_path / "pi1", net, name="pi1", role="contingency", scenario=scenario,
                       training=TRAINING, seed=7, extra={"environment_steps": 99})


def observations(scenario: Scenario, n: int = 64) -> np.ndarray:
    return np.random.default_rng(0).normal(size=(n, scenario.observation.size)).astype(np.float32)


def header(weights: bytes) -> tuple[int, dict[str, Any]]:
    (n,) = struct.unpack("<Q", weights[:8])
    return n, json.loads(weights[8:8 + n])


def test_round_trip(saved: Path, net: QNetwork, scenario: Scenario) -> None:
    assert saved.suffix == ".safetensors" and saved.with_suffix(".json").is_file()
    ckpt = load_checkpoint(saved, scenario)
    obs = observations(scenario)
    with torch.no_grad():
        q = net(torch.as_tensor(obs)).numpy()
        q_loaded = ckpt.network()(torch.as_tensor(obs)).numpy()
    np.testing.assert_array_equal(q_loaded, q)
    pol = load_policy(saved, scenario)
    assert isinstance(pol, GreedyQPolicy)
    np.testing.assert_allclose(pol.q_values(obs), q, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(pol(obs), q.argmax(axis=1))
    assert q_values_match(ckpt, obs)
    for k, v in net.state_dict().items():
        np.testing.assert_array_equal(ckpt.weights[k], v.numpy())
    # Without a scenario the file is still verified (digest), only the fit is not checked.
    assert load_checkpoint(saved, None).digest == ckpt.digest


def test_metadata_fields(saved: Path, net: QNetwork, scenario: Scenario) -> None:
    meta = json.loads(saved.with_suffix(".json").read_text())
    assert meta["format"] == FORMAT
    assert meta["name"] == "pi1" and meta["role"] == "contingency"
    o = scenario.observation
    assert meta["observation"]["size"] == o.size
    assert meta["observation"]["features"][:2] == ["ego_progress", "ego_speed"]
    assert len(meta["observation"]["features"]) == o.size
    assert meta["observation"]["scales"] == {
        "ego_progress_m": o.ego_progress_scale_m, "speed_mps": o.speed_scale_mps,
        "target_distance_m": o.target_distance_scale_m,
        "absent_target_distance_m": o.absent_target_distance_m}
    assert meta["actions_mps2"] == list(scenario.ego.accelerations_mps2)
    assert meta["network"] == {"type": "mlp_relu", "observation_size": o.size,
                               "n_actions": len(scenario.ego.accelerations_mps2),
                               "hidden_sizes": [32, 16]}
    assert meta["scenario_sha256"] == scenario.policy_digest()
    assert meta["training"] == TRAINING
    assert meta["seed"] == 7
    assert meta["environment_steps"] == 99
    assert meta["weights_sha256"] == weights_digest(net.state_dict())
    ckpt = load_checkpoint(saved, scenario)
    assert (ckpt.name, ckpt.role, ckpt.digest) == ("pi1", "contingency", meta["weights_sha256"])


def test_weights_file_is_plain_safetensors(saved: Path, net: QNetwork) -> None:
    raw = saved.read_bytes()
    assert not raw.startswith(b"\x80")                  # no pickle protocol marker
    assert b"torch._utils" not in raw and b"_rebuild_tensor" not in raw
    n, head = header(raw)
    tensors = {k: v for k, v in head.items() if k != "__metadata__"}
    assert set(tensors) == set(net.state_dict())
    end = 0
    for k, info in tensors.items():
        assert info["dtype"] == "F32"
        assert info["shape"] == list(net.state_dict()[k].shape)
        end = max(end, info["data_offsets"][1])
    assert len(raw) == 8 + n + end                      # header length + JSON header + data


def test_save_refuses_bad_role(tmp_path: Path, net: QNetwork, scenario: Scenario) -> None:
    with pytest.raises(ValueError, match="role"):
        save_policy(tmp_path / "x", net, name="x", role="boss", scenario=scenario,
                    training={}, seed=0)


# ----------------------------------------------------------------------------------- refusals
def edit_metadata(saved: Path, change: Any) -> None:
    path = saved.with_suffix(".json")
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))


def test_refuses_tampered_weights(saved: Path, scenario: Scenario) -> None:
    raw = bytearray(saved.read_bytes())
    n, head = header(bytes(raw))
    name = next(k for k in head if k != "__metadata__")
    start = 8 + n + head[name]["data_offsets"][0]
    raw[start + 1] ^= 0x01                              # a weight changes, the file stays valid
    saved.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="digest"):
        load_checkpoint(saved, scenario)
    with pytest.raises(CheckpointError, match="modified"):
        load_policy(saved, None)


@pytest.mark.parametrize("garbage", ["truncated", "garbage", "empty"])
def test_refuses_unreadable_weights(saved: Path, scenario: Scenario, garbage: str) -> None:
    raw = saved.read_bytes()
    data = {"truncated": raw[: len(raw) // 2], "garbage": b"\x00\x01not a tensor file" * 10,
            "empty": b""}[garbage]
    saved.write_bytes(data)
    with pytest.raises(CheckpointError, match="not a valid safetensors"):
        load_checkpoint(saved, scenario)


def test_refuses_broken_json(saved: Path, scenario: Scenario) -> None:
    saved.with_suffix(".json").write_text('{"format": "contingency_ros.policy/1", ')
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_checkpoint(saved, scenario)


def test_refuses_wrong_format(saved: Path, scenario: Scenario) -> None:
    edit_metadata(saved, lambda m: m.update(format="contingency_ros.policy/0"))
    with pytest.raises(CheckpointError, match="format"):
        load_checkpoint(saved, scenario)
    saved.with_suffix(".json").write_text("[1, 2, 3]")
    with pytest.raises(CheckpointError, match="format"):
        load_checkpoint(saved, scenario)


@pytest.mark.parametrize("key", ["name", "role", "observation", "actions_mps2", "network",
                                 "scenario_sha256", "weights_sha256"])
def test_refuses_missing_key(saved: Path, scenario: Scenario, key: str) -> None:
    edit_metadata(saved, lambda m: m.pop(key))
    with pytest.raises(CheckpointError, match=f"lacks '{key}'"):
        load_checkpoint(saved, scenario)


def test_refuses_bad_role(saved: Path, scenario: Scenario) -> None:
    edit_metadata(saved, lambda m: m.update(role="pilot"))
    with pytest.raises(CheckpointError, match="role 'pilot'"):
        load_checkpoint(saved, scenario)


def test_refuses_other_network_shape(saved: Path, scenario: Scenario) -> None:
    edit_metadata(saved, lambda m: m["network"].update(hidden_sizes=[64, 64]))
    with pytest.raises(CheckpointError, match="do not fit"):
        load_checkpoint(saved, scenario)


@pytest.mark.parametrize(("change", "why"), [
    (lambda m: m["network"].update(n_actions=5), "shape"),
    (lambda m: m["network"].update(hidden_sizes=[32]), "unexpected layers.4.weight"),
    (lambda m: m["network"].update(hidden_sizes=[32, 16, 8]), "missing layers.6.weight"),
    (lambda m: m["network"].update(type="transformer"), "not an 'mlp_relu'"),
    (lambda m: m["network"].pop("hidden_sizes"), "incomplete"),
])
def test_network_mismatch_names_what_differs(saved: Path, scenario: Scenario,
                                             change: Any, why: str) -> None:
    edit_metadata(saved, change)
    with pytest.raises(CheckpointError, match=why):
        load_checkpoint(saved, scenario)


@pytest.mark.parametrize(("dtype", "why"), [(torch.bfloat16, "dtype 'BF16'"),
                                             (torch.float64, "is float64, expected float32")])
def test_refuses_weights_of_another_dtype(saved: Path, scenario: Scenario, net: QNetwork,
                                          dtype: torch.dtype, why: str) -> None:
    from safetensors.torch import save
    tensors = {k: v.detach().to(dtype) for k, v in net.state_dict().items()}
    saved.write_bytes(save(tensors))
    edit_metadata(saved, lambda m: m.update(weights_sha256=weights_digest(tensors)
                                            if dtype != torch.bfloat16 else "0" * 64))
    with pytest.raises(CheckpointError, match=why):
        load_checkpoint(saved, scenario)


def test_loading_needs_no_torch(saved: Path) -> None:
    """A policy node loads and runs a checkpoint without importing torch (its import costs
    a second or more at every start)."""
    code = ("import sys; from contingency_ros.checkpoint import load_policy; "
            f"p = load_policy({str(saved)!r}, None); "
            "import numpy as np; print(p(np.zeros((3, p.observation_size), np.float32))); "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.split("\n")
    assert out[-2] == "False", out


@pytest.mark.parametrize("name", ["pi_star", "pi1", "pi1_rbinit", "pi2_rbinit"])
def test_shipped_digests_verify(name: str) -> None:
    """The digest is the one written when the models were trained (dtypes hashed under their
    torch names), recomputed here from numpy arrays."""
    ckpt = load_checkpoint(MODELS / f"{name}.safetensors", None)
    assert weights_digest(ckpt.weights) == ckpt.digest
    assert weights_digest({k: torch.from_numpy(v) for k, v in ckpt.weights.items()}) \
        == ckpt.digest


def test_refuses_other_scenario_unless_allowed(saved: Path, scenario: Scenario) -> None:
    other = scenario.replace(**{"targets.idm.time_headway_s": 1.5})
    assert other.digest() != scenario.digest()
    with pytest.raises(CheckpointError, match="scenario") as exc:
        load_checkpoint(saved, other)
    assert "allow another scenario" in str(exc.value)
    with pytest.raises(CheckpointError):
        load_policy(saved, other)
    ckpt = load_checkpoint(saved, other, allow_other_scenario=True)
    assert ckpt.role == "contingency"
    load_policy(saved, other, allow_other_scenario=True)


@pytest.mark.parametrize("change", [{"perception.speed_noise_std_mps": 0.5},
                                    {"belief.update": "consistency"},
                                    {"planner.samples": 50}])
def test_loads_under_other_sensor_belief_or_planner_settings(saved: Path, scenario: Scenario,
                                                             change: dict[str, object]) -> None:
    """Training reads neither perception nor belief nor planner: their values do not make a
    checkpoint another scenario's."""
    other = scenario.replace(**change)
    assert other.digest() != scenario.digest()
    assert other.policy_digest() == scenario.policy_digest()
    assert load_checkpoint(saved, other).role == "contingency"


@pytest.mark.parametrize("change", [{"observation.targets_observed": 3},
                                    {"observation.speed_scale_mps": 12.0},
                                    {"observation.absent_target_distance_m": 90.0}])
def test_refuses_other_observation_layout_even_if_allowed(
        saved: Path, scenario: Scenario, change: dict[str, Any]) -> None:
    other = scenario.replace(**change)
    for allow in (False, True):
        with pytest.raises(CheckpointError, match="observation layout"):
            load_checkpoint(saved, other, allow_other_scenario=allow)


def test_refuses_other_action_set_even_if_allowed(saved: Path, scenario: Scenario) -> None:
    other = scenario.replace(**{"ego.accelerations_mps2": [-4.0, -2.0, -1.0, 0.0, 1.0, 3.0]})
    for allow in (False, True):
        with pytest.raises(CheckpointError, match="actions"):
            load_checkpoint(saved, other, allow_other_scenario=allow)


def test_refuses_missing_files(saved: Path, scenario: Scenario, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        load_checkpoint(tmp_path / "nothing_here.safetensors", scenario)
    saved.with_suffix(".json").unlink()
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        load_checkpoint(saved, scenario)
