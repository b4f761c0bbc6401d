"""The planner's finished decisions: the command and the /planner/decision message of each
``arbitration.Verdict``, the problems they raise, and the counts the status summary reports.
A plain class: ``planner_node`` publishes what it returns."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
from geometry_msgs.msg import AccelStamped
from numpy.typing import NDArray

from contingency_msgs.msg import PlannerDecision

from .arbitration import Verdict
from .convert import command_msg, decision_msg
from .diagnostics import OK, WARN
from .effects import Problem


class DecisionBook:
    """Every decision the planner finished: how many, and from which source their commands
    came (``policy_node``, ``mirror``, ``fallback``)."""

    def __init__(self, accelerations_mps2: NDArray[np.float64], planner_seed: int,
                 decision_dt_s: float) -> None:
        self.accelerations_mps2 = accelerations_mps2
        self.planner_seed = planner_seed
        self.decision_dt_s = decision_dt_s
        self.sources: Counter[str] = Counter()
        self.decisions = 0

    def accel_mps2(self, verdict: Verdict) -> float:
        return float(self.accelerations_mps2[verdict.pending.step.action])

    def served_problems(self, verdict: Verdict) -> list[Problem]:
        """Reported before the command: the chosen node served another action than its
        mirror chose."""
        if not verdict.served_mismatch:
            return []
        return [Problem("served_action_mismatch",
                        f"decision {verdict.pending.scene.label}: {verdict.reason}")]

    def command(self, verdict: Verdict) -> AccelStamped:
        """/planner/command: the acceleration of the planned action, stamped as its scene."""
        p = verdict.pending
        return command_msg(p.scene.label, p.scene.stamp_ns, self.accel_mps2(verdict))

    def payload(self, verdict: Verdict, now: float) -> dict[str, Any]:
        """The decision as ``convert.parse_decision`` reads it back; ``now``: the monotonic
        time its command went out (``latency_ms`` runs from the scene's arrival to it)."""
        p, served = verdict.pending, verdict.served
        label, action, d = p.scene.label, p.step.action, p.step.decision
        payload: dict[str, Any] = {
            "label": str(label), "episode": label.episode, "decision": label.decision,
            "planner_seed": self.planner_seed, "stamp_s": p.scene.stamp_ns / 1e9,
            "policies": [{"name": e.name, "role": e.role, "weights_sha256": e.digest,
                          "instance": e.instance,
                          "collision_rate": float(d.collision_rate[i]),
                          "clear_decisions": round(float(d.clear_decisions[i]), 3)}
                         for i, e in enumerate(p.used)],
            "chosen": p.chosen.name if p.chosen is not None else "fallback",
            "source": verdict.source, "action": action, "accel_mps2": self.accel_mps2(verdict),
            "served_action": served.action if served is not None else None,
            "belief": [round(float(x), 6) for x in d.belief.p_aggressive()],
            "target_ids": p.step.estimate.target_id.tolist(),
            "configurations": d.configurations, "enumerated": d.enumerated,
            "rollout_decisions": d.rollout_decisions,
            "compute_time_ms": round(d.compute_time_s * 1e3, 3),
            "act_ms": round((p.planned - p.received) * 1e3, 3),
            "latency_ms": round((now - p.received) * 1e3, 3),
            "observation_consistent": verdict.consistent,
            "model_error": d.model_error,
            "model_error_score": round(d.model_error_score, 6),
        }
        if p.chosen is None:
            payload["fallback_collision_rate"] = float(d.collision_rate[0])
        if verdict.reason is not None:
            payload["reason"] = verdict.reason
        return payload

    def record(self, verdict: Verdict, now: float) -> tuple[PlannerDecision, list[Problem]]:
        """Count the decision whose command went out at ``now``; its /planner/decision
        message, and the problem of a target leaving the model."""
        self.sources[verdict.source] += 1
        self.decisions += 1
        payload = self.payload(verdict, now)
        d = verdict.pending.step.decision
        problems = []
        if d.model_error:
            problems.append(Problem(
                "model_error", f"decision {verdict.pending.scene.label}: a target's readings "
                f"leave the model (score {d.model_error_score:.2f}); planned for "
                "conservatively"))
        msg = decision_msg(payload, verdict.pending.scene.stamp_ns, self.decision_dt_s)
        return msg, problems

    def summary(self, usable: Sequence[str], episode: int | None,
                ignored: Sequence[str]) -> tuple[int, str, dict[str, object]]:
        """(level, text, values) of the planner's status on /diagnostics: WARN while no
        policy is usable."""
        values: dict[str, object] = {
            "decisions": self.decisions,
            **{f"source.{k}": n for k, n in sorted(self.sources.items())},
            "episode": episode if episode is not None else "",
            "planner_seed": self.planner_seed,
            "ignored_policies": ",".join(sorted(ignored))}
        return (OK if usable else WARN,
                f"usable policies: {', '.join(usable) or 'none (fallback)'}", values)
