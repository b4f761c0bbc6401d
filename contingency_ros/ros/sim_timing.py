"""The sim's timing rules: which /planner/command it takes for the decision awaiting one, when a
lockstep decision times out, and the realtime tick (late commands, skipped ticks). Plain classes
(no rclpy) that take the wall time as an argument: ``sim_session.SimSession`` feeds them what
arrives and steps the world as they say; a unit test drives them with a fake clock.

- **Commands** (``CommandGate``): a command counts only for the decision awaiting one (its
  label); one of an earlier decision is *late* (in lockstep it is counted at once; in realtime
  the tick that went without it counts), one of any other label *unexpected*, a second one for
  the same decision a *duplicate*, one stamped before the previous command *bad*.
- **Lockstep**: the decision steps as soon as its command arrives; with none within
  ``command_timeout_s`` (wall) of its publication, the sim's fallback applies.
- **Realtime** (``RealtimeTicker``): one step every ``period_s``; the loop wakes ``TICK_SLEEP_S``
  early and sleeps the rest (more precise than the executor's timed wait). At a tick the
  decision's command applies if it arrived, else the previous command holds (a late command) if
  it came within ``command_timeout_s``, else the fallback. Ticks missed under load are skipped
  (counted), never caught up.
"""

from __future__ import annotations

from dataclasses import dataclass

from .topics import Label

TICK_SLEEP_S = 0.002                # realtime: how early the loop wakes before a tick


@dataclass(frozen=True)
class CommandRefusal:
    """A command not taken: ``kind`` for /diagnostics, ``text`` saying why."""

    kind: str
    text: str


class CommandGate:
    """The decision awaiting its command, and the commands that arrive for it."""

    def __init__(self, lockstep: bool) -> None:
        self.lockstep = lockstep
        self.label: Label | None = None          # the decision awaiting its command
        self.command: int | None = None          # action index for ``label``, once arrived
        self.last_command: int | None = None     # realtime: what holds when one is late
        self.last_command_wall = -1e18
        self.last_command_stamp_ns = -1
        self.deadline = 0.0                      # lockstep: wall deadline of the command
        self.late_commands = 0                   # this episode's

    def begin_episode(self) -> None:
        self.command = None
        self.last_command = None
        self.late_commands = 0

    def await_command(self, label: Label) -> None:
        """Decision ``label`` is published: from now on its command is awaited."""
        self.label = label
        self.command = None

    def set_deadline(self, now: float, timeout_s: float) -> None:
        self.deadline = now + timeout_s

    def end_episode(self) -> None:
        self.label = None

    def on_command(self, label: Label, action: int, stamp_ns: int,
                   now: float) -> CommandRefusal | None:
        """A well-formed command arrived: why it is not taken (None: it is the decision's)."""
        if stamp_ns < self.last_command_stamp_ns:
            return CommandRefusal("bad_command", f"command {label}: stamp {stamp_ns} ns is "
                                  f"older than the previous command's "
                                  f"{self.last_command_stamp_ns} ns")
        if self.label is None or label != self.label:
            if self.label is not None and label < self.label:
                # Realtime counts a late command at its tick (the previous one held).
                if self.lockstep:
                    self.late_commands += 1
                return CommandRefusal("late_command", f"command {label} arrived after "
                                      f"decision {label} was taken; now at {self.label}")
            return CommandRefusal("unexpected_command", f"command {label} does not match the "
                                  f"decision awaiting one ({self.label})")
        if self.command is not None:
            return CommandRefusal("duplicate_command", f"second command for {label} ignored")
        self.last_command_stamp_ns = stamp_ns
        self.command = action
        self.last_command = action
        self.last_command_wall = now
        return None

    def lockstep_timed_out(self, now: float) -> bool:
        """Lockstep: no command yet and its deadline has passed (the fallback applies)."""
        return self.command is None and now >= self.deadline

    def realtime_action(self, now: float, timeout_s: float) -> int | None:
        """Realtime, at a tick: the decision's command, else the previous one if it came within
        ``timeout_s`` (a late command, counted), else None (the fallback applies)."""
        if self.command is not None:
            return self.command
        if self.last_command is not None and now - self.last_command_wall <= timeout_s:
            self.late_commands += 1
            return self.last_command
        return None


class RealtimeTicker:
    """Realtime steps every ``period_s`` of wall time: when the next is due, how late each came,
    and the ticks skipped when the loop fell behind."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.next_tick = 0.0                     # wall time of the next step
        self.skipped_ticks = 0
        self.lateness_s: list[float] = []        # per tick, since the last ``take_lateness``

    def start(self, now: float) -> None:
        self.next_tick = now + self.period_s

    def wake_at(self) -> float:
        """When the loop should wake: a little before the tick (then ``sleep_s``)."""
        return self.next_tick - TICK_SLEEP_S

    def due(self, now: float) -> bool:
        return now >= self.next_tick - TICK_SLEEP_S

    def sleep_s(self, now: float) -> float:
        """The last stretch to the tick, to sleep in a plain sleep (0: it is time)."""
        return max(0.0, self.next_tick - now)

    def tick(self, now: float) -> None:
        """A step is taken at ``now``: record its lateness, schedule the next one, skipping
        the ticks already missed rather than catching up."""
        self.lateness_s.append(now - self.next_tick)
        self.next_tick += self.period_s
        if now >= self.next_tick:
            missed = int((now - self.next_tick) / self.period_s) + 1
            self.skipped_ticks += missed
            self.next_tick += missed * self.period_s

    def take_lateness(self) -> list[float]:
        """The ticks' lateness since the last call (for the periodic summary)."""
        out, self.lateness_s = self.lateness_s, []
        return out
