"""The left-turn scenario as typed, frozen, validated configuration.

The YAML file (``scenarios/left_turn.yaml``) is the single source of every number; these
dataclasses have no defaults of their own, so a missing field is an error, never a silent guess.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml

DEFAULT_SCENARIO_PATH = Path(__file__).with_name("scenarios") / "left_turn.yaml"


class ScenarioError(ValueError):
    """A scenario file or value is wrong; the message names the field and the value."""


_GT0 = {"gt": 0.0}   # field metadata: value must be > 0
_GE0 = {"ge": 0.0}   # field metadata: value must be >= 0


@dataclass(frozen=True)
class Geometry:
    lane_width_m: float = field(metadata=_GT0)
    turn_radius_m: float = field(metadata=_GT0)
    approach_length_m: float = field(metadata=_GT0)
    exit_length_m: float = field(metadata=_GE0)


@dataclass(frozen=True)
class Vehicles:
    length_m: float = field(metadata=_GT0)
    width_m: float = field(metadata=_GT0)


@dataclass(frozen=True)
class Ego:
    initial_speed_mps: float = field(metadata=_GE0)
    max_speed_mps: float = field(metadata=_GT0)
    accelerations_mps2: tuple[float, ...] = field(metadata={"min_len": 2})


@dataclass(frozen=True)
class Idm:
    max_acceleration_mps2: float = field(metadata=_GT0)
    comfortable_deceleration_mps2: float = field(metadata=_GT0)
    max_deceleration_mps2: float = field(metadata=_GT0)
    time_headway_s: float = field(metadata=_GE0)
    minimum_gap_m: float = field(metadata=_GE0)
    acceleration_exponent: float = field(metadata=_GT0)


@dataclass(frozen=True)
class Cooperative:
    ego_trigger_distance_m: float = field(metadata=_GT0)
    ego_min_speed_mps: float = field(metadata=_GE0)
    yield_range_m: float = field(metadata=_GT0)
    commit_distance_m: float = field()   # may be negative: yields until past the conflict point
    yield_speed_mps: float = field(metadata=_GT0)
    yield_deceleration_mps2: float = field(metadata=_GT0)


@dataclass(frozen=True)
class Targets:
    count: int = field(metadata={"ge": 1})
    desired_speed_min_mps: float = field(metadata=_GT0)
    desired_speed_max_mps: float = field(metadata=_GT0)
    first_distance_min_m: float = field()
    first_distance_max_m: float = field()
    time_headway_min_s: float = field(metadata=_GT0)
    time_headway_max_s: float = field(metadata=_GT0)
    idm: Idm = field()
    cooperative: Cooperative = field()


@dataclass(frozen=True)
class Traffic:
    """The mix of behaviours in evaluation episodes (training draws every target aggressive)."""

    p_aggressive: float = field(metadata={"ge": 0.0, "le": 1.0})


@dataclass(frozen=True)
class Timing:
    physics_dt_s: float = field(metadata=_GT0)
    decision_dt_s: float = field(metadata=_GT0)
    max_decisions: int = field(metadata={"ge": 1})

    @property
    def substeps(self) -> int:
        return round(self.decision_dt_s / self.physics_dt_s)


@dataclass(frozen=True)
class Reward:
    collision: float = field()
    step: float = field()


@dataclass(frozen=True)
class Observation:
    targets_observed: int = field(metadata={"ge": 1})
    ego_progress_scale_m: float = field(metadata=_GT0)
    speed_scale_mps: float = field(metadata=_GT0)
    target_distance_scale_m: float = field(metadata=_GT0)
    absent_target_distance_m: float = field(metadata=_GT0)

    @property
    def size(self) -> int:
        """Length of the observation vector: ego (progress, speed) + K targets (distance, speed)."""
        return 2 + 2 * self.targets_observed


@dataclass(frozen=True)
class Occluder:
    """A static obstacle to the sensors' line of sight (a building, a parked truck): a closed
    polygon in the ``map`` frame, x east and y north in metres, the intersection centred on the
    origin; its last vertex repeats its first (``occlusion.py``)."""

    name: str = field()
    polygon_m: tuple[tuple[float, ...], ...] = field()


@dataclass(frozen=True)
class PerceptionConfig:
    """What the ego's sensors report (``perception.Perception``): each target's position along
    its lane and its speed, with Gaussian noise; targets farther than the sensing range from the
    ego (None: no limit), or behind an occluder, are not reported."""

    position_noise_std_m: float = field(metadata=_GE0)
    speed_noise_std_mps: float = field(metadata=_GE0)
    sensing_range_m: float | None = field(metadata=_GT0)
    # What the reports state as their noise (the variances a PerceivedScene carries); None:
    # the true noise above. A sensor noisier than it says sets these below the true values.
    reported_position_noise_std_m: float | None = field(metadata=_GE0)
    reported_speed_noise_std_mps: float | None = field(metadata=_GE0)
    occluders: tuple[Occluder, ...] = field()


BELIEF_UPDATES = ("likelihood", "consistency")


@dataclass(frozen=True)
class BeliefConfig:
    update: str = field(metadata={"choices": BELIEF_UPDATES})
    speed_tolerance_mps: float = field(metadata=_GT0)
    model_position_std_m: float = field(metadata=_GT0)
    model_speed_std_mps: float = field(metadata=_GT0)
    max_likelihood_ratio: float = field(metadata={"gt": 1.0})
    support_threshold: float = field(metadata={"gt": 0.0, "lt": 0.5})
    desired_speed_hypotheses: int = field(metadata={"ge": 1})
    desired_speed_prior_margin_mps: float = field(metadata=_GE0)
    desired_speed_outside_prior: float = field(metadata={"ge": 0.0, "lt": 1.0})
    model_error_inflation: float = field(metadata={"gt": 1.0})
    model_error_threshold: float = field(metadata=_GT0)
    noise_prior_readings: float = field(metadata=_GT0)


@dataclass(frozen=True)
class PlannerConfig:
    samples: int = field(metadata={"ge": 1})
    horizon_decisions: int = field(metadata={"ge": 1})
    break_ties_by_progress: bool = field()
    uncertainty_margin_sigmas: float = field(metadata=_GE0)
    unexplained_min_probability: float = field(metadata={"ge": 0.0, "lt": 0.5})
    unexplained_margin_m: float = field(metadata=_GE0)
    unexplained_gap_keeping: bool = field()


@dataclass(frozen=True)
class Scenario:
    scenario_version: int = field(metadata={"ge": 1})
    geometry: Geometry = field()
    vehicles: Vehicles = field()
    ego: Ego = field()
    targets: Targets = field()
    traffic: Traffic = field()
    timing: Timing = field()
    reward: Reward = field()
    observation: Observation = field()
    perception: PerceptionConfig = field()
    belief: BeliefConfig = field()
    planner: PlannerConfig = field()

    def __post_init__(self) -> None:
        _check_cross_fields(self)

    def to_dict(self) -> dict[str, Any]:
        return _to_plain(self)

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of every value (a field added to the schema later is
        left out while it holds its neutral value, ``_NEUTRAL``: a scenario that does not use
        it keeps the digest its results were written with)."""
        data = self.to_dict()
        for section, key, neutral in _NEUTRAL:
            if data[section][key] == neutral:
                del data[section][key]
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def policy_digest(self) -> str:
        """SHA-256 of the sections a policy's training reads — everything but ``perception``,
        ``belief`` and ``planner`` (training sees exact perception and no planner): what a
        checkpoint names, so that a sensor, belief or planner setting never invalidates it."""
        data = {k: v for k, v in self.to_dict().items() if k not in _NOT_TRAINED_ON}
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def replace(self, **changes: Any) -> Scenario:
        """A copy with dotted-path changes, validated: ``replace(**{"targets.count": 12})``."""
        data = self.to_dict()
        for dotted, value in changes.items():
            node = data
            *parents, leaf = dotted.split(".")
            for key in parents:
                if key not in node or not isinstance(node[key], dict):
                    raise ScenarioError(f"unknown scenario field '{dotted}'")
                node = node[key]
            if leaf not in node:
                raise ScenarioError(f"unknown scenario field '{dotted}'")
            node[leaf] = value
        return scenario_from_dict(data)


_NOT_TRAINED_ON = ("traffic", "perception", "belief", "planner")
# Fields added after results were published, and the value that changes nothing.
_NEUTRAL: tuple[tuple[str, str, Any], ...] = (("perception", "occluders", []),)


def _check_cross_fields(s: Scenario) -> None:
    def bad(name: str, value: object, why: str) -> ScenarioError:
        return ScenarioError(f"scenario field '{name}' = {value!r}: {why}")

    ratio = s.timing.decision_dt_s / s.timing.physics_dt_s
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise bad("timing.decision_dt_s", s.timing.decision_dt_s,
                  f"must be a whole multiple of timing.physics_dt_s = {s.timing.physics_dt_s}")
    if s.targets.desired_speed_max_mps < s.targets.desired_speed_min_mps:
        raise bad("targets.desired_speed_max_mps", s.targets.desired_speed_max_mps,
                  "must be >= targets.desired_speed_min_mps")
    if s.targets.first_distance_max_m < s.targets.first_distance_min_m:
        raise bad("targets.first_distance_max_m", s.targets.first_distance_max_m,
                  "must be >= targets.first_distance_min_m")
    if s.targets.time_headway_max_s < s.targets.time_headway_min_s:
        raise bad("targets.time_headway_max_s", s.targets.time_headway_max_s,
                  "must be >= targets.time_headway_min_s")
    min_gap = s.targets.time_headway_min_s * s.targets.desired_speed_min_mps
    if min_gap <= s.vehicles.length_m:
        raise bad("targets.time_headway_min_s", s.targets.time_headway_min_s,
                  f"spawns overlapping targets: headway x min speed = {min_gap:.1f} m "
                  f"<= vehicle length {s.vehicles.length_m} m")
    if s.targets.cooperative.yield_speed_mps >= s.targets.desired_speed_min_mps:
        raise bad("targets.cooperative.yield_speed_mps", s.targets.cooperative.yield_speed_mps,
                  "must be below targets.desired_speed_min_mps, or cooperative targets never slow")
    if s.ego.initial_speed_mps > s.ego.max_speed_mps:
        raise bad("ego.initial_speed_mps", s.ego.initial_speed_mps, "must be <= ego.max_speed_mps")
    accels = s.ego.accelerations_mps2
    if len(set(accels)) != len(accels):
        raise bad("ego.accelerations_mps2", list(accels), "values must be distinct")
    if s.geometry.turn_radius_m <= s.geometry.lane_width_m:
        raise bad("geometry.turn_radius_m", s.geometry.turn_radius_m,
                  f"must exceed geometry.lane_width_m = {s.geometry.lane_width_m} so that the "
                  "turn crosses the oncoming lane")
    if s.observation.targets_observed > s.targets.count:
        raise bad("observation.targets_observed", s.observation.targets_observed,
                  f"must be <= targets.count = {s.targets.count}")
    _check_occluders(s)


def _check_occluders(s: Scenario) -> None:
    """Each occluder a simple closed polygon that leaves the ego's path free."""
    if not s.perception.occluders:
        return
    from .geometry import EgoPath
    from .occlusion import inside, polygon_problem

    path = EgoPath.from_scenario(s)
    s_m = np.append(np.arange(0.0, path.goal_s_m, 0.25), path.goal_s_m)   # every 0.25 m
    px, py, _ = path.pose(s_m)
    names = [o.name for o in s.perception.occluders]
    for i, occluder in enumerate(s.perception.occluders):
        name = f"perception.occluders[{i}].polygon_m"
        polygon = [list(v) for v in occluder.polygon_m]
        problem = polygon_problem(occluder.polygon_m)
        if problem is not None:
            raise ScenarioError(f"scenario field '{name}' = {polygon!r}: {problem}")
        covered = inside(px, py, occluder.polygon_m)
        if covered[0]:
            raise ScenarioError(f"scenario field '{name}' = {polygon!r}: covers the ego's "
                                f"start ({px[0]:g}, {py[0]:g})")
        if covered.any():
            k = int(np.argmax(covered))
            raise ScenarioError(f"scenario field '{name}' = {polygon!r}: covers the ego's "
                                f"path at s = {s_m[k]:.2f} m ({px[k]:.2f}, {py[k]:.2f})")
        if occluder.name in names[:i]:
            raise ScenarioError(f"scenario field 'perception.occluders[{i}].name' = "
                                f"{occluder.name!r}: another occluder has that name")


def _to_plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [_to_plain(v) for v in obj]
    return obj


T = TypeVar("T")


def _coerce(tp: Any, value: Any, name: str) -> Any:
    def bad(why: str) -> ScenarioError:
        return ScenarioError(f"scenario field '{name}' = {value!r}: {why}")

    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise bad("expected a mapping of fields")
        return _build(tp, value, name)  # type: ignore[arg-type]
    if isinstance(tp, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(inner, value, name)
    if tp is str:
        if not isinstance(value, str):
            raise bad("expected a string")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise bad("expected true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("expected a whole number")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("expected a number")
        try:
            number = float(value)
        except OverflowError:
            raise bad("expected a finite number") from None
        if not math.isfinite(number):
            raise bad("expected a finite number")
        return number
    origin = typing.get_origin(tp)
    if origin is tuple:
        (item_tp, _ellipsis) = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise bad("expected a list")
        return tuple(_coerce(item_tp, v, f"{name}[{i}]") for i, v in enumerate(value))
    raise bad(f"unsupported field type {tp}")  # pragma: no cover


def _check_bounds(f: dataclasses.Field[Any], value: Any, name: str) -> None:
    meta = f.metadata
    if value is None:       # an optional field left unset
        return
    if "choices" in meta and value not in meta["choices"]:
        raise ScenarioError(f"scenario field '{name}' = {value!r}: must be one of "
                            f"{', '.join(meta['choices'])}")
    if "lt" in meta and not value < meta["lt"]:
        raise ScenarioError(f"scenario field '{name}' = {value!r}: must be < {meta['lt']}")
    if "le" in meta and not value <= meta["le"]:
        raise ScenarioError(f"scenario field '{name}' = {value!r}: must be <= {meta['le']}")
    if "gt" in meta and not value > meta["gt"]:
        raise ScenarioError(f"scenario field '{name}' = {value!r}: must be > {meta['gt']}")
    if "ge" in meta and not value >= meta["ge"]:
        raise ScenarioError(f"scenario field '{name}' = {value!r}: must be >= {meta['ge']}")
    if "min_len" in meta and len(value) < meta["min_len"]:
        raise ScenarioError(
            f"scenario field '{name}' = {list(value)!r}: needs at least {meta['min_len']} values")


def _build(cls: type[T], data: dict[str, Any], prefix: str) -> T:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = [k for k in data if not isinstance(k, str) or k not in fields]
    if unknown:
        where = f"'{prefix}'" if prefix else "the top level"
        names = ", ".join(repr(f"{prefix}.{u}" if prefix else u) for u in unknown)
        raise ScenarioError(f"unknown scenario field(s) {names} in {where}; "
                            f"known: {', '.join(fields)}")
    kwargs: dict[str, Any] = {}
    for fname, f in fields.items():
        name = f"{prefix}.{fname}" if prefix else fname
        if fname not in data:
            raise ScenarioError(f"scenario field '{name}' is missing")
        value = _coerce(hints[fname], data[fname], name)
        _check_bounds(f, value, name)
        kwargs[fname] = value
    return cls(**kwargs)


def scenario_from_dict(data: Any) -> Scenario:
    if not isinstance(data, dict):
        raise ScenarioError(f"a scenario must be a mapping of fields, got {type(data).__name__}")
    return _build(Scenario, data, "")


def parse_overrides(items: typing.Sequence[str]) -> dict[str, Any]:
    """``FIELD=VALUE`` command-line assignments (``--set``) as ``Scenario.replace`` arguments;
    each value is read as YAML (``12`` an int, ``0.5`` a float, ``false`` a bool)."""
    changes: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ScenarioError(f"--set expects FIELD=VALUE, got {item!r}")
        changes[key.strip()] = yaml.safe_load(value)
    return changes


def load_scenario(path: str | Path | None = None,
                  overrides: typing.Sequence[str] = ()) -> Scenario:
    """Load and validate a scenario YAML file (the packaged left turn when ``path`` is None),
    then apply command-line ``FIELD=VALUE`` ``overrides`` (see ``parse_overrides``)."""
    scenario = _load_file(path)
    changes = parse_overrides(overrides)
    return scenario.replace(**changes) if changes else scenario


def _load_file(path: str | Path | None) -> Scenario:
    p = Path(path) if path is not None else DEFAULT_SCENARIO_PATH
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {str(p)!r}: {exc.strerror}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"scenario file {str(p)!r} is not valid YAML: {exc}") from exc
    try:
        return scenario_from_dict(data)
    except ScenarioError as exc:
        raise ScenarioError(f"{p}: {exc}") from exc
