"""Policy checkpoints: weights in safetensors, metadata in a JSON file beside them.

``<name>.safetensors`` holds only tensors (no pickled objects). ``<name>.json`` holds the role,
the observation layout and action set the network was trained with, the network shape, the
scenario digest (``Scenario.policy_digest``: the sections training reads), the training
configuration, the seed, and the SHA-256 of the weights. Loading verifies all of it against
the scenario in use and refuses a mismatch with a message that says what differs.

Loading needs numpy and safetensors only, not torch (a policy node starts without paying for
it). Only ``save_policy`` (given training's torch network) and ``PolicyCheckpoint.network``
touch torch.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from safetensors import SafetensorError
from safetensors.numpy import load as load_safetensors_bytes
from safetensors.numpy import save as save_safetensors_bytes

from .greedy_policy import GreedyQPolicy, as_array, linear_weights
from .scenario import Scenario

if TYPE_CHECKING:
    from .qnetwork import QNetwork

FORMAT = "contingency_ros.policy/1"
ROLES = ("optimal", "contingency", "other")


class CheckpointError(ValueError):
    """A checkpoint is unreadable, tampered with, or does not fit the scenario in use."""


def observation_layout(scenario: Scenario) -> dict[str, Any]:
    o = scenario.observation
    return {
        "size": o.size,
        "features": ["ego_progress", "ego_speed"]
        + [f"target{k}_{f}" for k in range(o.targets_observed) for f in ("distance", "speed")],
        "scales": {"ego_progress_m": o.ego_progress_scale_m, "speed_mps": o.speed_scale_mps,
                   "target_distance_m": o.target_distance_scale_m,
                   "absent_target_distance_m": o.absent_target_distance_m},
    }


def weights_digest(tensors: Mapping[str, Any]) -> str:
    """SHA-256 over tensor names, dtypes, shapes and bytes, in name order. Tensors are numpy
    arrays or torch tensors; a dtype is hashed under its torch name (``torch.float32``), as the
    first checkpoints were, so every digest written so far still verifies."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        a = np.ascontiguousarray(as_array(tensors[name]))
        h.update(name.encode())
        h.update(f"torch.{a.dtype.name}".encode())
        h.update(str(tuple(a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def network_shape_errors(network: Mapping[str, Any], weights: Mapping[str, NDArray[Any]],
                         ) -> list[str]:
    """What keeps ``weights`` from being the declared ReLU MLP (``QNetwork``'s naming:
    ``layers.<2k>.weight`` [out, in] and ``layers.<2k>.bias`` [out], float32); empty if
    nothing."""
    try:
        sizes = [int(network["observation_size"]), *(int(h) for h in network["hidden_sizes"]),
                 int(network["n_actions"])]
    except (KeyError, TypeError, ValueError) as exc:
        return [f"the network description is incomplete ({exc!r})"]
    want: dict[str, tuple[int, ...]] = {}
    for k, (i, o) in enumerate(itertools.pairwise(sizes)):
        want[f"layers.{2 * k}.weight"] = (o, i)
        want[f"layers.{2 * k}.bias"] = (o,)
    errors = [f"missing {n}" for n in want if n not in weights]
    errors += [f"unexpected {n}" for n in weights if n not in want]
    for n, shape in want.items():
        if n in weights:
            a = weights[n]
            if tuple(a.shape) != shape:
                errors.append(f"{n} has shape {list(a.shape)}, expected {list(shape)}")
            if a.dtype != np.float32:
                errors.append(f"{n} is {a.dtype}, expected float32")
    return errors


@dataclass(frozen=True)
class PolicyCheckpoint:
    metadata: dict[str, Any]
    weights: dict[str, NDArray[np.float32]]     # QNetwork's naming, numpy

    @property
    def name(self) -> str:
        return str(self.metadata["name"])

    @property
    def role(self) -> str:
        return str(self.metadata["role"])

    @property
    def digest(self) -> str:
        return str(self.metadata["weights_sha256"])

    def network(self) -> QNetwork:
        """The torch network (imports torch): for training and for checks against it."""
        import torch

        from .qnetwork import QNetwork
        m = self.metadata["network"]
        net = QNetwork(int(m["observation_size"]), int(m["n_actions"]),
                       tuple(int(h) for h in m["hidden_sizes"]))
        net.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in self.weights.items()})
        return net

    def policy(self) -> GreedyQPolicy:
        return GreedyQPolicy(linear_weights(self.weights))


def save_policy(path: str | Path, net: QNetwork, *, name: str, role: str, scenario: Scenario,
                training: Mapping[str, Any], seed: int, extra: Mapping[str, Any] | None = None,
                ) -> Path:
    """Write ``path`` (.safetensors) and its .json; returns the weights path."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    weights_path = Path(path).with_suffix(".safetensors")
    tensors = {k: np.ascontiguousarray(as_array(v)) for k, v in net.state_dict().items()}
    metadata = {
        "format": FORMAT,
        "name": name,
        "role": role,
        "observation": observation_layout(scenario),
        "actions_mps2": list(scenario.ego.accelerations_mps2),
        "network": {"type": "mlp_relu", "observation_size": net.observation_size,
                    "n_actions": net.n_actions, "hidden_sizes": list(net.hidden_sizes)},
        "scenario_sha256": scenario.policy_digest(),
        "training": dict(training),
        "seed": seed,
        "weights_sha256": weights_digest(tensors),
        **(dict(extra) if extra else {}),
    }
    weights_path.parent.mkdir(parents=True, exist_ok=True)
    weights_path.write_bytes(save_safetensors_bytes(tensors))
    weights_path.with_suffix(".json").write_text(json.dumps(metadata, indent=2, sort_keys=True)
                                                 + "\n")
    return weights_path


def decode_checkpoint(weights: bytes, metadata_text: str, scenario: Scenario | None,
                      allow_other_scenario: bool = False, source: str = "checkpoint",
                      ) -> PolicyCheckpoint:
    """Verify and decode a checkpoint given as bytes + JSON text (files or messages)."""
    try:
        meta = json.loads(metadata_text)
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{source}: metadata is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{source}: metadata format is not {FORMAT!r}")
    for key in ("name", "role", "observation", "actions_mps2", "network", "scenario_sha256",
                "weights_sha256"):
        if key not in meta:
            raise CheckpointError(f"{source}: metadata lacks '{key}'")
    if meta["role"] not in ROLES:
        raise CheckpointError(f"{source}: role {meta['role']!r} is not one of {ROLES}")
    try:
        tensors = load_safetensors_bytes(weights)
    except KeyError as exc:        # safetensors.numpy has no array type for it (BF16, F8...)
        raise CheckpointError(f"{source}: weights hold a tensor dtype {exc} that a policy "
                              "cannot use (expected F32)") from exc
    except (SafetensorError, ValueError, RuntimeError, TypeError) as exc:
        raise CheckpointError(f"{source}: weights are not a valid safetensors file ({exc})") \
            from exc
    digest = weights_digest(tensors)
    if digest != meta["weights_sha256"]:
        raise CheckpointError(f"{source}: weights digest {digest[:12]}... does not match the "
                              f"metadata's {str(meta['weights_sha256'])[:12]}...: the file was "
                              "modified or belongs to another checkpoint")
    if scenario is not None:
        want_obs = observation_layout(scenario)
        if meta["observation"] != want_obs:
            raise CheckpointError(f"{source}: trained on observation layout "
                                  f"{meta['observation']}, the scenario in use has {want_obs}")
        if [float(a) for a in meta["actions_mps2"]] != list(scenario.ego.accelerations_mps2):
            raise CheckpointError(f"{source}: trained on actions {meta['actions_mps2']} m/s^2, "
                                  f"the scenario has {list(scenario.ego.accelerations_mps2)}")
        want = scenario.policy_digest()
        if not allow_other_scenario and meta["scenario_sha256"] != want:
            raise CheckpointError(f"{source}: trained on scenario {meta['scenario_sha256'][:12]}"
                                  f"..., the scenario in use is {want[:12]}... (the sections "
                                  "training reads: all but perception, belief, planner); "
                                  "retrain, or allow another scenario explicitly")
    if not isinstance(meta["network"], dict) or meta["network"].get("type") != "mlp_relu":
        raise CheckpointError(f"{source}: network {meta['network']!r} is not an 'mlp_relu'")
    errors = network_shape_errors(meta["network"], tensors)
    if errors:
        raise CheckpointError(f"{source}: weights do not fit the declared network "
                              f"{meta['network']}: {'; '.join(errors)}")
    return PolicyCheckpoint(meta, dict(tensors))


def load_checkpoint(path: str | Path, scenario: Scenario | None,
                    allow_other_scenario: bool = False) -> PolicyCheckpoint:
    weights_path = Path(path).with_suffix(".safetensors")
    meta_path = weights_path.with_suffix(".json")
    try:
        weights = weights_path.read_bytes()
        meta_text = meta_path.read_text()
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint {weights_path} / {meta_path.name}: "
                              f"{exc.strerror}") from exc
    return decode_checkpoint(weights, meta_text, scenario, allow_other_scenario,
                             str(weights_path))


def load_policy(path: str | Path, scenario: Scenario | None,
                allow_other_scenario: bool = False) -> GreedyQPolicy:
    """The greedy policy of a verified checkpoint."""
    return load_checkpoint(path, scenario, allow_other_scenario).policy()


def q_values_match(ckpt: PolicyCheckpoint, obs: np.ndarray) -> bool:
    """The numpy policy and the torch network agree on ``obs`` (imports torch; for tests)."""
    import torch

    with torch.no_grad():
        q_torch = ckpt.network()(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    return bool(np.allclose(ckpt.policy().q_values(obs), q_torch, atol=1e-4))
