"""sim_node's parameters as data: each one's name, default, description, range, choices and
read-only flag (``SIM_PARAMETERS``, in declaration order), and the values the node runs with
(``SimParameters``). The node declares each entry with ``runtime.describe`` and
``runtime.declare``; ``DYNAMIC`` names the ones a running node accepts changes of."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from ..worlds import WORLDS
from . import topics

MODES = ("lockstep", "realtime")
DYNAMIC = ("command_timeout_s", "marker_period_s", "diagnostics_period_s", "clock_max_rate_hz")


@dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter. ``string_array``: a STRING_ARRAY, unset by default (empty
    entries dropped from its value); otherwise typed by ``default``."""

    name: str
    default: object
    text: str
    read_only: bool = False
    float_range: tuple[float, float] | None = None
    int_range: tuple[int, int] | None = None
    choices: tuple[str, ...] | None = None
    string_array: bool = False


INT32_MAX = 2**31 - 1

SIM_PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec("scenario", "", "Scenario YAML file; empty = the packaged left turn.",
                  read_only=True),
    ParameterSpec("mode", "lockstep",
                  "lockstep: step as soon as the command arrives; realtime: fixed rate.",
                  read_only=True, choices=MODES),
    ParameterSpec("seed", 0, "Run seed S: episode k starts from episode_initial_state(sim, S, k).",
                  read_only=True, int_range=(0, INT32_MAX)),
    ParameterSpec("episodes", 0, "Episodes to run, then idle (0 = forever).", read_only=True,
                  int_range=(0, INT32_MAX)),
    ParameterSpec("p_aggressive", -1.0,
                  "Probability that each target is aggressive; negative = the world scenario's "
                  "traffic.p_aggressive (0.5 in the packaged one).", read_only=True,
                  float_range=(-1.0, 1.0)),
    ParameterSpec("world", "packaged",
                  "The world the ego drives in: packaged (the project's simulator) or sumo "
                  "(Eclipse SUMO's drivers; pip install 'contingency_ros[sumo]').",
                  read_only=True, choices=WORLDS),
    ParameterSpec("world_scenario", "",
                  "The world's scenario YAML; empty = the scenario parameter's (the model's). "
                  "The planner and the policies keep theirs.", read_only=True),
    ParameterSpec("world_overrides", None,
                  "World-only overrides FIELD=VALUE (dotted scenario paths), after "
                  "world_scenario, e.g. targets.desired_speed_min_mps=6.", read_only=True,
                  string_array=True),
    ParameterSpec("command_timeout_s", 1.0,
                  "Wall seconds to wait for a command before the fallback applies.",
                  float_range=(0.001, 60.0)),
    ParameterSpec("realtime_rate_hz", 0.0,
                  "Realtime step rate in Hz; 0 = 1 / decision_dt_s of the scenario (sim time "
                  "then runs at wall speed).", read_only=True, float_range=(0.0, 1000.0)),
    ParameterSpec("clock_max_rate_hz", 50.0,
                  "Most /clock messages per wall second (one per decision below that); 0 = one "
                  "per decision whatever the rate. Matters in lockstep only.",
                  float_range=(0.0, 1e6)),
    ParameterSpec("marker_period_s", 0.2,
                  "Wall seconds between /sim/markers messages; 0 = no markers.",
                  float_range=(0.0, 3600.0)),
    ParameterSpec("autostart", True,
                  "Start the episodes once a planner is connected and lists min_usable_policies "
                  f"usable policies on {topics.PLANNER_POLICIES}; false = wait for a call of "
                  f"{topics.SIM_START} (std_srvs/Trigger), which starts them whatever the "
                  "policies.", read_only=True),
    ParameterSpec("min_usable_policies", 1,
                  f"autostart: usable policies the planner must list on "
                  f"{topics.PLANNER_POLICIES} (each with its node subscribed to "
                  f"{topics.OBSERVATION}) before the first episode; 0 = start as soon as a "
                  "planner is connected.", read_only=True, int_range=(0, 1000)),
    ParameterSpec("wait_for_recorder", "",
                  "Name of a recorder node (e.g. recorder_node; /ns/name for one namespace "
                  "only): no episode starts, by autostart or /sim/start, before it subscribes "
                  "to every per-decision topic (wait_for_recorder_topics). Empty = do not wait.",
                  read_only=True),
    ParameterSpec("wait_for_recorder_topics", None,
                  "With wait_for_recorder: the topics it must subscribe to. Unset or empty = "
                  "the sim's own topics, /planner/command, /planner/decision and the action "
                  "topic of every policy the planner lists as usable.", read_only=True,
                  string_array=True),
    ParameterSpec("ground_truth", True,
                  f"Publish the hidden truth (mu, desired speeds, exact states) on "
                  f"{topics.GROUND_TRUTH} for the recorder and the evaluation; the planner "
                  "never reads it.", read_only=True),
    ParameterSpec("exit_when_done", False, "Exit after the last episode instead of idling.",
                  read_only=True),
    ParameterSpec("diagnostics_period_s", 1.0,
                  "Wall seconds between status summaries on /diagnostics.",
                  float_range=(0.05, 3600.0)),
)


@dataclass
class SimParameters:
    """The values of ``SIM_PARAMETERS`` (the ``DYNAMIC`` ones change while the node runs)."""

    scenario: str = ""
    mode: str = "lockstep"
    seed: int = 0
    episodes: int = 0
    p_aggressive: float = -1.0
    world: str = "packaged"
    world_scenario: str = ""
    world_overrides: tuple[str, ...] = ()
    command_timeout_s: float = 1.0
    realtime_rate_hz: float = 0.0
    clock_max_rate_hz: float = 50.0
    marker_period_s: float = 0.2
    autostart: bool = True
    min_usable_policies: int = 1
    wait_for_recorder: str = ""
    wait_for_recorder_topics: tuple[str, ...] = ()
    ground_truth: bool = True
    exit_when_done: bool = False
    diagnostics_period_s: float = 1.0

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> SimParameters:
        """From declared values by name; a string array (None when unset) keeps its non-empty
        entries."""
        arrays = {s.name for s in SIM_PARAMETERS if s.string_array}
        kwargs: dict[str, Any] = {
            name: tuple(x for x in (value or ()) if x) if name in arrays else value
            for name, value in values.items()}
        return cls(**kwargs)

    def change(self, name: str, value: Any) -> None:
        """An accepted change of a ``DYNAMIC`` parameter (the others are read-only)."""
        if name in DYNAMIC:
            setattr(self, name, float(value))


PARAMETER_NAMES = tuple(f.name for f in fields(SimParameters))
