"""The planner's policy registry (``contingency_ros.ros.registry``) driven by hand with a fake
clock: which policies are usable as descriptions, weights, actions, liveliness events and graph
polls arrive, and above all that a restarted policy is never usable with the dead process's
weights."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest
import yaml
from builders import PI1_LISTED

from contingency_ros.ros.registry import (
    DEFAULT_POLICIES,
    NO_DESCRIPTION,
    NOT_ALIVE,
    REFUSED,
    USABLE,
    WAITING_FOR_WEIGHTS,
    DescriptionError,
    PolicyDescription,
    PolicyList,
    PolicyListError,
    PolicyRecord,
    PolicyRegistry,
    PolicySpec,
    served_distrust,
)

REPO = Path(__file__).resolve().parents[1]

LEASE_S = 0.75
OLD, NEW = "a" * 64, "b" * 64          # weights digests
A, B = "0123456789abcdef", "fedcba9876543210"   # process instances


def weights_of(digest: str) -> bytes:
    return digest.encode()


def decode(weights: bytes, metadata: Mapping[str, Any], what: str) -> tuple[str, Any]:
    """A fake checkpoint decoder: the weights are their digest's bytes; the 'policy' is a
    tag naming the digest it was built from."""
    text = weights.decode()
    if text == "garbage":
        raise ValueError(f"{what}: not a safetensors file")
    return text, f"mirror-of-{text[:4]}"


def description(digest: str, instance: str | None, name: str = "pi1",
                role: str = "contingency") -> PolicyDescription:
    payload: dict[str, Any] = {"name": name, "role": role, "weights_sha256": digest,
                               "metadata": {}, "since_wall_s": 12.5}
    if instance is not None:
        payload["instance"] = instance
    return PolicyDescription.parse(payload, name)


def serve(rec: PolicyRecord, digest: str, instance: str | None) -> None:
    """Description and weights of one process arrive, and are mirrored."""
    rec.on_description(description(digest, instance, rec.name, rec.role or "contingency"))
    rec.on_weights(weights_of(digest), digest)
    if rec.mirror_due():
        ok, text = rec.build_mirror(decode)
        assert ok, text


@pytest.fixture
def rec() -> PolicyRecord:
    """pi1 served by process A with weights OLD, alive by liveliness."""
    r = PolicyRecord("pi1", LEASE_S)
    r.on_publishers([b"gid-A"])
    r.on_liveliness(1, 0, 1)
    serve(r, OLD, A)
    assert r.state(0.0) == USABLE and r.mirror_digest == OLD
    assert not r.take_resync()
    return r


def test_description_and_weights_make_it_usable() -> None:
    r = PolicyRecord("pi1", LEASE_S)
    assert r.state(0.0) == NO_DESCRIPTION
    r.on_publishers([b"gid-A"])
    r.on_description(description(OLD, A))
    assert r.state(0.0) == WAITING_FOR_WEIGHTS
    r.on_weights(weights_of(OLD), OLD)
    assert r.mirror_due()
    assert r.build_mirror(decode) == (True, OLD)
    assert r.state(0.0) == USABLE and r.mirror == "mirror-of-aaaa"
    # The first liveliness event is the discovery itself, not a new process.
    r.on_liveliness(1, 0, 1)
    assert r.state(0.0) == USABLE and r.resets == 0


def test_sigkill_then_restart_with_other_weights_is_never_usable_with_the_old(
        rec: PolicyRecord) -> None:
    """A restart's order of events: the new process's liveliness and actions arrive before its
    latched description and weights. The old mirror must not drive meanwhile."""
    rec.on_liveliness(0, 1, -1)                         # SIGKILL: the lease runs out
    assert rec.state(1.0) == NOT_ALIVE
    rec.on_liveliness(1, 1, 1)                          # the new process's publisher
    assert rec.state(1.1) == NO_DESCRIPTION and not rec.usable(1.1)
    assert rec.take_resync() and rec.reset_reason and "became alive" in rec.reset_reason
    assert not rec.on_action(NEW, B, 1.2)               # its actions: not yet described
    assert rec.state(1.2) == NO_DESCRIPTION
    rec.on_publishers([b"gid-A", b"gid-B"])             # the graph poll sees it too
    assert rec.state(1.3) == NO_DESCRIPTION
    rec.on_description(description(NEW, B))
    assert rec.state(1.4) == WAITING_FOR_WEIGHTS        # the old mirror is not the new digest
    rec.on_weights(weights_of(NEW), NEW)
    assert rec.build_mirror(decode) == (True, NEW)
    assert rec.state(1.5) == USABLE and rec.mirror_digest == NEW and rec.instance == B


def test_restart_before_the_old_lease_ran_out(rec: PolicyRecord) -> None:
    """Old and new publishers both counted alive for a moment: an increase is a new one."""
    rec.on_liveliness(2, 0, 1)
    assert rec.state(0.1) == NO_DESCRIPTION
    rec.on_liveliness(1, 1, -1)                         # the old one's lease runs out
    assert rec.state(0.2) == NO_DESCRIPTION


def test_coalesced_liveliness_event_still_resets(rec: PolicyRecord) -> None:
    """Old one lost and new one alive in one event: no net alive change, one more writer."""
    rec.on_liveliness(1, 1, 0)
    assert rec.state(0.1) == NO_DESCRIPTION


def test_new_publisher_gid_resets_but_the_first_poll_does_not(rec: PolicyRecord) -> None:
    rec.on_publishers([b"gid-A"])
    assert rec.state(0.1) == USABLE
    rec.on_publishers([b"gid-A", b"gid-B"])
    assert rec.state(0.2) == NO_DESCRIPTION and rec.take_resync()
    assert "new publisher" in str(rec.reason)
    rec.on_description(description(OLD, A))             # resync: it was the same process
    rec.on_publishers([b"gid-B"])                       # gid-A left: nothing new
    assert rec.state(0.3) == USABLE and rec.resets == 1


def test_actions_of_an_unknown_instance_reset_and_strays_are_retired(
        rec: PolicyRecord) -> None:
    assert not rec.on_action(OLD, "stranger", 0.1)
    assert rec.state(0.1) == NO_DESCRIPTION and rec.take_resync()
    assert "stranger" in str(rec.reason)
    rec.on_description(description(OLD, A))             # the resync brings A's again
    assert rec.state(0.2) == USABLE
    # The stranger's later actions are ignored: no more resets, and they vouch for nothing.
    assert not rec.on_action(OLD, "stranger", 0.3)
    assert rec.state(0.3) == USABLE and rec.resets == 1


def test_dead_instance_retired_by_its_successor(rec: PolicyRecord) -> None:
    rec.on_description(description(NEW, B))             # B's description, straight away
    assert A in rec.retired
    assert not rec.on_action(OLD, A, 0.1)               # a stray from the dead process
    assert rec.resets == 0 and rec.instance == B


def test_liveliness_blip_of_the_same_process_recovers_at_once(rec: PolicyRecord) -> None:
    rec.on_liveliness(0, 1, -1)
    rec.on_liveliness(1, 0, 1)
    assert rec.state(1.0) == NO_DESCRIPTION and rec.take_resync()
    rec.on_description(description(OLD, A))             # the latched one, re-subscribed
    assert rec.state(1.0) == USABLE                      # the mirror was kept: same digest


def test_restart_with_the_same_checkpoint_reuses_the_mirror(rec: PolicyRecord) -> None:
    rec.on_liveliness(0, 1, -1)
    rec.on_liveliness(1, 1, 1)
    rec.on_description(description(OLD, B))
    assert rec.state(1.0) == USABLE and rec.instance == B and rec.mirror == "mirror-of-aaaa"


def test_reload_in_the_same_process_waits_for_the_new_weights(rec: PolicyRecord) -> None:
    # The new weights may come before or after the new description; neither alone makes the
    # old mirror stand for the new digest.
    rec.on_weights(weights_of(NEW), NEW)
    assert not rec.mirror_due() and rec.state(0.1) == USABLE     # description still OLD
    rec.on_description(description(NEW, A))
    assert rec.mirror_due() and rec.state(0.2) == WAITING_FOR_WEIGHTS
    assert rec.build_mirror(decode) == (True, NEW)
    assert rec.state(0.3) == USABLE and rec.resets == 0


def test_weights_claiming_another_checkpoint_wait_bad_ones_are_refused() -> None:
    r = PolicyRecord("pi1", LEASE_S)
    r.on_publishers([b"gid"])
    r.on_description(description(NEW, A))
    r.on_weights(weights_of(OLD), OLD)                  # the previous checkpoint's, in flight
    assert not r.mirror_due() and r.state(0.0) == WAITING_FOR_WEIGHTS
    r.on_weights(b"garbage", None)
    ok, reason = r.build_mirror(decode)
    assert not ok and "not a safetensors file" in reason and r.state(0.0) == REFUSED
    r.on_weights(weights_of(OLD), None)                 # unlabelled, of another digest
    ok, reason = r.build_mirror(decode)
    assert not ok and "differs from the description's" in reason
    r.on_weights(weights_of(NEW), NEW)
    assert r.build_mirror(decode) == (True, NEW) and r.state(0.0) == USABLE
    r.refuse_weights("too large")
    assert r.state(0.0) == REFUSED and r.reason == "too large"


def test_actions_vouch_for_liveness_only_from_the_described_process_and_weights() -> None:
    r = PolicyRecord("pi1", LEASE_S)
    r.on_publishers([b"gid"])
    r.on_liveliness(1, 0, 1)
    serve(r, OLD, A)
    r.on_liveliness(0, 1, -1)                          # an assertion lost on a busy machine
    assert r.state(10.0) == NOT_ALIVE
    assert r.on_action(OLD, A, 10.0)
    assert r.state(10.0 + LEASE_S - 1e-6) == USABLE
    assert r.state(10.0 + LEASE_S) == NOT_ALIVE
    assert not r.on_action(NEW, A, 20.0)               # another digest: a reload in flight
    assert r.state(20.0) == NOT_ALIVE and r.resets == 0
    assert not r.on_action(OLD, None, 20.0)             # no instance given: not A's
    assert r.state(20.0) == NOT_ALIVE


def test_nodes_without_instance_ids_still_work() -> None:
    r = PolicyRecord("pi1", LEASE_S)
    r.on_publishers([b"gid"])
    serve(r, OLD, None)
    assert r.state(0.0) == USABLE
    assert r.on_action(OLD, None, 0.0)
    r.on_publishers([b"gid", b"gid-2"])                # a restart is still noticed
    assert r.state(0.1) == NO_DESCRIPTION


def test_served_distrust() -> None:
    assert served_distrust(OLD, A, OLD, A) is None
    assert served_distrust(OLD, None, OLD, None) is None
    assert "without a weights digest" in str(served_distrust(None, A, OLD, A))
    assert "not the mirrored" in str(served_distrust(NEW, A, OLD, A))
    assert "not the described" in str(served_distrust(OLD, B, OLD, A))
    assert "(none given)" in str(served_distrust(OLD, None, OLD, A))


@pytest.mark.parametrize(("change", "needle"), [
    ({"name": "other"}, "names policy"),
    ({"role": "boss"}, "role"),
    ({"weights_sha256": "abc"}, "SHA-256"),
    ({"weights_sha256": "A" * 64}, "SHA-256"),
    ({"metadata": []}, "metadata"),
    ({"instance": "has space"}, "instance"),
    ({"instance": 7}, "instance"),
])
def test_bad_descriptions_are_refused(change: dict[str, Any], needle: str) -> None:
    payload = {"name": "pi1", "role": "other", "weights_sha256": OLD, "metadata": {},
               "instance": A, **change}
    with pytest.raises(DescriptionError, match=needle):
        PolicyDescription.parse(payload, "pi1")


def test_registry_orders_reports_losses_and_lists() -> None:
    reg = PolicyRegistry(LEASE_S, decode)
    for name, role, digest in (("zeta", "other", OLD), ("pi1", "contingency", NEW),
                               ("pi_star", "optimal", OLD), ("alpha", "other", NEW)):
        r = reg.add(name)
        r.on_publishers([name.encode()])
        r.on_liveliness(1, 0, 1)
        r.on_description(description(digest, A, name, role))
        r.on_weights(weights_of(digest), digest)
        r.build_mirror(reg.decode)
    assert [r.name for r in reg.usable(0.0)] == ["pi_star", "pi1", "alpha", "zeta"]
    assert reg.lost(0.0) == []
    zeta = reg.records["zeta"]
    zeta.on_action(OLD, A, 1.0)
    zeta.on_liveliness(0, 1, -1)
    assert reg.next_expiry(1.0) == pytest.approx(1.0 + LEASE_S)
    assert reg.lost(1.5) == []                          # still vouched for by its action
    assert [r.name for r in reg.lost(2.0)] == ["zeta"]
    assert reg.lost(2.1) == []                          # reported once
    assert reg.next_expiry(2.1) == math.inf
    listing = reg.listing(2.1)
    assert listing["usable"] == ["pi_star", "pi1", "alpha"]
    by_name = {p["name"]: p for p in listing["policies"]}
    assert by_name["zeta"]["state"] == NOT_ALIVE and by_name["zeta"]["alive"] is False
    assert by_name["pi1"] == {"name": "pi1", "role": "contingency", "weights_sha256": NEW,
                              "instance": A, "state": USABLE, "alive": True, "reason": None,
                              "resets": 0, "advertised_wall_s": 12.5}
    reg.remove("zeta")
    assert "zeta" not in reg


# ------------------------------------------------------------------ the list of allowed policies
def test_policy_entries_parse() -> None:
    assert PolicySpec.parse("pi_star:optimal") == PolicySpec("pi_star", "optimal", "")
    assert PolicySpec.parse(" pi1 : contingency : ABCDEF01 ") == PolicySpec(
        "pi1", "contingency", "abcdef01")
    assert str(PolicySpec("pi1", "contingency", "abcdef01")) == "pi1:contingency:abcdef01"
    listed = PolicyList.parse(PI1_LISTED)
    assert listed.admits("pi_star") and listed.admits("pi1") and not listed.admits("rogue")
    assert str(listed) == "pi_star:optimal, pi1:contingency"


def test_the_default_allow_list_is_the_default_stacks() -> None:
    """A planner_node started without a params file admits the recommended controller's
    policies, as config/stack.yaml lists them, and nothing else."""
    stack = yaml.safe_load((REPO / "config" / "stack.yaml").read_text())
    assert list(DEFAULT_POLICIES) == stack["planner_node"]["ros__parameters"]["policies"]
    listed = PolicyList.parse(DEFAULT_POLICIES)
    assert [listed.admits(n) for n in ("pi_star", "pi1_rbinit", "pi2_rbinit", "pi1")] == [
        True, True, True, False]
    assert PolicyList.parse(["pi1:other"], allow_unlisted=True).admits("rogue")


@pytest.mark.parametrize(("entry", "needle"), [
    ("pi_star", "not of the form"),
    ("a:b:c:d", "not of the form"),
    ("9lives:optimal", "does not match"),
    ("pi1:boss", "role 'boss'"),
    ("pi1:other:abc", "8 to 64 hex digits"),
    ("pi1:other:" + "g" * 8, "8 to 64 hex digits"),
])
def test_bad_policy_entries_are_refused(entry: str, needle: str) -> None:
    with pytest.raises(PolicyListError, match=needle):
        PolicySpec.parse(entry)


def test_a_policy_listed_twice_is_refused() -> None:
    with pytest.raises(PolicyListError, match="listed twice"):
        PolicyList.parse(["pi1:other", "pi1:contingency"])


def test_unlisted_policies_are_not_admitted_and_reported_once_while_present() -> None:
    reg = PolicyRegistry(LEASE_S, decode, PolicyList.parse(PI1_LISTED))
    with pytest.raises(KeyError):
        reg.add("rogue")
    assert reg.note_unlisted(["rogue", "pi1"]) == ["rogue"]
    assert reg.note_unlisted(["rogue"]) == []              # still there: not again
    assert reg.note_unlisted(["zed", "rogue"]) == ["zed"]
    assert reg.note_unlisted([]) == [] and reg.ignored == set()
    assert reg.note_unlisted(["rogue"]) == ["rogue"]       # it came back
    assert PolicyRegistry(LEASE_S, decode).note_unlisted(["rogue"]) == []   # no list: any


def test_listed_policy_with_another_role_or_digest_is_refused_and_never_mirrored() -> None:
    reg = PolicyRegistry(LEASE_S, decode, PolicyList.parse(
        ["pi_star:optimal", "pi1:contingency:" + NEW[:8], "pi2:other"]))
    impostor = reg.add("pi2")
    impostor.on_publishers([b"gid"])
    impostor.on_description(description(OLD, A, "pi2", "optimal"))   # claims pi* 's role
    impostor.on_weights(weights_of(OLD), OLD)
    assert impostor.state(0.0) == REFUSED and not impostor.mirror_due()
    assert "lists it as 'other'" in str(impostor.reason) and impostor.mirror is None
    wrong = reg.add("pi1")
    wrong.on_publishers([b"gid"])
    wrong.on_description(description(OLD, A, "pi1", "contingency"))
    wrong.on_weights(weights_of(OLD), OLD)
    assert wrong.state(0.0) == REFUSED and "listed digest" in str(wrong.reason)
    assert not wrong.mirror_due()
    # The listed weights arrive (a reload): accepted.
    wrong.on_description(description(NEW, A, "pi1", "contingency"))
    wrong.on_weights(weights_of(NEW), NEW)
    assert wrong.mirror_due() and wrong.build_mirror(decode) == (True, NEW)
    assert wrong.state(0.0) == USABLE and wrong.reason is None
    # Weights arriving again do not lift a role refusal; a reset does not either (the next
    # description is checked again).
    impostor.on_weights(weights_of(OLD), OLD)
    assert impostor.state(0.0) == REFUSED
    impostor.reset("test")
    impostor.on_description(description(OLD, A, "pi2", "optimal"))
    assert impostor.state(0.0) == REFUSED
    assert [r.name for r in reg.usable(0.0)] == ["pi1"]
    listing = reg.listing(0.0)
    assert {p["name"]: p["state"] for p in listing["policies"]} == {"pi1": USABLE,
                                                                     "pi2": REFUSED}


def test_escape_hatch_admits_unlisted_with_their_declared_role_but_checks_listed() -> None:
    reg = PolicyRegistry(LEASE_S, decode, PolicyList.parse(["pi1:contingency"],
                                                           allow_unlisted=True))
    rogue = reg.add("rogue")
    assert rogue.expected is None
    rogue.on_publishers([b"gid"])
    serve(rogue, OLD, A)
    rogue.on_description(description(OLD, A, "rogue", "optimal"))
    assert rogue.state(0.0) == USABLE and rogue.role == "optimal"
    pi1 = reg.add("pi1")
    pi1.on_publishers([b"gid"])
    pi1.on_description(description(OLD, A, "pi1", "optimal"))
    assert pi1.state(0.0) == REFUSED


def test_the_stack_refuses_policy_sections_the_list_would_not_let_drive() -> None:
    from contingency_ros.cli.stack import StackError, stack_nodes

    def config(planner: dict[str, Any], role: str = "other") -> dict[str, dict[str, Any]]:
        return {"/**": {}, "sim_node": {}, "planner_node": planner,
                "policy_pi_star": {"policy_name": "pi_star", "role": "optimal",
                                   "checkpoint": "models/pi_star"},
                "policy_pi2": {"policy_name": "pi2", "role": role, "checkpoint": "models/x"}}

    with pytest.raises(StackError, match="'pi2' is not in planner_node's policies"):
        stack_nodes(config({}), record=False)          # the default list: pi_star, pi1
    listed = {"policies": ["pi_star:optimal", "pi2:contingency"]}
    with pytest.raises(StackError, match="lists it as 'contingency'"):
        stack_nodes(config(listed), record=False)
    assert len(stack_nodes(config(listed, "contingency"), record=False)) == 4
    assert len(stack_nodes(config(listed, ""), record=False)) == 4     # the checkpoint's role
    assert len(stack_nodes(config({"allow_unlisted_policies": True}), record=False)) == 4
    with pytest.raises(StackError, match="role 'boss'"):
        stack_nodes(config({"policies": ["pi2:boss"]}), record=False)


def test_policy_lists_reach_the_command_line_as_yaml_sequences() -> None:
    import yaml

    from contingency_ros.ros.processes import ros_value

    text = ros_value(["pi_star:optimal", "pi1:contingency:abcdef01"])
    assert text == '["pi_star:optimal", "pi1:contingency:abcdef01"]'
    assert yaml.safe_load(text) == ["pi_star:optimal", "pi1:contingency:abcdef01"]
    assert ros_value([1, 2.5, True]) == "[1, 2.5, true]"
