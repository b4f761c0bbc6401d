"""``contingency-bag``: info, echo, summary, plot, recover; and bad files (empty, not MCAP,
truncated at any point, a damaged chunk) giving one line and a non-zero exit, never a traceback.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from geometry_msgs.msg import AccelStamped
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from contingency_msgs.msg import (
    EpisodeEvent,
    GroundTruth,
    PerceivedScene,
    PerceivedTarget,
    PlannerDecision,
    PolicyEstimate,
    TargetBelief,
    TargetTruth,
)
from contingency_ros.bag.episode import load_episodes
from contingency_ros.bag.reader import Scanner, inspect, iter_messages
from contingency_ros.bag.recover import recover
from contingency_ros.bag.writer import BagWriter
from contingency_ros.cli import bag as cli

REPO = Path(__file__).resolve().parents[1]
PER_CHUNK = 10


def run_cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "contingency_ros.cli.bag", *map(str, args)],
                          capture_output=True, text=True, cwd=REPO, timeout=120)


def assert_one_line_error(proc: subprocess.CompletedProcess[str], *words: str) -> None:
    assert proc.returncode == 1, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert lines[0].startswith("contingency-bag: ")
    for w in words:
        assert w in lines[0], lines[0]


MU = [1, 0, 1]                      # the true behaviours of targets 0, 1, 2


def episode_messages(k: int = 0, seed: int = 5, steps: int = 6, outcome: str = "collision",
                     ) -> list[tuple[str, str, bytes]]:
    """A small episode as the stack would publish it: (topic, type, CDR bytes). Target 2 is
    out of sensing range at d0 and d1 (not in the scene, not tracked by the planner); the
    file starts with the latched ground truth of the episode before, as a recorder that
    joined late can leave it."""
    out = [("/sim/ground_truth", "contingency_msgs/msg/GroundTruth",
            serialize_message(ground_truth(k - 1, 11, [0, 0, 0, 0], seed)))] if k else []
    start = EpisodeEvent(event="start", episode=k, seed=seed, mode="lockstep", sim_time_s=1.0)
    start.header.stamp, start.header.frame_id = _time(1.0), "map"
    out.append(("/sim/episode", "contingency_msgs/msg/EpisodeEvent", serialize_message(start)))
    for d in range(steps):
        t = 1.0 + 0.5 * d
        out.append(("/clock", "rosgraph_msgs/msg/Clock", serialize_message(
            Clock(clock=_time(t)))))
        ids = [0, 1] if d < 2 else [0, 1, 2]
        sc = PerceivedScene(episode=k, decision=d, ego_progress_m=2.0 * d,
                            ego_speed_mps=1.0 * d, ego_applied_accel_mps2=1.0 if d else 0.0)
        sc.header.stamp, sc.header.frame_id = _time(t), "map"
        sc.targets = [PerceivedTarget(id=i, distance_m=30.0 + 20 * i - 4 * d,
                                      speed_mps=[8.0, 8.0 - d, 9.0][i]) for i in ids]
        out.append(("/sim/scene", "contingency_msgs/msg/PerceivedScene", serialize_message(sc)))
        out.append(("/sim/ground_truth", "contingency_msgs/msg/GroundTruth",
                    serialize_message(ground_truth(k, d, MU, seed, ids))))
        belief = [0.5, 0.5 - 0.1 * d, 0.5][:len(ids)]
        dec = PlannerDecision(
            episode=k, decision=d, chosen="pi_star" if d < 4 else "pi1", source="policy_node",
            accel_mps2=1.0, compute_time_ms=2.0,
            targets=[TargetBelief(id=i, p_aggressive=p) for i, p in zip(ids, belief,
                                                                          strict=True)],
            policies=[PolicyEstimate(name="pi_star", collision_rate=0.1 * d),
                      PolicyEstimate(name="pi1", collision_rate=0.05)])
        dec.header.stamp, dec.header.frame_id = _time(t), f"e{k}/d{d}"
        out.append(("/planner/decision", "contingency_msgs/msg/PlannerDecision",
                    serialize_message(dec)))
        cmd = AccelStamped()
        cmd.header.stamp, cmd.header.frame_id = _time(t), f"e{k}/d{d}"
        cmd.accel.linear.x = 1.0
        out.append(("/planner/command", "geometry_msgs/msg/AccelStamped",
                    serialize_message(cmd)))
    end = EpisodeEvent(event="end", episode=k, seed=seed, mode="lockstep", outcome=outcome,
                       steps=steps, score=-5.5, sim_time_s=1.0 + 0.5 * steps)
    end.header.stamp, end.header.frame_id = _time(1.0 + 0.5 * steps), "map"
    out.append(("/sim/episode", "contingency_msgs/msg/EpisodeEvent", serialize_message(end)))
    return out


def ground_truth(k: int, d: int, mu: list[int], seed: int,
                 perceived: list[int] | None = None) -> GroundTruth:
    gt = GroundTruth(episode=k, decision=d, seed=seed, ego_progress_m=2.0 * d,
                     ego_speed_mps=1.0 * d)
    gt.header.stamp, gt.header.frame_id = _time(1.0 + 0.5 * d), "map"
    gt.targets = [TargetTruth(id=i, behaviour=b, desired_speed_mps=10.0 + i,
                              distance_m=30.0 + 20 * i - 4 * d, speed_mps=8.0,
                              perceived=perceived is not None and i in perceived)
                  for i, b in enumerate(mu)]
    return gt


def old_episode_messages(k: int = 0, seed: int = 5, steps: int = 4,
                         ) -> list[tuple[str, str, bytes]]:
    """An episode as bags before contingency_msgs hold it: JointState scenes labelled in
    frame_id, events and decisions as JSON in std_msgs/String, mu in the start event, a
    belief without target ids."""
    out = [("/sim/episode", "std_msgs/msg/String", serialize_message(String(data=json.dumps(
        {"event": "start", "episode": k, "seed": seed, "mu": [0, 1], "sim_time_s": 1.0}))))]
    for d in range(steps):
        js = JointState()
        js.header.stamp, js.header.frame_id = _time(1.0 + 0.5 * d), f"e{k}/d{d}"
        js.name = ["ego", "target_0", "target_1"]
        js.position, js.velocity = [2.0 * d, 30.0 - 4 * d, 50.0 - 4 * d], [1.0 * d, 8.0, 7.0]
        out.append(("/sim/scene", "sensor_msgs/msg/JointState", serialize_message(js)))
        out.append(("/planner/decision", "std_msgs/msg/String", serialize_message(String(
            data=json.dumps({"label": f"e{k}/d{d}", "seed": seed, "stamp_s": 1.0 + 0.5 * d,
                             "chosen": "pi_star", "source": "policy_node",
                             "belief": [0.5, 0.25],
                             "policies": [{"name": "pi_star", "collision_rate": 0.0}]})))))
    out.append(("/sim/episode", "std_msgs/msg/String", serialize_message(String(data=json.dumps(
        {"event": "end", "episode": k, "seed": seed, "outcome": "success", "steps": steps,
         "score": -1.0, "sim_time_s": 1.0 + 0.5 * steps})))))
    return out


def _time(t: float) -> object:
    from builtin_interfaces.msg import Time

    return Time(sec=int(t), nanosec=round((t % 1) * 1e9))


def write_bag(path: Path, messages: list[tuple[str, str, bytes]], flush_every: int = 0,
              ) -> None:
    """Write; with ``flush_every``, end a chunk after every so many messages."""
    with BagWriter(path) as w:
        for i, (topic, type_name, data) in enumerate(messages):
            if not w.has_topic(topic):
                w.add_topic(topic, type_name)
            w.write(topic, data, 10**18 + 1000 * i)
            if flush_every and (i + 1) % flush_every == 0:
                w.flush()


@pytest.fixture
def episode_bag(tmp_path: Path) -> Path:
    path = tmp_path / "ep.mcap"
    write_bag(path, episode_messages())
    return path


@pytest.fixture
def chunked(tmp_path: Path) -> tuple[Path, list[tuple[str, str, bytes]], list[int]]:
    """A bag of chunks of PER_CHUNK messages each, and where each Chunk record ends."""
    msgs = episode_messages(steps=12)
    path = tmp_path / "chunked.mcap"
    write_bag(path, msgs, flush_every=PER_CHUNK)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    ends = sorted(c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes)
    assert len(ends) >= 4
    return path, msgs, ends


# ----------------------------------------------------------------------------- good files
def test_info(episode_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["info", str(episode_bag)]) == 0
    out = capsys.readouterr().out
    assert "Messages:          32" in out
    assert "Storage id:        mcap" in out
    assert "Topic: /sim/scene" in out and "Type: contingency_msgs/msg/PerceivedScene" in out
    assert "Topic: /sim/ground_truth" in out and "Type: contingency_msgs/msg/GroundTruth" in out
    assert "Count: 6 |" in out
    assert "Duration:          0.000031000s" in out


def test_info_folder_totals(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_bag(tmp_path / "a.mcap", episode_messages(0))
    write_bag(tmp_path / "b.mcap", episode_messages(1))
    assert cli.main(["info", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.count("Files:") == 2 and "Total messages:    65" in out


def test_echo(episode_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["echo", str(episode_bag), "--topic", "/sim/scene"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n---\n") == 6
    assert "  frame_id: map\nepisode: 0\ndecision: 3\n" in out
    assert "targets:\n- id: 0\n  distance_m: 30.0\n  speed_mps: 8.0\n" in out
    assert cli.main(["echo", str(episode_bag), "-t", "/planner/command", "-n", "2"]) == 0
    out = capsys.readouterr().out
    assert out.count("---") == 2 and "    x: 1.0" in out


def test_summary(episode_bag: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out_json = tmp_path / "s.json"
    assert cli.main(["summary", str(episode_bag), "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert "episode 0  seed 5  collision after 6 decisions, score -5.50" in out
    assert "true mu  AcA" in out                        # from /sim/ground_truth
    assert "desired  10.0 11.0 12.0 m/s" in out
    assert "chosen   pi_star d0-d3 -> pi1 d4-d5  (1 switch;" in out
    assert out.count("pi_star   ") + out.count("pi1       ") >= 6
    assert ".50 .40  ? " in out            # the belief at d1: target 2 not tracked yet
    assert ".50 .30 .50" in out            # the belief at d2
    [ep] = json.loads(out_json.read_text())
    assert ep["mu"] == [1, 0, 1] and ep["outcome"] == "collision" and ep["steps"] == 6
    assert ep["target_ids"] == [0, 1, 2] and ep["desired_speed_mps"] == [10.0, 11.0, 12.0]
    assert ep["chosen"] == ["pi_star"] * 4 + ["pi1"] * 2
    assert ep["belief"][0] == [0.5, 0.5, None]
    assert ep["belief"][5] == pytest.approx([0.5, 0.0, 0.5])


def test_scenes_and_belief_by_target_id(tmp_path: Path) -> None:
    """Per-target values are indexed by track id, NaN where a target is not perceived or not
    tracked; the belief follows the decision's ``target_ids``, not its list position."""
    msgs = episode_messages()
    i = next(j for j, (t, _, _) in enumerate(msgs) if t == "/planner/decision")
    d0 = deserialize_message(msgs[i][2], PlannerDecision)
    d0.targets = [TargetBelief(id=2, p_aggressive=0.9), TargetBelief(id=0, p_aggressive=0.1)]
    msgs[i] = (msgs[i][0], msgs[i][1], serialize_message(d0))
    write_bag(tmp_path / "ids.mcap", msgs)
    [tr] = load_episodes([tmp_path / "ids.mcap"])
    assert tr.target_ids == (0, 1, 2)
    first, third = tr.scenes[0], tr.scenes[2]
    assert first.target_d_m[:2] == (30.0, 50.0) and math.isnan(first.target_d_m[2])
    assert math.isnan(first.target_v_mps[2]) and third.target_v_mps == (8.0, 6.0, 9.0)
    assert tr.decisions[0].belief[::2] == (0.1, 0.9) and math.isnan(tr.decisions[0].belief[1])
    assert tr.truth is not None and tr.truth.decision == 0 and tr.mu == [1, 0, 1]


def test_ground_truth_of_another_episode_is_not_this_ones(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Episode 1's file starts with episode 0's latched ground truth (other mu): the summary
    takes the truth whose ``episode`` is 1, and makes no episode 0 of the stray message; with
    episode 0's own file given too, episode 0's truth is its first one, not the stray last."""
    write_bag(tmp_path / "e1.mcap", episode_messages(1))
    [tr] = load_episodes([tmp_path / "e1.mcap"])
    assert tr.episode == 1 and tr.mu == [1, 0, 1] and tr.truth is not None
    assert tr.truth.decision == 0 and len(tr.truth.behaviour) == 3
    assert cli.main(["summary", str(tmp_path / "e1.mcap"), "--brief"]) == 0
    out = capsys.readouterr().out
    assert out.count("episode ") == 1 and "true mu  AcA" in out
    write_bag(tmp_path / "e0.mcap", episode_messages(0))
    eps = load_episodes([tmp_path / "e1.mcap", tmp_path / "e0.mcap"])
    assert [e.episode for e in eps] == [0, 1]
    assert [e.mu for e in eps] == [[1, 0, 1], [1, 0, 1]]
    assert eps[0].files == [tmp_path / "e0.mcap"]


def test_old_bags_still_summarise(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Bags from before contingency_msgs: JointState scenes, mu in the start event."""
    write_bag(tmp_path / "old.mcap", old_episode_messages())
    [tr] = load_episodes([tmp_path / "old.mcap"])
    assert tr.mu == [0, 1] and tr.truth is None and tr.target_ids == (0, 1)
    assert [s.ego_v_mps for s in tr.scenes] == [0.0, 1.0, 2.0, 3.0]
    assert tr.scenes[1].target_d_m == (26.0, 46.0)
    assert tr.decisions[3].belief == (0.5, 0.25)
    assert cli.main(["summary", str(tmp_path / "old.mcap")]) == 0
    out = capsys.readouterr().out
    assert "true mu  cA" in out and "success after 4 decisions" in out
    assert cli.main(["plot", str(tmp_path / "old.mcap"), "-o", str(tmp_path / "o.png")]) == 0


def test_plot(episode_bag: Path, tmp_path: Path) -> None:
    out = tmp_path / "ep.png"
    assert cli.main(["plot", str(episode_bag), "-o", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    import matplotlib.image

    img = matplotlib.image.imread(out)
    assert img.shape[0] > 800 and img.shape[1] > 800


# ------------------------------------------------------------------------------ bad files
def test_empty_file(tmp_path: Path) -> None:
    p = tmp_path / "empty.mcap"
    p.write_bytes(b"")
    for cmd in ("info", "summary"):
        assert_one_line_error(run_cli(cmd, p), "empty")
    assert_one_line_error(run_cli("echo", p, "-t", "/x"), "empty")
    assert_one_line_error(run_cli("recover", p, tmp_path / "o.mcap"), "empty")


def test_not_mcap(tmp_path: Path) -> None:
    p = tmp_path / "notes.mcap"
    p.write_text("# a text file, not a bag\n" * 10)
    assert_one_line_error(run_cli("info", p), "not an MCAP file")
    assert_one_line_error(run_cli("plot", p, "-o", tmp_path / "x.png"), "not an MCAP file")
    q = tmp_path / "magic.mcap"
    q.write_bytes(b"\x89MCA")
    assert_one_line_error(run_cli("info", q), "cut inside the MCAP magic")


def test_missing(tmp_path: Path) -> None:
    assert_one_line_error(run_cli("info", tmp_path / "nope.mcap"), "no such file")
    assert_one_line_error(run_cli("summary", tmp_path), "no .mcap files")


def test_truncated_everywhere(chunked: tuple[Path, list[tuple[str, str, bytes]], list[int]],
                              tmp_path: Path) -> None:
    """Cut at every 97th byte: `info` explains (exit 1, one line), the library never raises
    anything but its own errors, and a recovery gets exactly the messages of whole chunks."""
    path, msgs, ends = chunked
    data = path.read_bytes()
    for cut in range(9, len(data) - 1, 97):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        info = inspect(p)
        assert not info.complete and info.problem
        whole = sum(1 for e in ends if e <= cut)
        kept = min(PER_CHUNK * whole, len(msgs))      # the last chunk may hold fewer
        assert info.message_count == kept, (cut, info.problem)
        assert [m.data for m in iter_messages(p, allow_truncated=True)] == [
            d for _, _, d in msgs[:kept]]
    # A cut after the first whole chunk: some messages can be recovered.
    cut = next(c for c in range(9, len(data) - 1, 97) if c > ends[0])
    proc = run_cli("info", tmp_path / f"cut{cut}.mcap")
    assert_one_line_error(proc, "did not finish", "recover")


def test_truncated_mid_chunk_then_recover(
        chunked: tuple[Path, list[tuple[str, str, bytes]], list[int]], tmp_path: Path) -> None:
    path, msgs, ends = chunked
    broken = tmp_path / "broken.mcap"
    cut = (ends[2] + ends[3]) // 2           # inside the fourth chunk
    broken.write_bytes(path.read_bytes()[:cut])
    proc = run_cli("info", broken)
    assert_one_line_error(proc, "did not finish", "30 messages in 3 complete chunks")
    for args in (("summary", broken), ("echo", broken, "-t", "/sim/scene"),
                 ("plot", broken, "-o", tmp_path / "b.png"),
                 ("replay", broken, "--rate", "100")):
        assert_one_line_error(run_cli(*args), "did not finish")

    out = tmp_path / "fixed.mcap"
    proc = run_cli("recover", broken, out)
    assert proc.returncode == 0, proc.stderr
    assert "30 messages" in proc.stdout
    assert [m.data for m in iter_messages(out)] == [d for _, _, d in msgs[:30]]
    assert run_cli("info", out).returncode == 0
    with AnyReader([out]) as r:
        assert [raw for _, _, raw in r.messages()] == [d for _, _, d in msgs[:30]]
    assert len(list(read_ros2_messages(str(out)))) == 30
    meta = inspect(out).metadata
    assert meta is not None and meta.custom_data["recovered_from"] == "broken.mcap"
    assert_one_line_error(run_cli("recover", broken, out), "exists")
    assert run_cli("recover", broken, out, "--force").returncode == 0
    assert_one_line_error(run_cli("recover", broken, broken), "overwrite the broken file")


def test_cut_at_chunk_boundary(chunked: tuple[Path, list[tuple[str, str, bytes]], list[int]],
                               tmp_path: Path) -> None:
    path, _, ends = chunked
    broken = tmp_path / "b.mcap"
    broken.write_bytes(path.read_bytes()[:ends[1]])
    report = recover(broken, tmp_path)
    assert report.output == tmp_path / "b.recovered.mcap"
    assert report.messages == 20 and not report.source_was_complete
    assert report.lost_bytes == 0 and "ends after a complete record" in str(report.problem)


def test_damaged_chunk(chunked: tuple[Path, list[tuple[str, str, bytes]], list[int]],
                       tmp_path: Path) -> None:
    """Bytes garbled inside the third chunk: the plain scan stops there; recover skips that
    chunk and keeps the ones before and after it."""
    path, msgs, ends = chunked
    data = bytearray(path.read_bytes())
    middle = (ends[1] + ends[2]) // 2
    data[middle:middle + 16] = bytes(16)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    sc = Scanner(bad)
    got = [r for r in sc.records()]
    assert got and sc.problem is not None
    report = recover(bad, tmp_path / "ok.mcap")
    kept = msgs[:20] + msgs[30:]
    assert report.messages == len(kept) == len(msgs) - PER_CHUNK
    assert [m.data for m in iter_messages(tmp_path / "ok.mcap")] == [d for _, _, d in kept]
    assert report.state().startswith("was damaged: damaged chunk at byte")
    assert report.dropped_messages == PER_CHUNK and report.finished


def test_recover_complete_file_keeps_everything(episode_bag: Path, tmp_path: Path) -> None:
    report = recover(episode_bag, tmp_path / "copy.mcap")
    assert report.source_was_complete and report.messages == 32
    a = [(m.topic, m.log_time_ns, m.data) for m in iter_messages(episode_bag)]
    b = [(m.topic, m.log_time_ns, m.data) for m in iter_messages(tmp_path / "copy.mcap")]
    assert a == b
    src = {c.topic: c for c in inspect(episode_bag).channels.values()}
    for c in inspect(tmp_path / "copy.mcap").channels.values():
        assert c.metadata == src[c.topic].metadata and c.schema_text == src[c.topic].schema_text


def test_usage_errors_exit_2(episode_bag: Path) -> None:
    proc = run_cli("echo", episode_bag)
    assert proc.returncode == 2 and "--topic" in proc.stderr
    proc = run_cli("replay", episode_bag, "--rate", "0")
    assert proc.returncode == 2 and "rate" in proc.stderr
    assert_one_line_error(run_cli("echo", episode_bag, "-t", "/nope"), "no topic /nope")
    assert_one_line_error(run_cli("summary", episode_bag, "-e", "3"), "no episode 3")
