"""Damaged and truncated bags under ``contingency-bag echo``/``summary`` and the reader: bytes
flipped inside a compressed chunk (a CRC mismatch, or zstd refusing the frame), a file cut
inside its only chunk, a big chunk cut part way. Never a traceback: a one-line error naming the
file and the chunk's byte offset, exit status 1; with ``--allow-truncated``, what is readable
and a warning saying what was skipped."""

from __future__ import annotations

import contextlib
import io
import re
import struct
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from rclpy.serialization import serialize_message
from std_msgs.msg import String
from test_bag_cli import PER_CHUNK, assert_one_line_error, episode_messages, run_cli, write_bag

from contingency_ros.bag.errors import DamagedBagError
from contingency_ros.bag.reader import (
    DamagedChunk,
    ReadReport,
    check_chunks,
    chunk_loss,
    inspect,
    iter_messages,
)
from contingency_ros.bag.recover import recover
from contingency_ros.bag.writer import BagWriter
from contingency_ros.cli import bag as cli

Messages = list[tuple[str, str, bytes]]


def chunk_offsets(path: Path) -> list[tuple[int, int]]:
    """(start, length) of every chunk record, in file order."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)


def zstd_frame_start(data: bytes, chunk_start: int) -> int:
    """Where the compressed records of the chunk record at ``chunk_start`` begin."""
    pos = chunk_start + 9 + 8 + 8 + 8 + 4         # record header, times, size, CRC
    (n,) = struct.unpack_from("<I", data, pos)
    assert data[pos + 4:pos + 4 + n] == b"zstd"
    return pos + 4 + n + 8


@pytest.fixture
def chunked(tmp_path: Path) -> tuple[Path, Messages, list[tuple[int, int]]]:
    msgs = episode_messages(steps=12)
    path = tmp_path / "chunked.mcap"
    write_bag(path, msgs, flush_every=PER_CHUNK)
    chunks = chunk_offsets(path)
    assert len(chunks) >= 5 and len(chunks) == -(-len(msgs) // PER_CHUNK)
    return path, msgs, chunks


def damage(src: Path, out: Path, chunk: tuple[int, int], how: str) -> Path:
    """``src`` with the compressed bytes of ``chunk`` changed: 'crc' flips 8 bytes in the
    middle of the frame (it still decompresses, to the wrong bytes), 'zstd' flips the frame's
    header (zstd refuses it)."""
    data = bytearray(src.read_bytes())
    start = zstd_frame_start(bytes(data), chunk[0])
    at = start + 4 if how == "zstd" else (start + chunk[0] + chunk[1]) // 2
    for i in range(at, at + 8):
        data[i] ^= 0xFF
    out.write_bytes(bytes(data))
    return out


def in_chunk(msgs: Messages, k: int, topic: str) -> list[bytes]:
    return [d for t, _, d in msgs[PER_CHUNK * k:PER_CHUNK * (k + 1)] if t == topic]


def of_topic(msgs: Messages, topic: str) -> list[bytes]:
    return [d for t, _, d in msgs if t == topic]


@pytest.mark.parametrize("how", ["crc", "zstd"])
def test_damaged_chunk_is_one_line_naming_file_and_offset(
        chunked: tuple[Path, Messages, list[tuple[int, int]]], tmp_path: Path, how: str) -> None:
    path, msgs, chunks = chunked
    bad = damage(path, tmp_path / f"bad_{how}.mcap", chunks[2], how)
    for args in (("echo", bad, "-t", "/planner/decision"), ("echo", bad, "-t", "/sim/scene"),
                 ("summary", bad), ("plot", bad, "-o", tmp_path / "x.png")):
        proc = run_cli(*args)
        assert_one_line_error(proc, str(bad), f"damaged chunk at byte {chunks[2][0]}",
                              "--allow-truncated")
        assert ("ZstdError" if how == "zstd" else "CRCValidationError") in proc.stderr
    # echo printed the messages before the damaged chunk, then stopped.
    proc = run_cli("echo", bad, "-t", "/sim/scene")
    assert proc.stdout.count("\n---\n") == sum(len(in_chunk(msgs, k, "/sim/scene"))
                                               for k in range(2))


@pytest.mark.parametrize("how", ["crc", "zstd"])
def test_allow_truncated_skips_a_damaged_chunk_and_says_so(
        chunked: tuple[Path, Messages, list[tuple[int, int]]], tmp_path: Path, how: str) -> None:
    path, msgs, chunks = chunked
    bad = damage(path, tmp_path / "bad.mcap", chunks[2], how)
    topic = "/sim/scene"
    lost = len(in_chunk(msgs, 2, topic))
    assert lost > 0
    proc = run_cli("echo", bad, "-t", topic, "--allow-truncated")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("\n---\n") == len(of_topic(msgs, topic)) - lost
    [warning] = proc.stderr.strip().splitlines()
    # The chunk is lost whole: all its messages, of which `lost` are of the topic asked for.
    assert warning.startswith(f"contingency-bag: warning: {bad}: skipped 1 damaged chunk(s) "
                              f"({chunks[2][1]} bytes), {PER_CHUNK} message(s) in it not read "
                              f"({lost} of them on {topic})")
    assert f"at byte {chunks[2][0]}" in warning and "Traceback" not in proc.stderr

    proc = run_cli("summary", bad, "--allow-truncated", "--brief")
    assert proc.returncode == 0, proc.stderr
    assert "episode 0" in proc.stdout.lower() or "e0" in proc.stdout
    assert "skipped 1 damaged chunk(s)" in proc.stderr and "Traceback" not in proc.stderr


def test_reader_raises_after_the_readable_part_or_skips(
        chunked: tuple[Path, Messages, list[tuple[int, int]]], tmp_path: Path) -> None:
    path, msgs, chunks = chunked
    bad = damage(path, tmp_path / "bad.mcap", chunks[3], "crc")
    got: list[bytes] = []
    with pytest.raises(DamagedBagError) as err:
        for m in iter_messages(bad):
            got.append(m.data)
    assert err.value.offset == chunks[3][0] and str(bad) in str(err.value)
    assert got == [d for _, _, d in msgs[:3 * PER_CHUNK]]

    report = ReadReport(bad)
    got = [m.data for m in iter_messages(bad, allow_truncated=True, report=report)]
    assert got == [d for _, _, d in msgs[:3 * PER_CHUNK] + msgs[4 * PER_CHUNK:]]
    assert report.messages == len(got) and report.problem is None
    [d] = report.damaged
    assert isinstance(d, DamagedChunk)
    assert (d.offset, d.length, d.messages) == (chunks[3][0], chunks[3][1], PER_CHUNK)
    assert d.reason.startswith("CRCValidationError")
    # A topic filter counts only that topic's lost messages, and skips undamaged chunks it
    # does not need.
    report = ReadReport(bad)
    scenes = [m.data for m in iter_messages(bad, ["/sim/scene"], allow_truncated=True,
                                            report=report)]
    assert scenes == [x for k in range(len(chunks)) if k != 3
                      for x in in_chunk(msgs, k, "/sim/scene")]
    assert report.damaged[0].messages == PER_CHUNK
    assert report.lost() == (PER_CHUNK, len(in_chunk(msgs, 3, "/sim/scene")))


@pytest.mark.slow
def test_every_flipped_byte_gives_output_or_one_line(
        chunked: tuple[Path, Messages, list[tuple[int, int]]], tmp_path: Path) -> None:
    """A byte flipped anywhere (every 151st): info, echo and summary return 0 or 1, and never
    raise (in-process, so that a traceback would fail here)."""
    path, _, _ = chunked
    src = path.read_bytes()
    bad = tmp_path / "flip.mcap"
    codes: set[int] = set()
    for pos in range(9, len(src), 151):
        data = bytearray(src)
        data[pos] ^= 0xFF
        bad.write_bytes(bytes(data))
        for args in (["info"], ["echo", "-t", "/planner/decision"], ["summary", "--brief"],
                     ["echo", "-t", "/sim/scene", "--allow-truncated"]):
            out, err = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                code = cli.main([*args, str(bad)])
            assert code in (0, 1), (pos, args, code)
            if code == 1:
                assert len(err.getvalue().strip().splitlines()) == 1, (pos, args, err.getvalue())
            codes.add(code)
    assert codes == {0, 1}


def test_truncated_single_chunk_file_says_unfinished(tmp_path: Path) -> None:
    """Cut inside its only chunk (schemas and channels are in it): echo says the file is
    unfinished, not that the topic is missing."""
    path = tmp_path / "one.mcap"
    write_bag(path, episode_messages())
    [(start, length)] = chunk_offsets(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:start + length // 2])
    assert not inspect(cut).complete
    proc = run_cli("echo", cut, "-t", "/planner/decision")
    assert_one_line_error(proc, str(cut), "did not finish", "inside a CHUNK record",
                          "--allow-truncated")
    assert "topics: none" not in proc.stderr
    proc = run_cli("echo", cut, "-t", "/planner/decision", "--allow-truncated")
    assert_one_line_error(proc, "did not finish", "no topic /planner/decision in what is "
                          "readable")
    assert_one_line_error(run_cli("summary", cut), "did not finish")


def test_big_chunk_cut_part_way_gives_back_its_first_records(tmp_path: Path) -> None:
    """A chunk of ~1.2 MB of records cut at 70 %: the whole zstd blocks before the cut decode,
    and --allow-truncated prints those messages (a prefix of what was written)."""
    path = tmp_path / "big.mcap"
    texts = [f"{i:05d} " + "".join(chr(97 + (i * 7 + j * 13) % 26) for j in range(3000))
             for i in range(400)]
    with BagWriter(path, chunk_size=1 << 24) as w:
        w.add_topic("/text", "std_msgs/msg/String")
        for i, t in enumerate(texts):
            w.write("/text", serialize_message(String(data=t)), 10**18 + 1000 * i)
    [(start, length)] = chunk_offsets(path)
    cut = tmp_path / "big_cut.mcap"
    cut.write_bytes(path.read_bytes()[:start + int(length * 0.7)])
    report = ReadReport(cut)
    got = [m.data for m in iter_messages(cut, ["/text"], allow_truncated=True, report=report)]
    assert 100 < len(got) < len(texts)
    assert got == [bytes(serialize_message(String(data=t))) for t in texts[:len(got)]]
    assert report.partial_messages == len(got) == report.messages
    proc = run_cli("echo", cut, "-t", "/text", "--allow-truncated", "--max-items", "1")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("\n---\n") == len(got)
    assert f"read {len(got)} message(s) ({len(got)} of them from the start of the chunk it is " \
           "cut in" in proc.stderr
    proc = run_cli("echo", cut, "-t", "/text")
    assert_one_line_error(proc, "did not finish", "decodes what it can of the chunk")


# ------------------------------------------------------------------ info, recover, agreement
def messages_per_chunk(path: Path) -> list[list[bytes]]:
    """The message payloads of every chunk, in file order, read by the ``mcap`` library on its
    own (its stream reader, CRCs checked), before any damage."""
    out = []
    with open(path, "rb") as f:
        for rec in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
            if isinstance(rec, Chunk):
                out.append([r.data for r in breakup_chunk(rec, validate_crc=True)
                            if isinstance(r, Message)])
    return out


def mcap_payloads(path: Path) -> list[bytes]:
    """Every message of a finished file, in file order, by the ``mcap`` library's reader."""
    with open(path, "rb") as f:
        return [m.data for _, _, m in make_reader(f).iter_messages(log_time_order=False)]


@pytest.mark.parametrize("how", ["crc", "zstd"])
def test_info_on_a_damaged_chunk_is_one_line_and_exit_1(
        chunked: tuple[Path, Messages, list[tuple[int, int]]], tmp_path: Path, how: str) -> None:
    """The summary at the end of the file is whole, so only reading the chunks finds it."""
    path, msgs, chunks = chunked
    bad = damage(path, tmp_path / "bad.mcap", chunks[2], how)
    assert inspect(bad).complete            # the summary alone says nothing is wrong
    proc = run_cli("info", bad)
    assert_one_line_error(proc, str(bad), f"damaged chunk at byte {chunks[2][0]} "
                          f"({chunks[2][1]} bytes, {PER_CHUNK} messages)",
                          "ZstdError" if how == "zstd" else "CRCValidationError",
                          f"recover {bad} OUT.mcap` keeps the {len(chunks) - 1} intact "
                          f"chunk(s) ({len(msgs) - PER_CHUNK} messages)")
    assert proc.stdout == ""
    # In a folder the intact file still gets its block, and the exit status is 1.
    folder = tmp_path / "folder"
    folder.mkdir()
    (folder / "a_good.mcap").write_bytes(path.read_bytes())
    (folder / "b_bad.mcap").write_bytes(bad.read_bytes())
    proc = run_cli("info", folder)
    assert proc.returncode == 1 and proc.stdout.count("Files:") == 1
    assert f"Messages:          {len(msgs)}" in proc.stdout
    [line] = proc.stderr.strip().splitlines()
    assert "b_bad.mcap: damaged chunk at byte" in line
    assert run_cli("info", path).returncode == 0
    assert check_chunks(path).damaged == []


def test_info_names_every_damaged_chunk(
        chunked: tuple[Path, Messages, list[tuple[int, int]]], tmp_path: Path) -> None:
    path, _, chunks = chunked
    once = damage(path, tmp_path / "once.mcap", chunks[1], "crc")
    twice = damage(once, tmp_path / "twice.mcap", chunks[4], "zstd")
    proc = run_cli("info", twice)
    assert_one_line_error(proc, f"2 damaged chunks ({2 * PER_CHUNK} messages)",
                          f"at byte {chunks[1][0]} ({chunks[1][1]} bytes): CRCValidationError",
                          f"at byte {chunks[4][0]} ({chunks[4][1]} bytes): ZstdError",
                          f"keeps the {len(chunks) - 2} intact chunk(s)")


@pytest.mark.parametrize("how", ["crc", "zstd"])
def test_recover_keeps_every_intact_chunk(tmp_path: Path, how: str) -> None:
    """A 14-chunk bag with its middle chunk damaged: the output holds exactly the messages of
    the 13 intact chunks (the later ones too), as the ``mcap`` library reads it, and the report
    calls the finished source damaged, not unfinished."""
    msgs = episode_messages(steps=27)       # 137 messages: 13 chunks of 10 and one of 7
    src = tmp_path / "src.mcap"
    write_bag(src, msgs, flush_every=PER_CHUNK)
    per_chunk = messages_per_chunk(src)
    chunks = chunk_offsets(src)
    assert len(per_chunk) == len(chunks) == 14
    assert [len(c) for c in per_chunk] == [PER_CHUNK] * 13 + [7]
    assert [d for c in per_chunk for d in c] == [d for _, _, d in msgs]
    k = 6
    bad = damage(src, tmp_path / "bad.mcap", chunks[k], how)
    out = tmp_path / "fixed.mcap"
    proc = run_cli("recover", bad, out)
    assert proc.returncode == 0, proc.stderr
    intact = [d for i, c in enumerate(per_chunk) if i != k for d in c]
    assert mcap_payloads(out) == intact
    assert len(intact) == 127
    first = proc.stdout.splitlines()[0]
    assert first.startswith(f"{bad} was damaged: damaged chunk at byte {chunks[k][0]} "
                            f"({chunks[k][1]} bytes, {PER_CHUNK} messages)"), first
    assert "unfinished" not in first
    assert first.endswith(f"Wrote {out}: 127 messages on 6 topics from 13 intact chunk(s); "
                          f"dropped 1 damaged chunk(s) with {PER_CHUNK} messages"), first
    meta = inspect(out).metadata
    assert meta is not None and meta.custom_data["recovered_from"] == "bad.mcap"
    assert meta.custom_data["recovery_problem"].startswith("was damaged: damaged chunk at byte")
    assert run_cli("info", out).returncode == 0


def test_recover_keeps_the_chunks_after_one_that_held_the_channels(
        chunked: tuple[Path, Messages, list[tuple[int, int]]], tmp_path: Path) -> None:
    """The first chunk holds every schema and channel record; the summary repeats them, so the
    later chunks' messages are kept."""
    path, msgs, chunks = chunked
    per_chunk = messages_per_chunk(path)
    bad = damage(path, tmp_path / "bad.mcap", chunks[0], "crc")
    report = recover(bad, tmp_path / "fixed.mcap")
    assert mcap_payloads(tmp_path / "fixed.mcap") == [d for c in per_chunk[1:] for d in c]
    assert report.messages == len(msgs) - PER_CHUNK and report.chunks == len(chunks) - 1
    assert report.orphaned == 0 and report.dropped_messages == PER_CHUNK
    assert report.finished and not report.source_was_complete


def test_recover_of_an_unfinished_file_with_a_damaged_chunk_says_both(
        chunked: tuple[Path, Messages, list[tuple[int, int]]], tmp_path: Path) -> None:
    path, msgs, chunks = chunked
    per_chunk = messages_per_chunk(path)
    bad = damage(path, tmp_path / "bad.mcap", chunks[1], "crc").read_bytes()
    cut = tmp_path / "cut.mcap"
    start, length = chunks[4]
    cut.write_bytes(bad[:start + length // 2])          # inside the fifth chunk
    report = recover(cut, tmp_path / "fixed.mcap")
    assert mcap_payloads(tmp_path / "fixed.mcap") == [d for i in (0, 2, 3) for d in per_chunk[i]]
    assert not report.finished and report.chunks == 3
    state = report.state()
    assert state.startswith("was unfinished: the writer did not finish this file"), state
    assert f"; and damaged: damaged chunk at byte {chunks[1][0]}" in state
    # the damaged chunk's index records came before the cut: its count is known
    assert report.dropped_messages == PER_CHUNK
    assert len(msgs) > 4 * PER_CHUNK


def _lost_in_warning(stderr: str) -> int:
    [count] = re.findall(r"skipped 1 damaged chunk\(s\) \(\d+ bytes\), (\d+) message\(s\) "
                         r"in it not read", stderr)
    return int(count)


@pytest.mark.parametrize("finished", [True, False])
def test_echo_and_summary_agree_on_what_a_damaged_chunk_loses(
        chunked: tuple[Path, Messages, list[tuple[int, int]]], tmp_path: Path,
        finished: bool) -> None:
    """echo of one topic and summary (four topics) name the same count: every message of the
    chunk, by its index, whether read through the summary or (an unfinished file) a scan."""
    path, msgs, chunks = chunked
    per_chunk = messages_per_chunk(path)
    bad = damage(path, tmp_path / "bad.mcap", chunks[2], "crc")
    if not finished:        # without the summary: cut after the last chunk's index records
        data = bad.read_bytes()
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        last = max(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(data[:last.chunk_start_offset + last.chunk_length
                             + last.message_index_length])
        assert not inspect(cut).complete
        bad = cut
    held = len(per_chunk[2])
    assert held == PER_CHUNK
    echo = run_cli("echo", bad, "-t", "/sim/scene", "--allow-truncated", "--max-items", "1")
    summary_proc = run_cli("summary", bad, "--allow-truncated", "--brief")
    assert echo.returncode == 0 and summary_proc.returncode == 0, (echo.stderr,
                                                                   summary_proc.stderr)
    assert _lost_in_warning(echo.stderr) == _lost_in_warning(summary_proc.stderr) == held
    scenes = len(in_chunk(msgs, 2, "/sim/scene"))
    assert f"({scenes} of them on /sim/scene)" in echo.stderr
    # The library: one count for any topics asked for.
    for topics in (["/sim/scene"], ["/sim/episode", "/sim/scene", "/planner/decision"], None):
        report = ReadReport(bad)
        for _ in iter_messages(bad, topics, allow_truncated=True, report=report):
            pass
        [d] = report.damaged
        assert d.offset == chunks[2][0] and d.messages == held
        assert chunk_loss(report.damaged)[0] == report.lost()[0] == held


@pytest.mark.parametrize("length", ["beyond_the_file", "short", "long"])
def test_recover_skips_a_chunk_whose_length_is_garbled(tmp_path: Path, length: str) -> None:
    """The length field of the middle chunk's record header is garbled (past the end of the
    file, or a few hundred bytes off either way): the scan resumes at the next chunk that
    decodes with a valid CRC, and recover keeps every intact chunk's messages."""
    msgs = episode_messages(steps=27)
    src = tmp_path / "src.mcap"
    write_bag(src, msgs, flush_every=PER_CHUNK)
    per_chunk = messages_per_chunk(src)
    chunks = chunk_offsets(src)
    k = 6
    data = bytearray(src.read_bytes())
    start = chunks[k][0]
    (body,) = struct.unpack_from("<Q", data, start + 1)
    garbled = {"beyond_the_file": 1 << 40, "short": body - 300, "long": body + 200}[length]
    struct.pack_into("<Q", data, start + 1, garbled)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    out = tmp_path / "fixed.mcap"
    proc = run_cli("recover", bad, out)
    assert proc.returncode == 0, proc.stderr
    # Too long a length still decodes the chunk (its records carry their own lengths): then
    # only the bytes after it are garbled, and every chunk is kept.
    kept = [i for i in range(len(chunks)) if i != k or length == "long"]
    assert mcap_payloads(out) == [d for i in kept for d in per_chunk[i]]
    first = proc.stdout.splitlines()[0]
    assert length == "long" or f"damaged chunk at byte {start}" in first, first
    assert f"{len(mcap_payloads(out))} messages on 6 topics from {len(kept)} intact chunk(s)" \
        in first, first
    assert "dropped 1 damaged chunk(s)" in first, first
    assert run_cli("info", bad).returncode == 1
