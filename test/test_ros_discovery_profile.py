"""The stack's Fast DDS discovery profile (``contingency_ros/ros/fastdds_discovery.xml``):
which environments get it, what it holds, and that a node process runs with it (a SIGKILLed
node leaves the graph after the profile's 5 s lease, not Fast DDS's default 20 s)."""

from __future__ import annotations

import os
import signal
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from contingency_ros.ros.runtime_env import DISCOVERY_PROFILE, prepare_environment
from contingency_testing.stack import NodeSet, Probe

DOMAIN = 196
NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
DEFAULT_LEASE_S = 20.0      # Fast DDS 2.14's participant lease, without the profile


def test_an_environment_without_a_profile_gets_the_stacks() -> None:
    env = prepare_environment({})
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(DISCOVERY_PROFILE)
    assert DISCOVERY_PROFILE.is_file()


@pytest.mark.parametrize("chosen", [
    {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"},
    {"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"},
    {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"},
])
def test_a_profile_or_an_rmw_of_the_users_own_wins(chosen: dict[str, str]) -> None:
    env = prepare_environment(dict(chosen))
    assert env.get("FASTRTPS_DEFAULT_PROFILES_FILE") == chosen.get(
        "FASTRTPS_DEFAULT_PROFILES_FILE")
    assert {k: env[k] for k in chosen} == chosen


def _seconds(element: ET.Element) -> float:
    sec = element.find("f:sec", NS)
    nanosec = element.find("f:nanosec", NS)
    return (float(sec.text or 0) if sec is not None else 0.0) + (
        float(nanosec.text or 0) * 1e-9 if nanosec is not None else 0.0)


def test_the_profile_sets_only_the_discovery_timing() -> None:
    root = ET.parse(DISCOVERY_PROFILE).getroot()
    participants = root.findall("f:participant", NS)
    assert len(participants) == 1 and participants[0].get("is_default_profile") == "true"
    config = participants[0].find("f:rtps/f:builtin/f:discovery_config", NS)
    assert config is not None
    assert sorted(child.tag.split("}")[1] for child in config) == ["leaseAnnouncement",
                                                                   "leaseDuration"]
    lease = config.find("f:leaseDuration", NS)
    announce = config.find("f:leaseAnnouncement", NS)
    assert lease is not None and announce is not None
    assert (_seconds(lease), _seconds(announce)) == (5.0, 0.5)
    # Nothing else: transports, QoS and the discovery range stay rmw_fastrtps's.
    assert [child.tag.split("}")[1] for child in participants[0].find("f:rtps", NS) or []] == [
        "builtin"]


def test_a_sigkilled_node_leaves_the_graph_within_the_profiles_lease(tmp_path: Path) -> None:
    chosen = prepare_environment().get("FASTRTPS_DEFAULT_PROFILES_FILE")
    if chosen != str(DISCOVERY_PROFILE):
        pytest.skip(f"this shell sets its own Fast DDS profile ({chosen}) or another RMW")
    nodes = NodeSet(DOMAIN, tmp_path / "logs")
    probe = Probe(DOMAIN)

    def on_graph() -> bool:
        return "sim_node" in {n for n, _ in probe.monitor.get_node_names_and_namespaces()}

    try:
        sim = nodes.start("sim_node", "sim_node", {"seed": 1})
        assert probe.wait(on_graph, 30.0), nodes.logs()
        killed = time.monotonic()
        os.kill(sim.pid, signal.SIGKILL)
        sim.stopping = True
        # Fast DDS's default lease would keep it on the graph for 20 s.
        assert probe.wait(lambda: not on_graph(), DEFAULT_LEASE_S - 5.0), \
            f"still on the graph {time.monotonic() - killed:.1f} s after SIGKILL"
        print(f"a SIGKILLed node left the graph after {time.monotonic() - killed:.2f} s")
    finally:
        probe.close()
        nodes.stop()
