"""What a policy node serves, apart from its ROS wiring: the checkpoint it loads (``load``) and
the configuration built from its parameters (``configure``: scenario, checkpoint, name, role),
and the label order of the observations it answers (``LabelOrder``). Plain code: ``policy_node``
calls it from its lifecycle transitions and callbacks.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..checkpoint import CheckpointError, PolicyCheckpoint, decode_checkpoint
from ..scenario import Scenario
from . import paths, topics
from .runtime import ParameterError, scenario_parameter
from .topics import Label

if TYPE_CHECKING:
    from ..greedy_policy import GreedyQPolicy


@dataclass(frozen=True)
class Loaded:
    path: Path
    weights: bytes
    checkpoint: PolicyCheckpoint
    policy: GreedyQPolicy


def load(path_text: str, scenario: Scenario, allow_other_scenario: bool) -> Loaded:
    """Read and verify a checkpoint (``<path>.safetensors`` + ``<path>.json``); raises
    CheckpointError with the reason."""
    path = paths.resolve(path_text, ("", ".safetensors"))
    if path is None:
        raise CheckpointError(f"checkpoint {path_text!r} not found (looked in "
                              f"{', '.join(str(r) for r in paths.search_roots())})")
    path = path.with_suffix(".safetensors")
    try:
        weights = path.read_bytes()
        meta_text = path.with_suffix(".json").read_text()
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc.strerror}") from None
    ckpt = decode_checkpoint(weights, meta_text, scenario, allow_other_scenario, str(path))
    return Loaded(path, weights, ckpt, ckpt.policy())


def load_refusal(path_text: str, scenario: Scenario, allow_other_scenario: bool
                 ) -> Loaded | str:
    """``load``, or the reason it failed (any loader failure, not only CheckpointError)."""
    try:
        return load(path_text, scenario, allow_other_scenario)
    except Exception as exc:
        return str(exc) if isinstance(exc, CheckpointError) else (
            f"{path_text}: cannot load ({type(exc).__name__}: {exc})")


@dataclass
class Serving:
    """A configured policy node: its scenario, checkpoint, name and role."""

    scenario: Scenario
    loaded: Loaded
    policy_name: str
    role: str

    @property
    def accelerations_mps2(self) -> list[float]:
        return [float(a) for a in self.scenario.ego.accelerations_mps2]


def configure(checkpoint: str, scenario_path: str, allow_other_scenario: bool,
              policy_name: str, role: str) -> Serving:
    """The configuration the parameters describe; raises ParameterError naming the parameter
    and its value."""
    if not checkpoint:
        raise ParameterError("parameter 'checkpoint' is required (e.g. models/pi_star)")
    scenario = scenario_parameter(scenario_path)
    try:
        loaded = load(checkpoint, scenario, allow_other_scenario)
    except CheckpointError as exc:
        raise ParameterError(f"parameter 'checkpoint': {exc}") from None
    name = policy_name or loaded.checkpoint.name
    if not topics.valid_policy_name(name):
        raise ParameterError(f"parameter 'policy_name' = {name!r}: must match "
                             f"{topics.POLICY_NAME_PATTERN} (one topic name token)")
    return Serving(scenario, loaded, name, role or loaded.checkpoint.role)


class LabelOrder:
    """The labels of the observations answered: each must come after the last one, within an
    episode that an episode start resets."""

    def __init__(self) -> None:
        self.last: Label | None = None

    def on_start(self, episode: int) -> None:
        # A new episode (or a restarted sim): labels count again from its decision 0.
        self.last = Label(episode, -1)

    def refusal(self, label: Label) -> tuple[str, str] | None:
        """(problem kind, text) when ``label`` is not after the last one; else it becomes the
        last one and None is returned."""
        if self.last is not None and label <= self.last:
            kind = "duplicate_label" if label == self.last else "out_of_order_label"
            return kind, f"observation {label} after {self.last}: dropped"
        self.last = label
        return None
