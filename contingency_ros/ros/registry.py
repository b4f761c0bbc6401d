"""The planner's policy registry: what it knows of each discovered ``/policy/<name>`` and which
policies are usable. Plain state machines (no rclpy) that take the time as an argument: the
planner node feeds them what arrives and what the graph shows, and a unit test drives them with a
fake clock.

A policy is *usable* when

1. its description is **confirmed**: it was received from the process that serves the policy
   now. Every policy node draws a per-process ``instance`` id that its description and its
   actions carry;
2. it is **alive**: its action publisher asserts liveliness (QoS, AUTOMATIC), or it served a
   valid action of the described instance with the described weights within the lease;
3. its **mirror** was built from weights whose digest is the confirmed description's;
4. its node is **active**: the last lifecycle transition event of the node publishing its
   description did not leave it outside the active state (state ``inactive`` from the event
   on; the liveliness lease stays the guard against a node that dies without a transition).
   A description newer than the one confirmed when it left (a node only advertises once
   active) makes it active again.

Why (1): a SIGKILLed node stays in the DDS graph for 20 s, so its record (description, weights,
mirror) stays too, only "not alive". When a new process starts serving the same name, its action
publisher's liveliness and its first actions reach the planner before its latched description
and weights; without (1) the old record was alive again, with the dead process's mirror, and
planned and commanded with the old weights until the new description arrived. So every sign
that another process may be serving resets the record (the description is no longer
confirmed, ``resync_wanted``: the planner subscribes to the latched description again, which
brings the current one):

- a liveliness event in which a publisher became alive (a new publisher, or an old one back
  after its lease ran out), after the first event;
- a publisher of the action topic with a GID not seen before (graph poll);
- a well-formed action whose ``instance`` is neither the described one nor one retired by a
  later description.

A reset keeps the mirror: a description that arrives again with the same digest (the same
process after a liveliness blip, or a restart with the same checkpoint) makes the record usable
at once; another digest waits for its weights. Served actions are trusted only if their digest
and instance are those the planner planned with (``served_distrust``).

Only listed policies may drive: the planner's ``policies`` parameter is a ``PolicyList`` of
``name:role[:sha256prefix]`` entries. A policy whose name is not listed is never subscribed to
(``PolicyRegistry.note_unlisted`` reports each once, while it stays in the graph); a listed one
whose description names another role, or weights whose digest does not start with the listed
prefix, is refused (state ``refused``) and never mirrored. ``allow_unlisted`` (the planner's
``allow_unlisted_policies``) admits any name, with its self-declared role, for experiments.
"""

from __future__ import annotations

import math
import re
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from .topics import POLICY_NAME_PATTERN, valid_policy_name

ROLE_ORDER = {"optimal": 0, "contingency": 1, "other": 2}
INSTANCE_PATTERN = r"[A-Za-z0-9_-]{1,64}"
_INSTANCE = re.compile(rf"^{INSTANCE_PATTERN}$")
_DIGEST = re.compile(r"^[0-9a-f]{64}$")

INACTIVE = "inactive"
NO_DESCRIPTION = "no_description"
NOT_ALIVE = "not_alive"
REFUSED = "refused"
WAITING_FOR_WEIGHTS = "waiting_for_weights"
USABLE = "usable"

# decode(weights, metadata, what) -> (weights digest, policy); raises ValueError with the reason
Decoder = Callable[[bytes, Mapping[str, Any], str], tuple[str, Any]]


class DescriptionError(ValueError):
    """A policy description is malformed; the text says what and with which value."""


class PolicyListError(ValueError):
    """An entry of the planner's ``policies`` parameter is malformed; the text says which."""


_DIGEST_PREFIX = re.compile(r"^[0-9a-f]{8,64}$")
POLICY_ENTRY_FORMAT = "name:role[:sha256prefix]"
# The planner's own default, for a planner_node started without a params file: the recommended
# controller's policies, as config/stack.yaml lists them (each named after the checkpoint it
# serves: models/pi_star, models/pi1_rbinit, models/pi2_rbinit). config/paper_pair.yaml sets the
# paper's pair.
DEFAULT_POLICIES = ("pi_star:optimal", "pi1_rbinit:contingency", "pi2_rbinit:contingency")


@dataclass(frozen=True)
class PolicySpec:
    """One policy allowed to drive: its name, the role it must declare and, optionally, a
    prefix (8 to 64 hex digits) of the SHA-256 digest its weights must have."""

    name: str
    role: str
    digest_prefix: str = ""        # "" = any weights

    @classmethod
    def parse(cls, entry: str) -> PolicySpec:
        """``name:role`` or ``name:role:sha256prefix``."""
        parts = entry.strip().split(":")
        if len(parts) not in (2, 3):
            raise PolicyListError(f"policy entry {entry!r} is not of the form "
                                  f"{POLICY_ENTRY_FORMAT}")
        name, role = parts[0].strip(), parts[1].strip()
        prefix = parts[2].strip().lower() if len(parts) == 3 else ""
        if not valid_policy_name(name):
            raise PolicyListError(f"policy entry {entry!r}: name {name!r} does not match "
                                  f"{POLICY_NAME_PATTERN}")
        if role not in ROLE_ORDER:
            raise PolicyListError(f"policy entry {entry!r}: role {role!r} is not one of "
                                  f"{list(ROLE_ORDER)}")
        if len(parts) == 3 and not _DIGEST_PREFIX.match(prefix):
            raise PolicyListError(f"policy entry {entry!r}: digest {prefix!r} is not 8 to 64 "
                                  "hex digits of the weights' SHA-256")
        return cls(name, role, prefix)

    def __str__(self) -> str:
        return f"{self.name}:{self.role}" + (f":{self.digest_prefix}" if self.digest_prefix
                                             else "")

    def mismatch(self, desc: PolicyDescription) -> str | None:
        """Why ``desc`` may not drive as this listed policy (None: it may)."""
        if desc.role != self.role:
            return (f"policy {self.name}: describes itself as {desc.role!r}, but the planner's "
                    f"policies parameter lists it as {self.role!r}; refused")
        if not desc.digest.startswith(self.digest_prefix):
            return (f"policy {self.name}: weights {desc.digest[:12]}... do not match the "
                    f"listed digest {self.digest_prefix[:12]}...; refused")
        return None


class PolicyList:
    """The policies allowed to drive (the planner's ``policies`` parameter), and whether
    unlisted ones are admitted too (``allow_unlisted``: experiments only)."""

    def __init__(self, specs: Iterable[PolicySpec], allow_unlisted: bool = False) -> None:
        self.specs: dict[str, PolicySpec] = {}
        for spec in specs:
            if spec.name in self.specs:
                raise PolicyListError(f"policy {spec.name!r} is listed twice")
            self.specs[spec.name] = spec
        self.allow_unlisted = allow_unlisted

    @classmethod
    def parse(cls, entries: Iterable[str], allow_unlisted: bool = False) -> PolicyList:
        return cls((PolicySpec.parse(e) for e in entries if e.strip()), allow_unlisted)

    @classmethod
    def anything(cls) -> PolicyList:
        return cls((), allow_unlisted=True)

    def admits(self, name: str) -> bool:
        return self.allow_unlisted or name in self.specs

    def spec(self, name: str) -> PolicySpec | None:
        return self.specs.get(name)

    def __str__(self) -> str:
        listed = ", ".join(str(s) for s in self.specs.values()) or "none"
        return listed + (" (and any unlisted)" if self.allow_unlisted else "")


def valid_instance(text: object) -> bool:
    return isinstance(text, str) and bool(_INSTANCE.match(text))


@dataclass(frozen=True)
class PolicyDescription:
    """A validated ``/policy/<name>/description``."""

    name: str
    role: str
    digest: str                   # weights_sha256
    instance: str | None          # the serving process's id (None: a node that gives none)
    metadata: Mapping[str, Any]
    since_wall_s: float | None

    @classmethod
    def parse(cls, payload: Mapping[str, Any], name: str) -> PolicyDescription:
        """Validate the JSON object of policy ``name``'s description."""
        what = f"policy {name} description"
        role, digest = payload.get("role"), payload.get("weights_sha256")
        if payload.get("name") != name:
            raise DescriptionError(f"{what}: names policy {payload.get('name')!r}")
        if role not in ROLE_ORDER:
            raise DescriptionError(f"{what}: role {role!r} is not one of {list(ROLE_ORDER)}")
        if not isinstance(digest, str) or not _DIGEST.match(digest):
            raise DescriptionError(f"{what}: weights_sha256 {digest!r} is not a SHA-256 hex "
                                   "digest")
        metadata = payload.get("metadata")
        if not isinstance(metadata, dict):
            raise DescriptionError(f"{what}: no metadata object")
        instance = payload.get("instance")
        if instance is not None and not valid_instance(instance):
            raise DescriptionError(f"{what}: instance {instance!r} does not match "
                                   f"{INSTANCE_PATTERN}")
        since = payload.get("since_wall_s")
        return cls(name, str(role), digest, instance, metadata,
                   float(since) if isinstance(since, int | float) else None)


def served_distrust(served_digest: str | None, served_instance: str | None, digest: str,
                    instance: str | None) -> str | None:
    """Why a served action may not be used for a decision planned with the mirror of weights
    ``digest`` described by process ``instance`` (None: it may)."""
    if served_digest is None:
        return "served an action without a weights digest"
    if served_digest != digest:
        return (f"served with weights {served_digest[:12]}..., not the mirrored "
                f"{digest[:12]}...")
    if instance is not None and served_instance != instance:
        return (f"served from process {served_instance or '(none given)'}, not the described "
                f"{instance}")
    return None


class PolicyRecord:
    """What the planner knows of one ``/policy/<name>``. Times are monotonic seconds."""

    def __init__(self, name: str, lease_s: float, expected: PolicySpec | None = None) -> None:
        self.name = name
        self.lease_s = lease_s
        self.expected = expected                 # its entry in the policy list (None: any)
        self.disallowed: str | None = None       # why its description is refused by the list
        self.description: PolicyDescription | None = None   # confirmed: the serving process's
        self.stale: PolicyDescription | None = None         # the one the last reset invalidated
        self.weights: bytes | None = None
        self.weights_claimed: str | None = None
        self.mirror: Any = None
        self.mirror_digest: str | None = None
        self.refused: str | None = None          # why the current checkpoint was refused
        self.alive_count: int | None = None      # from liveliness events; None until the first
        self.writers: int | None = None          # alive + not alive, from the same events
        self.publishers = 0                      # action publishers in the graph (last poll)
        self.gids: set[bytes] | None = None      # every action publisher GID seen
        # Valid actions of the described process vouch for it until then: a node that is
        # serving is alive even if a liveliness assertion got lost on a starved machine.
        self.active_until = -math.inf
        self.retired: set[str] = set()           # instances a later description replaced
        self.strangers: set[str] = set()         # instances seen in actions, not described
        self.reset_reason: str | None = None
        self.resets = 0
        self.resync_wanted = False
        self.was_alive = False                   # as last reported (``PolicyRegistry.lost``)
        self.actions: OrderedDict[Any, Any] = OrderedDict()   # the node's served actions
        self.inactive: str | None = None         # why its node is not active (None: it is)
        self.inactive_since: PolicyDescription | None = None  # confirmed when it left

    # --------------------------------------------------------------------------- state
    @property
    def role(self) -> str:
        d = self.description or self.stale
        return d.role if d is not None else ""

    @property
    def digest(self) -> str | None:
        return self.description.digest if self.description is not None else None

    @property
    def instance(self) -> str | None:
        return self.description.instance if self.description is not None else None

    def alive(self, now: float) -> bool:
        if now < self.active_until:
            return True
        return self.alive_count > 0 if self.alive_count is not None else self.publishers > 0

    def alive_only_by_actions(self, now: float) -> bool:
        return self.alive_count == 0 and now < self.active_until

    def state(self, now: float) -> str:
        if self.inactive is not None:
            return INACTIVE
        if self.description is None:
            return NO_DESCRIPTION
        if not self.alive(now):
            return NOT_ALIVE
        if self.disallowed is not None or self.refused is not None:
            return REFUSED
        if self.mirror is None or self.mirror_digest != self.description.digest:
            return WAITING_FOR_WEIGHTS
        return USABLE

    def usable(self, now: float) -> bool:
        return self.state(now) == USABLE

    @property
    def reason(self) -> str | None:
        """Why it is not usable, where there is more to say than its state."""
        if self.inactive is not None:
            return self.inactive
        if self.disallowed is not None:
            return self.disallowed
        if self.refused is not None:
            return self.refused
        return self.reset_reason if self.description is None else None

    # -------------------------------------------------------------------------- events
    def reset(self, why: str) -> None:
        """Another process may be serving: the description is no longer confirmed until one
        arrives again (``resync_wanted``: the caller re-subscribes to the latched one)."""
        if self.description is not None:
            self.stale = self.description
        self.description = None
        self.refused = None
        self.disallowed = None
        self.active_until = -math.inf
        self.reset_reason = why
        self.resets += 1
        self.resync_wanted = True

    def on_lifecycle(self, active: bool, why: str) -> bool:
        """A lifecycle transition event of its node: ``active`` when it entered the active
        state; ``why`` names the transition. True if that changed whether it is active."""
        if active == (self.inactive is None):
            return False
        if active:
            self.inactive = self.inactive_since = None
        else:
            self.inactive, self.inactive_since = why, self.description or self.stale
        return True

    def take_resync(self) -> bool:
        wanted, self.resync_wanted = self.resync_wanted, False
        return wanted

    def on_description(self, desc: PolicyDescription) -> None:
        """A description arrived: it is the serving process's (the newest wins); every other
        instance seen so far is retired, so that its stray actions reset nothing."""
        previous = self.description or self.stale
        for d in (self.description, self.stale):
            if d is not None and d.instance is not None and d.instance != desc.instance:
                self.retired.add(d.instance)
        self.retired |= self.strangers - {desc.instance}
        self.strangers.clear()
        if desc.instance is not None:
            self.retired.discard(desc.instance)
        if previous is None or previous.digest != desc.digest:
            self.refused = None
        self.description, self.stale, self.reset_reason = desc, None, None
        left = self.inactive_since
        if self.inactive is not None and left is not None and (
                (left.instance, left.since_wall_s) != (desc.instance, desc.since_wall_s)):
            self.inactive = self.inactive_since = None    # advertised since: active again
        self.disallowed = self.expected.mismatch(desc) if self.expected is not None else None

    def on_weights(self, weights: bytes, claimed: str | None) -> None:
        self.weights, self.weights_claimed = weights, claimed
        self.refused = None

    def refuse_weights(self, reason: str) -> None:
        self.weights = self.weights_claimed = None
        self.refused = reason

    def on_action(self, digest: str | None, instance: str | None, now: float) -> bool:
        """A well-formed action arrived. True if it comes from the described process with the
        described weights (only such an action vouches for the node being alive)."""
        d = self.description
        if instance is not None and (d is None or instance != d.instance) \
                and instance not in self.retired:
            self.strangers.add(instance)
            if d is not None:
                self.reset(f"actions from another process (instance {instance}) than the "
                           f"described {d.instance}")
            return False
        if d is None or instance != d.instance or digest != d.digest:
            return False
        self.active_until = now + self.lease_s
        return True

    def on_liveliness(self, alive_count: int, not_alive_count: int, alive_change: int) -> None:
        """A QoS liveliness-changed event of the action subscription."""
        writers = alive_count + not_alive_count
        first = self.alive_count is None
        grew = alive_change > 0 or (self.writers is not None and writers > self.writers)
        self.alive_count, self.writers = alive_count, writers
        if not first and grew and self.description is not None:
            self.reset("a publisher of its actions became alive (a new or restarted process?)")

    def on_publishers(self, gids: Iterable[bytes]) -> None:
        """The action topic's publishers in the graph now (their GIDs)."""
        current = set(gids)
        self.publishers = len(current)
        if self.gids is None:
            self.gids = current
            return
        new = current - self.gids
        self.gids |= current
        if new and self.description is not None:
            self.reset("a new publisher of its actions appeared in the graph")

    def mirror_due(self) -> bool:
        """Whether weights wait to be mirrored for the confirmed description."""
        d = self.description
        return (d is not None and self.weights is not None and self.refused is None
                and self.disallowed is None and self.mirror_digest != d.digest
                and (self.weights_claimed is None or self.weights_claimed == d.digest))

    def build_mirror(self, decode: Decoder) -> tuple[bool, str]:
        """Mirror the weights for the confirmed description (``mirror_due`` first). (True,
        digest) once mirrored, (False, reason) when refused."""
        d = self.description
        assert d is not None and self.weights is not None
        try:
            digest, policy = decode(self.weights, d.metadata, f"policy {self.name}")
            if digest != d.digest:
                raise ValueError(f"policy {self.name}: metadata digest {digest[:12]}... differs "
                                 f"from the description's {d.digest[:12]}...")
        except ValueError as exc:
            self.refused = str(exc)
            return False, self.refused
        self.mirror, self.mirror_digest = policy, digest
        return True, digest


class PolicyRegistry:
    """Every discovered policy's record, and the usable ones in planning order (optimal,
    contingency, other; ties by name)."""

    def __init__(self, lease_s: float, decode: Decoder, allowed: PolicyList | None = None
                 ) -> None:
        self.lease_s = lease_s
        self.decode = decode
        self.allowed = allowed if allowed is not None else PolicyList.anything()
        self.records: dict[str, PolicyRecord] = {}
        self.ignored: set[str] = set()           # unlisted policies in the graph, reported

    def __contains__(self, name: str) -> bool:
        return name in self.records

    def admits(self, name: str) -> bool:
        return self.allowed.admits(name)

    def add(self, name: str) -> PolicyRecord:
        if not self.admits(name):
            raise KeyError(f"policy {name} is not listed")
        rec = self.records[name] = PolicyRecord(name, self.lease_s, self.allowed.spec(name))
        return rec

    def note_unlisted(self, described: Iterable[str]) -> list[str]:
        """Given every policy name described in the graph now, the unlisted ones not reported
        before (in name order). One that leaves the graph is reported again if it returns."""
        unlisted = {n for n in described if not self.admits(n)}
        new = sorted(unlisted - self.ignored)
        self.ignored = unlisted
        return new

    def remove(self, name: str) -> None:
        del self.records[name]

    def usable(self, now: float) -> list[PolicyRecord]:
        return sorted((r for r in self.records.values() if r.usable(now)),
                      key=lambda r: (ROLE_ORDER.get(r.role, 9), r.name))

    def lost(self, now: float) -> list[PolicyRecord]:
        """Records alive when last asked and not now (each reported once)."""
        out = []
        for r in self.records.values():
            alive = r.alive(now)
            if r.was_alive and not alive:
                out.append(r)
            r.was_alive = alive
        return out

    def next_expiry(self, now: float) -> float:
        """When the earliest record alive only by its recent actions stops being alive."""
        return min((r.active_until for r in self.records.values()
                    if r.alive_only_by_actions(now)), default=math.inf)

    def listing(self, now: float) -> dict[str, Any]:
        """The planner's /planner/policies payload (without its wall time)."""
        policies = [{"name": r.name, "role": r.role, "weights_sha256": r.digest,
                     "instance": r.instance, "state": r.state(now), "alive": r.alive(now),
                     "reason": r.reason, "resets": r.resets,
                     "advertised_wall_s": (r.description.since_wall_s
                                           if r.description is not None else None)}
                    for r in sorted(self.records.values(), key=lambda r: r.name)]
        return {"usable": [r.name for r in self.usable(now)], "policies": policies}
