"""The scenario file: loading, digest, replace, and every refusal with a precise message."""

from __future__ import annotations

import copy
import hashlib
import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from contingency_ros.scenario import (
    DEFAULT_SCENARIO_PATH,
    Scenario,
    ScenarioError,
    load_scenario,
    scenario_from_dict,
)

Data = dict[str, Any]


def packaged_data() -> Data:
    data = yaml.safe_load(DEFAULT_SCENARIO_PATH.read_text())
    assert isinstance(data, dict)
    return data


def set_path(data: Data, dotted: str, value: Any) -> Data:
    *parents, leaf = dotted.split(".")
    node = data
    for key in parents:
        node = node[key]
    node[leaf] = value
    return data


def del_path(data: Data, dotted: str) -> Data:
    *parents, leaf = dotted.split(".")
    node = data
    for key in parents:
        node = node[key]
    del node[leaf]
    return data


def write_yaml(tmp_path: Path, data: Any, name: str = "scenario.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def refusal(tmp_path: Path, mutate: Callable[[Data], Any]) -> str:
    """Write the packaged scenario with ``mutate`` applied; return the ScenarioError message."""
    data = packaged_data()
    mutate(data)
    path = write_yaml(tmp_path, data)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message   # the file is named too
    return message


# ------------------------------------------------------------------------------------ loading
def test_packaged_scenario_loads_with_the_file_values() -> None:
    data = packaged_data()
    sc = load_scenario()
    assert isinstance(sc, Scenario)
    assert sc.targets.count == data["targets"]["count"]
    assert sc.vehicles.length_m == data["vehicles"]["length_m"]
    assert sc.ego.accelerations_mps2 == tuple(data["ego"]["accelerations_mps2"])
    assert isinstance(sc.ego.accelerations_mps2, tuple)
    assert sc.targets.idm.acceleration_exponent == data["targets"]["idm"]["acceleration_exponent"]
    assert sc.targets.cooperative.yield_speed_mps == data["targets"]["cooperative"][
        "yield_speed_mps"]
    assert sc.timing.substeps == round(data["timing"]["decision_dt_s"]
                                       / data["timing"]["physics_dt_s"])
    assert sc.observation.size == 2 + 2 * data["observation"]["targets_observed"]
    assert load_scenario(DEFAULT_SCENARIO_PATH) == sc
    assert load_scenario(str(DEFAULT_SCENARIO_PATH)) == sc


def test_to_dict_round_trips(scenario: Scenario) -> None:
    plain = scenario.to_dict()
    assert plain == packaged_data()
    assert scenario_from_dict(plain) == scenario


def test_float_fields_accept_whole_numbers_as_floats(tmp_path: Path) -> None:
    data = set_path(packaged_data(), "geometry.lane_width_m", 4)
    sc = load_scenario(write_yaml(tmp_path, data))
    assert isinstance(sc.geometry.lane_width_m, float)
    assert sc.geometry.lane_width_m == 4.0


# ------------------------------------------------------------------------------------- digest
def test_digest_is_stable(tmp_path: Path, scenario: Scenario) -> None:
    digest = scenario.digest()
    assert re.fullmatch(r"[0-9a-f]{64}", digest)
    assert load_scenario().digest() == digest
    assert scenario.digest() == digest
    # Key order and int-vs-float spelling of a value do not matter: the same numbers.
    data = packaged_data()
    reordered = {key: data[key] for key in reversed(list(data))}
    reordered["geometry"] = {k: data["geometry"][k] for k in reversed(list(data["geometry"]))}
    width = data["geometry"]["lane_width_m"]
    reordered["geometry"]["lane_width_m"] = int(width) if float(width).is_integer() else width
    path = tmp_path / "reordered.yaml"
    path.write_text(yaml.safe_dump(reordered, sort_keys=False))
    assert load_scenario(path).digest() == digest


def test_no_occluder_keeps_the_digest_of_a_scenario_without_the_field(scenario: Scenario) -> None:
    """``perception.occluders`` came after results were written: empty, it leaves the digest
    as it was; any occluder changes it."""
    data = scenario.to_dict()
    del data["perception"]["occluders"]
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    assert scenario.digest() == hashlib.sha256(text.encode()).hexdigest()
    truck = [{"name": "t", "polygon_m": [[5, 5], [6, 5], [6, 6], [5, 6], [5, 5]]}]
    assert scenario.replace(**{"perception.occluders": truck}).digest() != scenario.digest()


@pytest.mark.parametrize("dotted", ["vehicles.length_m", "targets.count",
                                    "targets.idm.minimum_gap_m", "ego.accelerations_mps2",
                                    "reward.step", "scenario_version",
                                    "perception.speed_noise_std_mps",
                                    "belief.max_likelihood_ratio"])
def test_digest_changes_with_any_value(scenario: Scenario, dotted: str) -> None:
    node: Any = scenario.to_dict()
    for key in dotted.split("."):
        node = node[key]
    original = node
    if isinstance(original, list):
        value: Any = [*original[:-1], original[-1] + 1.0]
    elif isinstance(original, int):
        value = original + 1
    else:
        value = original - 0.05 if dotted == "reward.step" else original + 0.5
    changed = scenario.replace(**{dotted: value})
    assert changed.digest() != scenario.digest()
    restored = changed.replace(**{dotted: original})
    assert restored.digest() == scenario.digest()
    assert restored == scenario


# ------------------------------------------------------------------------------------ replace
def test_replace_returns_a_validated_copy(scenario: Scenario) -> None:
    changed = scenario.replace(**{"targets.count": 12, "geometry.lane_width_m": 3,
                                  "ego.accelerations_mps2": [-3.0, 0.0, 3.0]})
    assert changed.targets.count == 12
    assert changed.geometry.lane_width_m == 3.0 and isinstance(changed.geometry.lane_width_m,
                                                               float)
    assert changed.ego.accelerations_mps2 == (-3.0, 0.0, 3.0)
    # The original is untouched and everything else is carried over.
    assert scenario == load_scenario()
    assert changed.targets.idm == scenario.targets.idm
    assert changed.replace() == changed


@pytest.mark.parametrize("dotted", ["colour", "vehicles.colour", "targets.idm.colour",
                                    "vehicles.length_m.x", "nope.length_m"])
def test_replace_rejects_unknown_fields(scenario: Scenario, dotted: str) -> None:
    with pytest.raises(ScenarioError, match=re.escape(f"'{dotted}'")):
        scenario.replace(**{dotted: 1.0})


@pytest.mark.parametrize(("dotted", "value", "why"), [
    ("vehicles.length_m", -1.0, "must be > 0.0"),
    ("targets.count", "8", "expected a whole number"),
    ("timing.max_decisions", 0, "must be >= 1"),
])
def test_replace_validates(scenario: Scenario, dotted: str, value: Any, why: str) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario.replace(**{dotted: value})
    assert f"'{dotted}' = {value!r}" in str(info.value)
    assert why in str(info.value)


def test_an_optional_field_takes_null_or_a_value(tmp_path: Path, scenario: Scenario) -> None:
    assert scenario.perception.sensing_range_m is None
    ranged = scenario.replace(**{"perception.sensing_range_m": 40})
    assert ranged.perception.sensing_range_m == 40.0
    assert isinstance(ranged.perception.sensing_range_m, float)
    assert ranged.digest() != scenario.digest()
    assert ranged.replace(**{"perception.sensing_range_m": None}) == scenario
    data = set_path(packaged_data(), "perception.sensing_range_m", 25.5)
    assert load_scenario(write_yaml(tmp_path, data)).perception.sensing_range_m == 25.5
    assert load_scenario(None, ["perception.sensing_range_m=null"]) == scenario


def test_a_choice_field_takes_each_of_its_choices(scenario: Scenario) -> None:
    assert scenario.belief.update == "likelihood"
    assert scenario.replace(**{"belief.update": "consistency"}).belief.update == "consistency"


# ------------------------------------------------------------------------ field-level refusals
@pytest.mark.parametrize("dotted", ["planner", "vehicles.length_m", "targets.idm.time_headway_s",
                                    "targets.cooperative.yield_speed_mps", "perception",
                                    "perception.sensing_range_m", "belief.update"])
def test_missing_field_is_refused(tmp_path: Path, dotted: str) -> None:
    message = refusal(tmp_path, lambda d: del_path(d, dotted))
    assert f"scenario field '{dotted}' is missing" in message


@pytest.mark.parametrize(("dotted", "where"), [
    ("colour", "the top level"),
    ("vehicles.colour", "'vehicles'"),
    ("targets.idm.colour", "'targets.idm'"),
])
def test_unknown_field_is_refused(tmp_path: Path, dotted: str, where: str) -> None:
    message = refusal(tmp_path, lambda d: set_path(d, dotted, 1.0))
    assert f"'{dotted}'" in message
    assert f"in {where}" in message
    assert "known:" in message


@pytest.mark.parametrize(("dotted", "value", "why"), [
    ("geometry.lane_width_m", "4.0", "expected a number"),        # a string for a number
    ("vehicles.length_m", True, "expected a number"),             # a bool for a float
    ("targets.count", True, "expected a whole number"),           # a bool for an int
    ("targets.count", 8.0, "expected a whole number"),            # a float for an int
    ("timing.max_decisions", "40", "expected a whole number"),
    ("ego.accelerations_mps2", 2.0, "expected a list"),
    ("vehicles", 5.0, "expected a mapping of fields"),
    ("targets.idm", [1.0, 2.0], "expected a mapping of fields"),
    ("geometry.turn_radius_m", float("inf"), "expected a finite number"),
    ("reward.collision", float("-inf"), "expected a finite number"),
    ("targets.desired_speed_min_mps", float("nan"), "expected a finite number"),
    ("vehicles.length_m", -5.0, "must be > 0.0"),                # out of range
    ("vehicles.width_m", 0.0, "must be > 0.0"),
    ("geometry.exit_length_m", -0.5, "must be >= 0.0"),
    ("targets.count", 0, "must be >= 1"),
    ("perception.speed_noise_std_mps", -0.1, "must be >= 0.0"),
    ("perception.position_noise_std_m", -1.0, "must be >= 0.0"),
    ("perception.sensing_range_m", 0.0, "must be > 0.0"),
    ("perception.sensing_range_m", "far", "expected a number"),
    ("belief.update", "bayes", "must be one of likelihood, consistency"),
    ("belief.update", 1.0, "expected a string"),
    ("belief.support_threshold", 0.5, "must be < 0.5"),
    ("belief.support_threshold", 0.0, "must be > 0.0"),
    ("belief.max_likelihood_ratio", 1.0, "must be > 1.0"),
    ("belief.desired_speed_hypotheses", 0, "must be >= 1"),
    ("ego.accelerations_mps2", [1.0], "needs at least 2 values"),
])
def test_bad_value_is_refused_naming_path_and_value(tmp_path: Path, dotted: str, value: Any,
                                                    why: str) -> None:
    message = refusal(tmp_path, lambda d: set_path(d, dotted, value))
    assert f"scenario field '{dotted}' = {value!r}: {why}" in message


def test_bad_list_item_is_refused_with_its_index(tmp_path: Path) -> None:
    message = refusal(tmp_path, lambda d: set_path(d, "ego.accelerations_mps2",
                                                   [-4.0, "fast", 2.0]))
    assert "scenario field 'ego.accelerations_mps2[1]' = 'fast': expected a number" in message


def test_yaml_infinity_spelling_is_refused(tmp_path: Path) -> None:
    text = DEFAULT_SCENARIO_PATH.read_text().replace("turn_radius_m: 10.0", "turn_radius_m: .inf")
    assert ".inf" in text
    path = tmp_path / "inf.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=re.escape(
            "'geometry.turn_radius_m' = inf: expected a finite number")):
        load_scenario(path)


# ------------------------------------------------------------------------ cross-field refusals
def _cross_field_cases() -> list[tuple[str, dict[str, Any], str, Any, str]]:
    """(id, changes, offending field, its value, reason) built from the packaged values."""
    d = packaged_data()
    t, tm, v, g = d["targets"], d["timing"], d["vehicles"], d["geometry"]
    count = t["count"]
    short_headway = 0.9 * v["length_m"] / t["desired_speed_min_mps"]
    return [
        ("decision_not_multiple", {"timing.decision_dt_s": 2.5 * tm["physics_dt_s"]},
         "timing.decision_dt_s", 2.5 * tm["physics_dt_s"],
         f"must be a whole multiple of timing.physics_dt_s = {float(tm['physics_dt_s'])}"),
        ("decision_below_physics", {"timing.decision_dt_s": 0.4 * tm["physics_dt_s"]},
         "timing.decision_dt_s", 0.4 * tm["physics_dt_s"],
         f"must be a whole multiple of timing.physics_dt_s = {float(tm['physics_dt_s'])}"),
        ("desired_speed", {"targets.desired_speed_max_mps": t["desired_speed_min_mps"] - 1.0},
         "targets.desired_speed_max_mps", t["desired_speed_min_mps"] - 1.0,
         "must be >= targets.desired_speed_min_mps"),
        ("first_distance", {"targets.first_distance_max_m": t["first_distance_min_m"] - 1.0},
         "targets.first_distance_max_m", t["first_distance_min_m"] - 1.0,
         "must be >= targets.first_distance_min_m"),
        ("headway_range", {"targets.time_headway_max_s": t["time_headway_min_s"] - 0.1},
         "targets.time_headway_max_s", t["time_headway_min_s"] - 0.1,
         "must be >= targets.time_headway_min_s"),
        ("headway_overlap", {"targets.time_headway_min_s": short_headway},
         "targets.time_headway_min_s", short_headway,
         f"spawns overlapping targets: headway x min speed = {0.9 * v['length_m']:.1f} m "
         f"<= vehicle length {float(v['length_m'])} m"),
        ("yield_speed", {"targets.cooperative.yield_speed_mps": t["desired_speed_min_mps"]},
         "targets.cooperative.yield_speed_mps", t["desired_speed_min_mps"],
         "must be below targets.desired_speed_min_mps"),
        ("initial_speed", {"ego.initial_speed_mps": d["ego"]["max_speed_mps"] + 0.5},
         "ego.initial_speed_mps", d["ego"]["max_speed_mps"] + 0.5,
         "must be <= ego.max_speed_mps"),
        ("accelerations", {"ego.accelerations_mps2": [-4.0, 0.0, -4.0]},
         "ego.accelerations_mps2", [-4.0, 0.0, -4.0], "values must be distinct"),
        ("turn_radius", {"geometry.turn_radius_m": g["lane_width_m"]},
         "geometry.turn_radius_m", g["lane_width_m"],
         f"must exceed geometry.lane_width_m = {float(g['lane_width_m'])}"),
        ("targets_observed", {"observation.targets_observed": count + 1},
         "observation.targets_observed", count + 1, f"must be <= targets.count = {count}"),
    ]


CROSS_FIELD_CASES = _cross_field_cases()


@pytest.mark.parametrize(("changes", "dotted", "value", "why"), [c[1:] for c in CROSS_FIELD_CASES],
                         ids=[c[0] for c in CROSS_FIELD_CASES])
def test_cross_field_check_is_refused(tmp_path: Path, changes: dict[str, Any], dotted: str,
                                      value: Any, why: str) -> None:
    def mutate(data: Data) -> None:
        for key, v in changes.items():
            set_path(data, key, v)

    message = refusal(tmp_path, mutate)
    assert f"scenario field '{dotted}' = {value!r}" in message
    assert why in message


def test_cross_field_check_via_replace(scenario: Scenario) -> None:
    count = scenario.targets.count
    with pytest.raises(ScenarioError, match=re.escape(
            f"'observation.targets_observed' = {count + 1}: must be <= targets.count = {count}")):
        scenario.replace(**{"observation.targets_observed": count + 1})


def test_cross_field_boundaries_are_accepted(scenario: Scenario) -> None:
    """Each cross-field check's limiting value itself is allowed (so the checks are tight)."""
    t = scenario.targets
    sc = scenario.replace(**{
        "timing.decision_dt_s": scenario.timing.physics_dt_s,      # ratio exactly 1
        "targets.desired_speed_max_mps": t.desired_speed_min_mps,  # == min
        "targets.first_distance_max_m": t.first_distance_min_m,    # == min
        "targets.time_headway_max_s": t.time_headway_min_s,        # == min
        "ego.initial_speed_mps": scenario.ego.max_speed_mps,       # == max speed
        "observation.targets_observed": t.count,                   # == count
    })
    assert sc.timing.substeps == 1
    dt = scenario.timing.physics_dt_s
    assert scenario.replace(**{"timing.decision_dt_s": 3 * dt}).timing.substeps == 3
    radius = scenario.geometry.lane_width_m + 0.01
    assert scenario.replace(**{"geometry.turn_radius_m": radius}).geometry.turn_radius_m == radius


# ------------------------------------------------------------------------------- whole files
@pytest.mark.parametrize(("text", "kind"), [
    ("- 1\n- 2\n", "list"),
    ("just a string\n", "str"),
    ("42\n", "int"),
    ("", "NoneType"),
])
def test_non_mapping_document_is_refused(tmp_path: Path, text: str, kind: str) -> None:
    path = tmp_path / "doc.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=f"a scenario must be a mapping of fields, got {kind}"):
        load_scenario(path)
    with pytest.raises(ScenarioError, match="must be a mapping"):
        scenario_from_dict(yaml.safe_load(text))


def test_invalid_yaml_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("geometry: [1.0, 2.0\nvehicles: {length_m: 5.0\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert f"scenario file {str(path)!r} is not valid YAML" in str(info.value)


def test_unreadable_path_is_refused(tmp_path: Path) -> None:
    missing = tmp_path / "no_such_file.yaml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(missing)
    assert f"cannot read scenario file {str(missing)!r}" in str(info.value)
    assert "No such file" in str(info.value)
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        load_scenario(tmp_path)          # a directory


def test_scenario_error_is_a_value_error() -> None:
    assert issubclass(ScenarioError, ValueError)


# ------------------------------------------------------------------ odd keys and numbers
def test_non_string_nested_key_is_a_scenario_error(tmp_path: Path) -> None:
    path = tmp_path / "intkey.yaml"
    path.write_text(DEFAULT_SCENARIO_PATH.read_text().replace(
        "vehicles:\n", "vehicles:\n  1: 2.0\n"))
    with pytest.raises(ScenarioError, match="unknown scenario field"):
        load_scenario(path)


def test_huge_integer_for_a_float_is_a_scenario_error(scenario: Scenario) -> None:
    data = copy.deepcopy(scenario.to_dict())
    data["vehicles"]["length_m"] = 10**400
    with pytest.raises(ScenarioError, match=re.escape("vehicles.length_m")):
        scenario_from_dict(data)
