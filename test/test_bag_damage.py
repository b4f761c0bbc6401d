"""Damaged and truncated bags under ``contingency-bag echo``/``summary`` and the reader: bytes
flipped inside a compressed chunk (a CRC mismatch, or zstd refusing the frame), a file cut
inside its only chunk, a big chunk cut part way. Never a traceback: a one-line error naming the
file and the chunk's byte offset, exit status 1; with ``--allow-truncated``, what is readable
and a warning saying what was skipped."""

from __future__ import annotations

import contextlib
import io
import struct
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rclpy.serialization import serialize_message
from std_msgs.msg import String
from test_bag_cli import PER_CHUNK, assert_one_line_error, episode_messages, run_cli, write_bag

from contingency_ros.bag.errors import DamagedBagError
from contingency_ros.bag.reader import DamagedChunk, ReadReport, inspect, iter_messages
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
    assert warning.startswith(f"contingency-bag: warning: {bad}: skipped 1 damaged chunk(s) "
                              f"({chunks[2][1]} bytes), {lost} message(s) in it not read")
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
    assert report.damaged[0].messages == len(in_chunk(msgs, 3, "/sim/scene"))


@pytest.mark.slow
def test_every_flipped_byte_gives_output_or_one_line(
        chunked: tuple[Path, Messages, list[tuple[int, int]]], tmp_path: Path) -> None:
    """A byte flipped anywhere (every 151st): echo and summary return 0 or 1, and never raise
    (in-process, so that a traceback would fail here)."""
    path, _, _ = chunked
    src = path.read_bytes()
    bad = tmp_path / "flip.mcap"
    codes: set[int] = set()
    for pos in range(9, len(src), 151):
        data = bytearray(src)
        data[pos] ^= 0xFF
        bad.write_bytes(bytes(data))
        for args in (["echo", "-t", "/planner/decision"], ["summary", "--brief"],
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
