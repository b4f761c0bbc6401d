"""The planner's command arbitration: which scenes and observations it takes, whether the
observation on the wire is the one the scene implies, and which action becomes the command.
Plain classes (no rclpy) that take the time as an argument: ``planner_node`` feeds them what
arrives and publishes what they decide; a unit test drives them with a fake clock.

A decision is planned over the usable policies (``registry.PolicyRegistry``) and then waits, at
most ``action_deadline_s`` of wall time after its scene arrived, for the action the chosen
policy's node serves for the same label. Its command is then (``arbitrate``):

- ``fallback``: no usable policy, the safe fallback's action;
- ``policy_node``: the served action, when it arrived in time, comes from the process and the
  weights planned with (``registry.served_distrust``), answers the observation the scene
  implies, the estimate the policy acted on is the raw reading (no sensor noise) and it agrees
  with the mirror's;
- ``mirror``: otherwise the mirror's action, with the reason.

Only one decision waits at a time: a newer scene finishes the waiting one first.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from .registry import PolicyRecord, served_distrust
from .topics import Label

if TYPE_CHECKING:
    from ..controller import ControlStep

KEEP_LABELS = 8     # served actions / observations kept per policy, newest labels

# report(kind, text): a problem for /diagnostics (WARN)
Report = Callable[[str, str], None]


def bounded_put(d: OrderedDict[Any, Any], key: Any, value: Any, keep: int = KEEP_LABELS) -> None:
    """``d[key] = value``, dropping the oldest entries beyond ``keep``."""
    d[key] = value
    while len(d) > keep:
        d.popitem(last=False)


class SceneLike(Protocol):
    """What arbitration needs of a decoded scene (``convert.Scene``)."""

    @property
    def label(self) -> Label: ...

    @property
    def stamp_ns(self) -> int: ...


class ServedLike(Protocol):
    """What arbitration needs of a served action (``convert.ServedAction``)."""

    @property
    def label(self) -> Label: ...

    @property
    def action(self) -> int: ...

    @property
    def digest(self) -> str | None: ...

    @property
    def instance(self) -> str | None: ...


@dataclass(frozen=True)
class Refusal:
    """An input dropped: ``kind`` for /diagnostics, ``text`` saying why."""

    kind: str
    text: str


@dataclass(frozen=True)
class Planned:
    """A policy as a decision planned with it: its mirror's digest and its process then."""

    record: PolicyRecord
    name: str
    role: str
    digest: str
    instance: str | None

    @classmethod
    def of(cls, rec: PolicyRecord) -> Planned:
        return cls(rec, rec.name, rec.role, str(rec.mirror_digest), rec.instance)


@dataclass
class Pending:
    """A decision planned, waiting (at most until ``deadline``) for the chosen node's action."""

    scene: Any                          # convert.Scene (SceneLike)
    received: float                     # wall time the scene arrived
    deadline: float
    step: ControlStep
    used: list[Planned]                 # the policies planned over, in order
    chosen: Planned | None              # None: fallback
    planned: float = 0.0                # wall time act() returned
    deadline_s: float = 0.0             # the action deadline it was planned with


@dataclass(frozen=True)
class Verdict:
    """A finished decision: the command's source and, when not the served action, why."""

    pending: Pending
    served: Any                         # the ServedAction used or compared (None: none came)
    source: str                         # policy_node | mirror | fallback
    reason: str | None
    consistent: bool | None             # the observation on the wire was the scene's
    served_mismatch: bool = False       # the served action differs from the mirror's


class SceneOrder:
    """Which scenes the planner takes: labels strictly increasing, stamps never going back, no
    scene of an episode before the current one. A scene of a later episode begins it."""

    def __init__(self) -> None:
        self.episode: int | None = None          # of the latest scene
        self.last_label: Label | None = None
        self.last_stamp_ns = -1

    def check(self, label: Label, stamp_ns: int) -> Refusal | None:
        """Why the scene ``label`` stamped ``stamp_ns`` is dropped (None: it is taken)."""
        if self.last_label is not None and label <= self.last_label:
            kind = "duplicate_label" if label == self.last_label else "out_of_order_label"
            return Refusal(kind, f"scene {label} after {self.last_label}: dropped")
        if stamp_ns < self.last_stamp_ns:
            return Refusal("out_of_order_stamp", f"scene {label}: stamp {stamp_ns} ns is older "
                           f"than the previous scene's {self.last_stamp_ns} ns")
        if self.episode is not None and label.episode < self.episode:
            return Refusal("out_of_order_label", f"scene {label} belongs to an episode before "
                           f"the current one ({self.episode})")
        return None

    def begins_episode(self, label: Label) -> bool:
        return self.episode is None or label.episode > self.episode

    def begin_episode(self, episode: int) -> None:
        self.episode = episode
        self.last_label = Label(episode, -1)
        self.last_stamp_ns = -1

    def take(self, label: Label, stamp_ns: int) -> None:
        self.last_label, self.last_stamp_ns = label, stamp_ns


class ObservationCheck:
    """The observation on the wire (/sim/observation, what the policy nodes act on) against
    the one the planner computes from the scene, per label: a mismatch means the policy nodes
    saw something else, and their actions for that label are not trusted."""

    def __init__(self, report: Report) -> None:
        self.report = report
        self.wire: OrderedDict[Label, NDArray[np.float32]] = OrderedDict()
        self.expected: OrderedDict[Label, NDArray[np.float32]] = OrderedDict()
        self.checked: OrderedDict[Label, bool] = OrderedDict()

    def on_wire(self, label: Label, obs: NDArray[np.float32],
                last_scene: Label | None) -> Refusal | None:
        """An observation arrived; why it is dropped (None: kept and checked)."""
        if label in self.wire:
            return Refusal("duplicate_label", f"observation {label} received twice")
        if last_scene is not None and label < last_scene and label not in self.expected:
            return Refusal("out_of_order_label", f"observation {label} is older than the "
                           f"latest scene {last_scene}: dropped")
        bounded_put(self.wire, label, obs)
        self.check(label)
        return None

    def on_scene(self, label: Label, obs: NDArray[np.float32]) -> None:
        """The observation the scene of ``label`` implies."""
        bounded_put(self.expected, label, obs)
        self.check(label)

    def check(self, label: Label) -> bool | None:
        """Whether the two agree (None: one of them has not arrived); a mismatch is reported
        once."""
        known = self.checked.get(label)
        if known is not None:
            return known
        wire, ours = self.wire.get(label), self.expected.get(label)
        if wire is None or ours is None:
            return None
        # Both are float32 of the same float64 computation (the scene is exact): equal bits.
        same = bool(np.array_equal(wire, ours))
        bounded_put(self.checked, label, same)
        if not same:
            self.report("observation_mismatch", f"observation {label} differs from the one "
                        "its scene implies; served actions for it are not trusted")
        return same


def arbitrate(p: Pending, served: ServedLike | None, consistent: bool | None,
              expected_obs: NDArray[np.float32] | None) -> tuple[str, str | None, bool]:
    """(source, reason, served_mismatch) of the command for ``p``: see the module docstring.
    ``consistent``: the observation check of its label; ``expected_obs``: the observation the
    scene implies ([1, obs])."""
    action = p.step.action
    if p.chosen is None:
        return "fallback", None, False
    if served is None:
        return "mirror", f"no action from {p.chosen.name} within {p.deadline_s * 1e3:g} ms", False
    distrust = served_distrust(served.digest, served.instance, p.chosen.digest,
                               p.chosen.instance)
    if distrust is not None:
        return "mirror", f"{p.chosen.name} {distrust}", False
    if consistent is False:
        return "mirror", f"{p.chosen.name} acted on a wrong observation", False
    if expected_obs is None or not np.array_equal(p.step.observation[0], expected_obs[0]):
        return "mirror", ("the estimate differs from the raw reading (sensor noise): the policy "
                          "acts on the estimate"), False
    if served.action != action:
        return "mirror", (f"{p.chosen.name} served action {served.action}, its mirror chose "
                          f"{action}"), True
    return "policy_node", None, False


class CommandArbiter:
    """The decision waiting for its chosen node's action, and when it is finished: at once
    with no usable policy or an action already served for its label, when the action arrives,
    when its deadline passes, or when a newer scene supersedes it."""

    def __init__(self, observations: ObservationCheck) -> None:
        self.observations = observations
        self.pending: Pending | None = None

    def open(self, p: Pending) -> Verdict | None:
        """Start waiting for ``p`` (finish any waiting decision first: ``supersede``); its
        verdict at once when it has no chosen policy or its action was already served."""
        assert self.pending is None, "supersede() the waiting decision first"
        self.pending = p
        if p.chosen is None:
            return self.finish(None)
        early = p.chosen.record.actions.get(p.scene.label)
        return self.finish(early) if early is not None else None

    def supersede(self) -> Verdict | None:
        """A newer scene arrived: the waiting decision, if any, goes without a served action."""
        return self.finish(None) if self.pending is not None else None

    def on_served(self, rec: PolicyRecord, served: ServedLike) -> Verdict | None:
        """An action served by ``rec``'s node (already kept in ``rec.actions``)."""
        p = self.pending
        if (p is not None and p.chosen is not None and p.chosen.record is rec
                and p.scene.label == served.label):
            return self.finish(served)
        return None

    def expire(self, now: float) -> Verdict | None:
        """The waiting decision, once its deadline has passed."""
        if self.pending is not None and now >= self.pending.deadline:
            return self.finish(None)
        return None

    def deadline(self) -> float | None:
        return self.pending.deadline if self.pending is not None else None

    def finish(self, served: ServedLike | None) -> Verdict:
        p = self.pending
        assert p is not None
        self.pending = None
        label = p.scene.label
        consistent = self.observations.check(label)
        source, reason, mismatch = arbitrate(p, served, consistent,
                                             self.observations.expected.get(label))
        return Verdict(p, served, source, reason, self.observations.check(label), mismatch)
