"""Bad input over the wire: the test process publishes malformed observations, scenes
(contingency_msgs/PerceivedScene), weights, descriptions and actions (PolicyDescription,
PolicyAction), commands, episode events (EpisodeEvent) and policy listings (PlannerPolicies)
into a running stack (real processes, realtime sim at 10 Hz). Every one must be dropped with a
diagnostic naming the problem; no node may crash, and the commands must keep coming from
trusted policies."""

from __future__ import annotations

import functools
import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from geometry_msgs.msg import AccelStamped
from safetensors.torch import save as safetensors_save
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

from contingency_msgs.msg import (
    EpisodeEvent,
    PerceivedScene,
    PerceivedTarget,
    PlannerPolicies,
    PolicyAction,
)
from contingency_ros.ros import qos, topics
from contingency_ros.ros.convert import (
    DIGEST_PREFIX,
    action_msg,
    description_msg,
    weights_msg,
)
from contingency_ros.ros.topics import Label
from contingency_ros.scenario import load_scenario
from contingency_testing.stack import NodeSet, Probe, write_checkpoints

DOMAIN = 131
SC = load_scenario()
OBS_SIZE = SC.observation.size
N_TARGETS = SC.targets.count
FAR_EPISODE = 999999
FAR = f"e{FAR_EPISODE}/d0"   # a label no real decision has: rejection must come from the content


class Env:
    def __init__(self, nodes: NodeSet, probe: Probe, models: Path, started: float) -> None:
        self.nodes, self.probe, self.models, self.started = nodes, probe, models, started

    def check(self) -> None:
        for p in self.nodes.procs:
            if p.poll() is not None:
                raise AssertionError(f"{p.name} died ({p.poll()}):\n{self.nodes.logs()}")

    def problems(self, node: str, kind: str, since: float) -> list:
        return [s for s in self.probe.monitor.problems(kind, since)
                if s.name.startswith(node + ":")]

    def expect(self, node: str, kind: str, count: int, since: float,
               timeout_s: float = 15.0) -> list:
        ok = self.probe.wait(lambda: len(self.problems(node, kind, since)) >= count, timeout_s,
                             self.check)
        got = self.problems(node, kind, since)
        assert ok, f"{node}: {len(got)} '{kind}' diagnostics, expected {count}"
        return got

    def latest_label(self) -> Label:
        assert self.probe.wait(lambda: bool(self.probe.monitor.decisions), 15.0, self.check)
        return Label.parse(self.probe.monitor.decisions[-1][1]["label"])


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Env]:
    tmp = tmp_path_factory.mktemp("bad_input")
    models = write_checkpoints(tmp / "models", [("pi_star", "optimal", 0),
                                                ("pi1_rbinit", "contingency", 1)])
    nodes = NodeSet(DOMAIN, tmp / "logs")
    probe = Probe(DOMAIN)
    try:
        # A generous command timeout: the test asserts the sim never fell back, which a
        # stalled or crashed node would break, but a loaded machine's scheduling should not.
        nodes.start("sim_node", "sim_node", {"mode": "realtime", "realtime_rate_hz": 10.0,
                                             "command_timeout_s": 2.0, "seed": 11})
        # The impostors of the tests below are listed: their content, not their name, must
        # be what the planner refuses them for.
        nodes.start("planner_node", "planner_node", {
            "max_weights_bytes": 1 << 20,
            "policies": ["pi_star:optimal", "pi1:contingency", "forged:contingency",
                         "huge:contingency", "bf16:contingency", "garbled:other"]})
        nodes.start("policy_node", "policy_pi_star", {
            "policy_name": "pi_star", "role": "optimal", "checkpoint": str(models / "pi_star")})
        nodes.start("policy_node", "policy_pi1", {
            "policy_name": "pi1", "role": "contingency",
            "checkpoint": str(models / "pi1_rbinit")})
        e = Env(nodes, probe, models, time.monotonic())
        assert probe.wait(lambda: probe.monitor.usable_policies() == ["pi_star", "pi1"], 90.0,
                          e.check), nodes.logs()
        e.started = time.monotonic()
        yield e
    finally:
        probe.close()
        nodes.stop()
        assert not [p.name for p in nodes.procs if p.running]


def _obs(label: str, values: list[float]) -> Float32MultiArray:
    msg = Float32MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(values), stride=len(values))]
    msg.data = values
    return msg


def test_malformed_observations(env: Env) -> None:
    since = time.monotonic()
    bad = [
        _obs(FAR, [0.5] * (OBS_SIZE - 1)),                       # wrong size
        _obs(FAR, [0.5] * (OBS_SIZE - 1) + [math.nan]),          # NaN
        _obs(FAR, [math.inf] + [0.5] * (OBS_SIZE - 1)),          # inf
        _obs("garbage", [0.5] * OBS_SIZE),                       # not a label
        _obs(FAR, [0.5] * 200_000),                              # oversize
        Float32MultiArray(data=[0.5] * OBS_SIZE),                # no layout at all
    ]
    for msg in bad:
        env.probe.publish(msg, topics.OBSERVATION, qos.STATE, subscribers=3)
    for node in ("policy_pi_star", "policy_pi1", "planner_node"):
        got = env.expect(node, "bad_observation", len(bad), since)
        texts = " | ".join(s.message for s in got)
        for needle in ("values", "NaN or inf", "not of the form", "layout.dim is empty"):
            assert needle in texts, (node, texts)
    # No policy answered them.
    assert not any(d["label"] == FAR for _, d in env.probe.monitor.decisions)


def test_duplicate_and_stale_labels(env: Env) -> None:
    since = time.monotonic()
    old = env.latest_label()
    env.probe.publish(_obs(str(old), [0.1] * OBS_SIZE), topics.OBSERVATION, qos.STATE, 3)
    def refused_by(node: str) -> bool:
        return bool(env.problems(node, "duplicate_label", since)
                    or env.problems(node, "out_of_order_label", since))

    for node in ("policy_pi_star", "policy_pi1"):
        assert env.probe.wait(functools.partial(refused_by, node), 15.0, env.check), node
    # A stale scene, and a newer label with a stamp from the past. The label is read again
    # (the sim went on meanwhile), and the newer one is in a far episode, so that it is newer
    # than anything the sim can have sent by the time it arrives.
    old = env.latest_label()
    stale = _scene(old.episode, old.decision)
    env.probe.publish(stale, topics.SCENE, qos.STATE)
    newer = _scene(old.episode + 100_000, 0)                   # stamp 0: older than any
    env.probe.publish(newer, topics.SCENE, qos.STATE)
    assert env.probe.wait(lambda: bool(env.problems("planner_node", "duplicate_label", since)
                                       or env.problems("planner_node", "out_of_order_label",
                                                       since)), 15.0, env.check)
    env.expect("planner_node", "out_of_order_stamp", 1, since)


def _scene(episode: int = FAR_EPISODE, decision: int = 0, targets: int = N_TARGETS,
           **ego: float) -> PerceivedScene:
    """A well-formed scene (stamp 0) of ``targets`` targets; ``ego`` sets the ego's fields."""
    msg = PerceivedScene(episode=episode, decision=decision, ego_progress_m=1.0,
                         ego_speed_mps=5.0, ego_applied_accel_mps2=0.0)
    msg.header.frame_id = topics.MAP_FRAME
    for k, v in ego.items():
        setattr(msg, k, v)
    msg.targets = [PerceivedTarget(id=i, distance_m=10.0 + 5.0 * i, speed_mps=9.0)
                   for i in range(targets)]
    return msg


def _with_target(msg: PerceivedScene, index: int, **fields: float) -> PerceivedScene:
    for k, v in fields.items():
        setattr(msg.targets[index], k, v)
    return msg


def test_malformed_scenes(env: Env) -> None:
    """Each is in a far episode: accepted, it would start that episode in the planner (and
    every real scene after it would be refused as out of order), so each must be refused for
    its content."""
    since = time.monotonic()
    duplicate = _scene()
    duplicate.targets[1].id = duplicate.targets[0].id
    bad = [_with_target(_scene(), 0, distance_m=math.nan),              # NaN
           _with_target(_scene(), 1, speed_mps=math.inf),               # inf
           _scene(ego_progress_m=math.nan),                             # NaN ego field
           _scene(ego_applied_accel_mps2=math.nan),
           _with_target(_scene(), 2, speed_mps=-5.0),                   # negative speed
           _scene(ego_speed_mps=-1.0),
           _with_target(_scene(), 0, speed_variance_m2ps2=-1.0),        # negative variance
           _with_target(_scene(), 0, speed_mps=1e6),                    # not physical
           duplicate,                                                   # duplicate track ids
           _scene(targets=1025)]                                        # too many targets
    for msg in bad:
        env.probe.publish(msg, topics.SCENE, qos.STATE)
    got = env.expect("planner_node", "bad_scene", len(bad), since)
    texts = " | ".join(s.message for s in got)
    for needle in ("NaN or inf", "ego_s_m is nan", "applied_accel_mps2 is nan",
                   "a speed is negative", "variance is negative", "speeds outside",
                   "must be distinct", "more than 1024"):
        assert needle in texts, (needle, texts)
    assert all(f"scene e{FAR_EPISODE}/d0" in s.message for s in got), texts
    # The planner stayed on the sim's episodes.
    t = time.monotonic()
    assert env.probe.wait(lambda: len(env.probe.decisions_since(t)) >= 3, 15.0, env.check)
    assert all(d["episode"] < FAR_EPISODE for d in env.probe.decisions_since(since))


def test_weights_failing_digest_and_oversize_weights_are_refused(env: Env) -> None:
    since = time.monotonic()
    meta = json.loads((env.models / "pi_star.json").read_text())
    other_weights = (env.models / "pi1_rbinit.safetensors").read_bytes()
    # "bf16": a valid safetensors file whose dtype numpy (and so a policy) cannot hold.
    bf16 = safetensors_save({"layers.0.weight": torch.zeros(64, OBS_SIZE, dtype=torch.bfloat16)})
    # "forged": pi_star's metadata and digest, pi1's weights claiming to be pi_star's.
    for name, weights in (("forged", other_weights), ("huge", b"\0" * (2 << 20)),
                          ("bf16", bf16)):
        desc = description_msg(name, "contingency", "", meta["weights_sha256"], len(weights),
                               meta, "/impostor", "", time.time())
        env.probe.publish(desc, topics.policy_topic(name, "description"), qos.LATCHED,
                          subscribers=0)
        env.probe.publish(weights_msg(weights, meta["weights_sha256"]),
                          topics.policy_topic(name, "weights"), qos.LATCHED, subscribers=0)
        # Alive: only the weights can be the reason for refusing it.
        env.probe.publisher(PolicyAction, topics.policy_topic(name, "action"),
                            qos.action_publisher())
    got = env.expect("planner_node", "refused_weights", 3, since, timeout_s=30.0)
    texts = " | ".join(s.message for s in got)
    assert "digest" in texts and "forged" in texts, texts
    assert "more than the limit" in texts, texts
    assert "dtype 'BF16'" in texts, texts

    def listed() -> dict:
        return {p["name"]: p for p in (env.probe.monitor.policies or {}).get("policies", [])}

    assert env.probe.wait(lambda: listed().get("forged", {}).get("state") == "refused", 15.0)
    assert env.probe.monitor.usable_policies() == ["pi_star", "pi1"]
    t = time.monotonic()
    assert env.probe.wait(lambda: len(env.probe.decisions_since(t)) >= 5, 15.0, env.check)
    assert all([p["name"] for p in d["policies"]] == ["pi_star", "pi1"]
               for d in env.probe.decisions_since(t))


def test_bad_description_and_bad_action(env: Env) -> None:
    import numpy as np

    since = time.monotonic()
    topic = topics.policy_topic("garbled", "description")
    meta = json.loads((env.models / "pi1_rbinit.json").read_text())

    def garbled(**fields: object) -> object:
        msg = description_msg("garbled", "other", "", meta["weights_sha256"], 1, meta, "/x", "",
                              time.time())
        for k, v in fields.items():
            setattr(msg, k, v)
        return msg

    env.probe.publish(garbled(metadata_json="{not json"), topic, qos.LATCHED, subscribers=0)
    env.expect("planner_node", "bad_description", 1, since, timeout_s=30.0)
    # The planner is subscribed now: each of these arrives too. One at a time: the latched
    # topic keeps only the latest message, so one sent before the previous was delivered
    # could replace it.
    for n, fields in enumerate(({"metadata_json": "[1, 2]"}, {"role": "boss"},
                                {"name": "someone_else"}, {"weights_sha256": "not hex"},
                                {"instance": "x y"}), start=2):
        env.probe.publish(garbled(**fields), topic, qos.LATCHED)
        env.expect("planner_node", "bad_description", n, since)
    got = env.problems("planner_node", "bad_description", since)
    texts = " | ".join(s.message for s in got)
    for needle in ("not valid JSON", "expected an object", "role 'boss'", "names policy",
                   "weights_sha256", "instance"):
        assert needle in texts, (needle, texts)
    # Actions outside the action set, with NaN or too few Q-values, from a malformed process
    # id, on a known policy's topic.
    pub = env.probe.publisher(PolicyAction, topics.policy_topic("pi1", "action"),
                              qos.action_publisher())
    assert env.probe.wait(lambda: pub.get_subscription_count() >= 1, 15.0)
    q = np.zeros(6, np.float32)
    bad = [action_msg(Label(0, 0), 17, q, "0" * 64),
           action_msg(Label(0, 0), 0, np.full(6, np.nan, np.float32), "0" * 64),
           action_msg(Label(0, 0), 0, q[:5], "0" * 64),
           action_msg(Label(0, 0), 0, q, "0" * 64, "x y")]
    for msg in bad:
        pub.publish(msg)
    got = env.expect("planner_node", "bad_action", len(bad), since)
    texts = " | ".join(s.message for s in got)
    for needle in ("action index 17", "NaN or inf", "5 Q-values", "instance 'x y'"):
        assert needle in texts, (needle, texts)


def test_bad_commands_and_episode_events(env: Env) -> None:
    since = time.monotonic()
    current = env.latest_label()
    for label, accel in ((str(current), 3.3), (str(current), math.nan), ("nope", 1.0)):
        cmd = AccelStamped()
        cmd.header.frame_id = label
        cmd.accel.linear.x = accel
        env.probe.publish(cmd, topics.COMMAND, qos.STATE)
    got = env.expect("sim_node", "bad_command", 3, since)
    texts = " | ".join(s.message for s in got)
    assert "not in the action set" in texts and "acceleration is nan" in texts, texts
    # The policy nodes read the episode events (the planner does not subscribe to them: it
    # starts an episode at its first scene). Subscribers: both policies and the probe.
    for event in (EpisodeEvent(event="restart", episode=FAR_EPISODE), EpisodeEvent(),
                  EpisodeEvent(event="end", episode=FAR_EPISODE, outcome="crash")):
        env.probe.publish(event, topics.EPISODE, qos.EPISODE, subscribers=3)
    for node in ("policy_pi_star", "policy_pi1"):
        got = env.expect(node, "bad_episode_event", 3, since)
        texts = " | ".join(s.message for s in got)
        assert "'restart'" in texts and "''" in texts and "'crash'" in texts, texts
    assert not env.problems("planner_node", "bad_episode_event", since)
    # A policy listing naming no valid policy (the sim reads it to decide when to start).
    env.probe.publish(PlannerPolicies(usable=["no good", ""]), topics.PLANNER_POLICIES,
                      qos.LATCHED, subscribers=2)
    got = env.expect("sim_node", "bad_planner_policies", 1, since)
    assert "'no good'" in got[0].message, got[0].message


def test_nodes_survived_and_commands_kept_coming_from_trusted_policies(env: Env) -> None:
    env.check()
    t = time.monotonic()
    assert env.probe.wait(lambda: len(env.probe.decisions_since(t)) >= 10, 15.0, env.check)
    sources = {d["source"] for d in env.probe.decisions_since(env.started)}
    assert sources <= {"policy_node", "mirror"}, sources
    # The sim never had to fall back: a command came for every decision.
    assert not env.problems("sim_node", "command_timeout", env.started)
    assert DIGEST_PREFIX == "sha256:"
