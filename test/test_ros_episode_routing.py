"""The recorder's episode routing (``contingency_ros.ros.episode_routing``) driven by hand with a
fake clock, without ROS or files: which file each message goes to, messages waiting for their
episode's start, and episodes that came only from the latched history."""

from __future__ import annotations

from dataclasses import dataclass, field

from contingency_ros.ros.episode_routing import EpisodeEntry, EpisodeRouter

HOLD_S = 10.0


@dataclass
class File(EpisodeEntry):
    written: list[str] = field(default_factory=list)


Router = EpisodeRouter[File, str]


def send(r: Router, episode: int | None, text: str, now: float, latched: bool = False) -> str:
    """Route one message; where it went ('e<k>', 'run', 'held' or 'outside')."""
    f = r.route(episode, latched, text, now)
    if f is None:
        return "held" if episode is not None and text in r.pending.get(episode, []) else \
            "outside"
    f.written.append(text)
    r.written(f, latched)
    return "run" if f.episode is None else f"e{f.episode}"


def start(r: Router, k: int, now: float) -> File:
    assert r.repeated_start(k) is None
    unfinished = r.to_close_before(k)
    if unfinished is not None:
        r.forget(unfinished)
    f = File(k, 7)
    for text in r.opened(f, now):          # the messages that waited for it (volatile here)
        f.written.append(text)
        r.written(f, latched=False)
    return f


def test_messages_go_to_their_episode_and_wait_for_its_start() -> None:
    r = Router(split=True, hold_s=HOLD_S)
    assert send(r, None, "unlabelled before any start", 0.0) == "outside"
    assert send(r, None, "latched before any start", 0.0, latched=True) == "outside"
    assert r.outside_episode == 1                       # latched ones are not counted
    assert send(r, 0, "e0 scene before its start", 0.5) == "held"
    assert r.next_pending_due() == 0.5 + HOLD_S
    f0 = start(r, 0, 1.0)
    assert f0.written == ["e0 scene before its start"] and r.current is f0
    assert r.pending == {} and r.next_pending_due() == float("inf")
    assert send(r, 0, "e0 d1", 1.1) == "e0" and send(r, None, "clock", 1.1) == "e0"
    assert send(r, 1, "e1 ahead", 1.2) == "held"        # a later episode: wait
    assert r.end(0, "success", 2.0) is f0 and f0.ended_at == 2.0
    assert r.closing_due(2.5, 1.0) == [] and r.closing_due(3.0, 1.0) == [f0]
    f1 = start(r, 1, 2.1)                               # f0 ended: stays open for its grace
    assert r.files == {0: f0, 1: f1} and f1.written == ["e1 ahead"]
    assert send(r, 0, "e0 straggler", 2.2) == "e0"      # still open: its own file
    r.forget(f0)
    assert send(r, 0, "e0 after close", 3.2) == "e1"    # closed: the current file
    assert f1.live == 2 and r.outside_episode == 1


def test_waiting_messages_give_up_after_the_hold() -> None:
    r = Router(split=True, hold_s=HOLD_S, pending_limit=3)
    assert send(r, 5, "a", 0.0) == "held"
    assert list(r.due_pending(HOLD_S - 0.1)) == []
    assert list(r.due_pending(HOLD_S)) == [(None, "a")] and r.outside_episode == 1
    f = start(r, 0, 11.0)
    for text in ("b", "c", "d"):
        send(r, 6, text, 12.0)
    assert list(r.due_pending(12.0)) == [(f, "b"), (f, "c"), (f, "d")]   # the limit
    send(r, 7, "e", 12.0)
    assert list(r.due_pending(12.0, everything=True)) == [(f, "e")]     # shutting down


def test_a_new_start_closes_an_unfinished_episode_and_repeats_are_kept() -> None:
    r = Router(split=True)
    f0 = start(r, 0, 0.0)
    assert r.repeated_start(0) is f0
    assert r.to_close_before(1) is f0                  # not ended: closed incomplete
    r.forget(f0)
    start(r, 1, 1.0)
    assert r.end(3, "success", 2.0) is None and r.outside_episode == 1   # never started
    f1 = r.files[1]
    assert r.end(1, "Weird Outcome!", 2.0) is f1 and f1.outcome == "ended"


def test_latched_history_is_told_apart_from_a_live_episode() -> None:
    r = Router(split=True)
    r.subscribed_to_events(100.0)
    f0 = start(r, 0, 100.5)                            # within the window: maybe history
    r.end(0, "success", 100.6)
    assert f0.maybe_history and r.from_history(f0, volatile_topics=True)
    assert not r.from_history(f0, volatile_topics=False)   # only events are recorded
    r.forget(f0, history=True)
    assert r.history_episodes == 1
    f1 = start(r, 1, 100.7)
    send(r, 1, "live scene", 100.8)
    r.end(1, "success", 101.0)
    assert not r.from_history(f1, volatile_topics=True)    # a live message came
    f2 = start(r, 2, 106.0)                                # after the window: live
    r.end(2, "timeout", 106.1)
    assert not f2.maybe_history and not r.from_history(f2, volatile_topics=True)


def test_unsplit_run_has_one_file_for_everything() -> None:
    r = Router(split=False)
    run = File(None, None)
    assert r.opened(run, 0.0, from_event=False) == []
    assert send(r, 3, "labelled", 0.1) == "run" and send(r, None, "clock", 0.1) == "run"
    assert not r.ahead(99)
