"""The sim's periodic status on /diagnostics (``sim_node: status``): its level, text and
values, from a ``SimSession`` and what the start still waits for. WARN while the running
episode has fallback decisions, else OK; in realtime the values also hold the ticks' lateness
since the previous summary (percentiles and up to 200 samples, in ms) and the skipped ticks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus

from .sim_session import SimSession

LATENESS_SAMPLES = 200      # most tick lateness samples in one summary


@dataclass(frozen=True)
class SimSummary:
    level: int
    text: str
    values: dict[str, object]


def sim_summary(session: SimSession, waiting_for: str) -> SimSummary:
    """The status now; takes the ticks' lateness recorded since the previous call."""
    lateness = np.array(session.ticker.take_lateness()) * 1e3
    label = session.label
    values: dict[str, object] = {
        "mode": session.params.mode, "episode": session.episode,
        "episodes_done": session.episodes_done, "decision": str(label) if label else "",
        "decisions": session.decisions_total, "late_commands": session.late_commands,
        "fallback_decisions": session.fallback_decisions, "sim_time_s": session.sim_ns / 1e9}
    if not session.lockstep:
        for q in (50, 99, 100):
            values[f"tick_lateness_p{q}_ms"] = (f"{np.percentile(lateness, q):.3f}"
                                                if lateness.size else "")
        values["ticks"] = int(lateness.size)
        # The samples themselves, so that a tool can take percentiles over a longer run.
        values["tick_lateness_ms"] = ",".join(f"{x:.3f}" for x in lateness[:LATENESS_SAMPLES])
        values["skipped_ticks"] = session.ticker.skipped_ticks
    level = DiagnosticStatus.WARN if session.fallback_decisions else DiagnosticStatus.OK
    waiting = f": waiting for {waiting_for}" if waiting_for else ""
    text = (f"waiting to start{waiting}" if not session.started else "done" if session.done
            else f"running episode {session.episode}")
    return SimSummary(level, text, values)
