"""sim_node's parameter table (``contingency_ros.ros.sim_parameters``) and status summary
(``contingency_ros.ros.sim_summary``), without ROS."""

from __future__ import annotations

from dataclasses import fields

from diagnostic_msgs.msg import DiagnosticStatus

from contingency_ros.ros.sim_parameters import (
    DYNAMIC,
    MODES,
    PARAMETER_NAMES,
    SIM_PARAMETERS,
    SimParameters,
)
from contingency_ros.ros.sim_session import SimSession
from contingency_ros.ros.sim_summary import sim_summary
from contingency_ros.scenario import load_scenario
from contingency_ros.worlds import WORLDS, make_world


def test_the_table_declares_every_value_with_its_default() -> None:
    assert [s.name for s in SIM_PARAMETERS] == list(PARAMETER_NAMES)
    defaults = {f.name: f.default for f in fields(SimParameters)}
    for spec in SIM_PARAMETERS:
        expected = () if spec.string_array else spec.default
        assert defaults[spec.name] == expected, spec.name
        assert spec.string_array or type(spec.default) is type(defaults[spec.name])
    by_name = {s.name: s for s in SIM_PARAMETERS}
    assert by_name["mode"].choices == MODES and by_name["world"].choices == WORLDS
    assert by_name["seed"].int_range == (0, 2**31 - 1)
    assert by_name["command_timeout_s"].float_range == (0.001, 60.0)
    assert by_name["diagnostics_period_s"].float_range == (0.05, 3600.0)


def test_only_the_dynamic_parameters_are_writable_and_change() -> None:
    assert sorted(s.name for s in SIM_PARAMETERS if not s.read_only) == sorted(DYNAMIC)
    p = SimParameters()
    p.change("marker_period_s", 1)
    p.change("seed", 5)
    assert p.marker_period_s == 1.0 and type(p.marker_period_s) is float and p.seed == 0


def test_from_values_drops_empty_and_unset_array_entries() -> None:
    p = SimParameters.from_values({"world_overrides": ["a=1", "", "b=2"],
                                   "wait_for_recorder_topics": None, "seed": 7})
    assert p.world_overrides == ("a=1", "b=2") and p.wait_for_recorder_topics == ()
    assert p.seed == 7


def session(**overrides: object) -> SimSession:
    scenario = load_scenario(None)
    params = SimParameters(**overrides)  # type: ignore[arg-type]
    return SimSession(make_world("packaged", scenario), scenario, scenario, params)


def test_summary_before_the_start_and_while_running() -> None:
    s = session()
    before = sim_summary(s, "a planner")
    assert (before.level, before.text) == (DiagnosticStatus.OK,
                                           "waiting to start: waiting for a planner")
    assert before.values == {"mode": "lockstep", "episode": -1, "episodes_done": 0,
                             "decision": "", "decisions": 0, "late_commands": 0,
                             "fallback_decisions": 0, "sim_time_s": 1.0}
    list(s.start(0.0))
    s.published(0.0)
    list(s.advance(5.0))                     # past the deadline: the fallback
    running = sim_summary(s, "")
    assert (running.level, running.text) == (DiagnosticStatus.WARN, "running episode 0")
    assert running.values["fallback_decisions"] == 1 and running.values["sim_time_s"] == 1.5
    assert running.values["decision"] == "e0/d1"


def test_realtime_summary_reports_tick_lateness_since_the_previous_one() -> None:
    s = session(mode="realtime", realtime_rate_hz=10.0)
    list(s.start(0.0))
    for now in (0.101, 0.203):
        list(s.advance(now))
    values = sim_summary(s, "").values
    assert values["ticks"] == 2 and values["skipped_ticks"] == 0
    assert values["tick_lateness_ms"] == "1.000,3.000"
    assert (values["tick_lateness_p50_ms"], values["tick_lateness_p100_ms"]) == ("2.000",
                                                                                "3.000")
    again = sim_summary(s, "").values
    assert again["ticks"] == 0 and again["tick_lateness_p99_ms"] == ""
