"""The sim's command and tick rules (``contingency_ros.ros.sim_timing``) driven by hand with a
fake clock, without ROS."""

from __future__ import annotations

import pytest

from contingency_ros.ros.sim_timing import TICK_SLEEP_S, CommandGate, RealtimeTicker
from contingency_ros.ros.topics import Label

TIMEOUT_S = 1.0


def kinds(gate: CommandGate, *commands: tuple[Label, int, int, float]) -> list[str | None]:
    out = []
    for label, action, stamp, now in commands:
        r = gate.on_command(label, action, stamp, now)
        out.append(r.kind if r is not None else None)
    return out


def test_only_the_awaited_decisions_command_is_taken() -> None:
    gate = CommandGate(lockstep=True)
    assert kinds(gate, (Label(0, 0), 1, 10, 0.0)) == ["unexpected_command"]   # none awaited
    gate.begin_episode()
    gate.await_command(Label(0, 3))
    assert kinds(gate,
                 (Label(0, 4), 1, 10, 0.0),        # a future label
                 (Label(0, 3), 2, 10, 0.0),        # the one
                 (Label(0, 3), 5, 11, 0.0),        # again
                 ) == ["unexpected_command", None, "duplicate_command"]
    assert gate.command == 2 and gate.last_command == 2
    gate.await_command(Label(0, 4))
    assert kinds(gate, (Label(0, 4), 1, 9, 0.0)) == ["bad_command"]   # stamped in the past
    assert gate.command is None


def test_lockstep_counts_late_commands_at_once_realtime_at_the_tick() -> None:
    lock, real = CommandGate(lockstep=True), CommandGate(lockstep=False)
    for gate in (lock, real):
        gate.begin_episode()
        gate.await_command(Label(0, 5))
        assert kinds(gate, (Label(0, 4), 1, 10, 0.0)) == ["late_command"]
    assert lock.late_commands == 1 and real.late_commands == 0
    lock.begin_episode()
    assert lock.late_commands == 0 and lock.last_command is None


def test_lockstep_deadline() -> None:
    gate = CommandGate(lockstep=True)
    gate.begin_episode()
    gate.await_command(Label(0, 0))
    gate.set_deadline(100.0, TIMEOUT_S)
    assert not gate.lockstep_timed_out(100.0 + TIMEOUT_S - 1e-9)
    assert gate.lockstep_timed_out(100.0 + TIMEOUT_S)
    gate.on_command(Label(0, 0), 3, 1, 100.5)
    assert not gate.lockstep_timed_out(1e9)          # it came: never a timeout


def test_realtime_previous_command_holds_within_the_timeout() -> None:
    gate = CommandGate(lockstep=False)
    gate.begin_episode()
    gate.await_command(Label(0, 0))
    assert gate.realtime_action(0.0, TIMEOUT_S) is None       # no command yet: fallback
    gate.await_command(Label(0, 1))
    gate.on_command(Label(0, 1), 4, 1, 10.0)
    assert gate.realtime_action(10.1, TIMEOUT_S) == 4 and gate.late_commands == 0
    gate.await_command(Label(0, 2))                            # its command is late
    assert gate.realtime_action(10.0 + TIMEOUT_S, TIMEOUT_S) == 4
    assert gate.late_commands == 1
    gate.await_command(Label(0, 3))
    assert gate.realtime_action(10.0 + TIMEOUT_S + 1e-6, TIMEOUT_S) is None   # too old
    assert gate.late_commands == 1


def test_ticker_wakes_early_sleeps_the_rest_and_skips_missed_ticks() -> None:
    t = RealtimeTicker(0.1)
    t.start(5.0)
    assert t.next_tick == pytest.approx(5.1)
    assert t.wake_at() == pytest.approx(5.1 - TICK_SLEEP_S)
    assert not t.due(5.09) and t.due(5.1 - TICK_SLEEP_S)
    assert t.sleep_s(5.099) == pytest.approx(0.001) and t.sleep_s(5.2) == 0.0
    t.tick(5.1005)
    assert t.next_tick == pytest.approx(5.2) and t.skipped_ticks == 0
    t.tick(5.46)                  # 0.26 s late: the ticks at 5.3 and 5.4 are skipped
    assert t.next_tick == pytest.approx(5.5) and t.skipped_ticks == 2
    assert t.take_lateness() == pytest.approx([0.0005, 0.26])
    assert t.take_lateness() == []
