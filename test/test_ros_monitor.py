"""The stack monitor's episode records: when an ended episode is ready to be reported."""

from __future__ import annotations

from contingency_ros.ros.monitor import EpisodeRecord


def ended(steps: int, chosen: int, at_s: float) -> EpisodeRecord:
    rec = EpisodeRecord(0, end={"event": "end", "steps": steps}, end_received_s=at_s)
    rec.chosen = {k: "pi_star" for k in range(chosen)}
    return rec


def test_not_ready_before_the_end_event() -> None:
    assert not EpisodeRecord(0).ready(1e9, 2.0)


def test_complete_episode_is_ready_at_once() -> None:
    assert ended(3, 3, at_s=100.0).ready(100.0, 2.0)


def test_incomplete_episode_waits_for_late_decisions_from_its_own_end() -> None:
    """The grace period counts from the episode's end event, however long the episode took
    or the previous report was ago (a loaded machine delays the decision messages)."""
    rec = ended(7, 4, at_s=100.0)
    assert not rec.ready(101.9, 2.0)
    rec.chosen.update({4: "pi1", 5: "pi1", 6: "pi_star"})
    assert rec.ready(101.9, 2.0)
    assert rec.chosen_sequence == ["pi_star"] * 4 + ["pi1", "pi1", "pi_star"]


def test_lost_decisions_are_not_waited_for_forever() -> None:
    assert ended(7, 4, at_s=100.0).ready(102.0, 2.0)
