"""Reading bags: what a file holds (``inspect``), its messages (``iter_messages``), and a record
by record scan that survives a file cut short by a killed writer (``Scanner``).

A finished file is read through its summary (statistics, chunk indexes), chunk by chunk. A file
without a footer or end magic is scanned from the start: every complete record is used, every
chunk whose bytes are all there and decompress is read, and the scan stops at the first record
that is cut or garbled; ``FileInfo.problem`` then says what is wrong, in one line.

A chunk whose bytes were changed (it does not decompress, fails its CRC, or its records do not
parse) raises ``DamagedBagError`` naming the file and the chunk's offset; when the caller allows
it (``allow_truncated``), it is skipped instead, and a ``ReadReport`` says what was left out.
"""

from __future__ import annotations

import heapq
import io
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import breakup_chunk

from .errors import BagError, DamagedBagError, NotMcapError, TruncatedBagError, UnknownTopicError
from .metadata import METADATA_KEY, METADATA_NAME, BagMetadata, parse_metadata_yaml
from .qos import QosProfile, parse_qos_yaml

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEADER = struct.Struct("<BQ")
_KNOWN_OPCODES = {int(op) for op in Opcode}


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    topic: str
    type: str                       # the schema name, pkg/msg/Type
    message_encoding: str
    schema_encoding: str
    schema_text: str
    metadata: dict[str, str]

    @property
    def type_hash(self) -> str:
        return self.metadata.get("topic_type_hash", "")

    @property
    def qos_text(self) -> str:
        return self.metadata.get("offered_qos_profiles", "")

    def qos_profiles(self) -> list[QosProfile]:
        try:
            return parse_qos_yaml(self.qos_text)
        except ValueError:
            return []


@dataclass
class FileInfo:
    """What one file holds. ``complete`` is False for a file its writer did not finish; the
    counts then cover the readable part, and ``problem`` says what is wrong."""

    path: Path
    size_bytes: int
    profile: str = ""
    library: str = ""
    complete: bool = True
    problem: str | None = None
    message_count: int = 0
    start_ns: int = 0
    end_ns: int = 0
    chunk_count: int = 0
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)           # channel id -> messages
    compression: set[str] = field(default_factory=set)
    metadata: BagMetadata | None = None                            # the rosbag2 record
    readable_bytes: int = 0          # where the last complete record ends
    cut_in_chunk: bool = False       # an unfinished file ends inside a chunk record
    summary_damaged: bool = False    # its summary fails its CRC: read from a scan instead

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    def topic_counts(self) -> list[tuple[str, str, int]]:
        """(topic, type, messages) per channel, in channel order."""
        return [(c.topic, c.type, self.counts.get(cid, 0)) for cid, c in self.channels.items()]


@dataclass(frozen=True)
class RawMessage:
    channel: ChannelInfo
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes

    @property
    def topic(self) -> str:
        return self.channel.topic


@dataclass(frozen=True)
class DamagedChunk:
    """A chunk that does not decode: where its record starts and how long it is (bytes), why,
    and how many of the messages asked for it held (from the file's message index; None when
    the file has no readable index)."""

    offset: int
    length: int
    reason: str
    messages: int | None = None


@dataclass
class ReadReport:
    """What ``iter_messages`` read of a file and what it had to leave out (filled while the
    messages are iterated): skipped damaged chunks, and why an unfinished file ends early."""

    path: Path
    messages: int = 0
    damaged: list[DamagedChunk] = field(default_factory=list)
    problem: str | None = None          # the unreadable rest of an unfinished file
    partial_messages: int = 0           # of ``messages``: decoded from the chunk it is cut in

    def warnings(self) -> list[str]:
        """One line per thing left out; none for a file read whole."""
        out = []
        if self.damaged:
            known = [d.messages for d in self.damaged if d.messages is not None]
            lost = (f"{sum(known)} message(s) in it not read" if len(known) == len(self.damaged)
                    else "the messages in it not read")
            where = "; ".join(f"at byte {d.offset}, {d.length} bytes: {d.reason}"
                              for d in self.damaged[:5])
            more = f"; and {len(self.damaged) - 5} more" if len(self.damaged) > 5 else ""
            out.append(f"{self.path}: skipped {len(self.damaged)} damaged chunk(s) "
                       f"({sum(d.length for d in self.damaged)} bytes), {lost} ({where}{more})")
        if self.problem:
            partial = (f" ({self.partial_messages} of them from the start of the chunk it is "
                       "cut in, not CRC-checked)" if self.partial_messages else "")
            out.append(f"{self.path}: read {self.messages} message(s){partial}; the rest is not "
                       f"readable: {self.problem}")
        return out


def _reason(exc: BaseException) -> str:
    """An exception as a short reason: its type and the first line of its text."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    text = text if len(text) <= 120 else text[:117] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _channel_info(ch: Channel, schemas: dict[int, Schema]) -> ChannelInfo:
    schema = schemas.get(ch.schema_id)
    return ChannelInfo(
        id=ch.id, topic=ch.topic, type=schema.name if schema else "",
        message_encoding=ch.message_encoding,
        schema_encoding=schema.encoding if schema else "",
        schema_text=schema.data.decode("utf-8", errors="replace") if schema else "",
        metadata=dict(ch.metadata))


def _rosbag2_metadata(records: Iterable[Metadata]) -> BagMetadata | None:
    for rec in records:
        if rec.name == METADATA_NAME and METADATA_KEY in rec.metadata:
            try:
                return parse_metadata_yaml(rec.metadata[METADATA_KEY])
            except ValueError:
                return None
    return None


def human_size(n: int) -> str:
    """Bytes as ``ros2 bag info`` shows them: B, KiB, MiB, GiB."""
    value = float(n)
    for unit in ("B", "KiB", "MiB"):
        if value < 1024:
            return f"{n} B" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    return f"{value:.1f} GiB"


def check_magic(path: Path) -> int:
    """The file's size, after checking it exists, is a file and starts with the MCAP magic;
    ``BagError``/``NotMcapError`` with a one-line reason otherwise."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise BagError(f"{path}: no such file") from None
    except OSError as exc:
        raise BagError(f"{path}: {exc.strerror}") from None
    if not path.is_file():
        raise BagError(f"{path}: not a file")
    if st.st_size == 0:
        raise NotMcapError(f"{path}: empty file (0 bytes), not an MCAP bag")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as exc:
        raise BagError(f"{path}: cannot read: {exc.strerror}") from None
    if head != MAGIC:
        if MAGIC.startswith(head):
            raise NotMcapError(f"{path}: {st.st_size} bytes, cut inside the MCAP magic")
        raise NotMcapError(f"{path}: not an MCAP file (starts with {head[:8]!r}, not the MCAP "
                           "magic)")
    return st.st_size


class Scanner:
    """Reads a file record by record from the start, chunks opened, and stops cleanly at the
    first cut or garbled record. After ``records()`` is exhausted, ``problem`` is None for a
    complete file and one line about the damage otherwise. With ``skip_damaged``, a whole
    chunk record that does not decode is skipped (listed in ``damaged``) and the scan goes on
    after it (its length is in its record header), and the whole records at the start of a
    chunk the file is cut inside are returned too (``partial_messages``: how many messages)."""

    def __init__(self, path: str | Path, skip_damaged: bool = False) -> None:
        self.path = Path(path)
        self.size = check_magic(self.path)
        self.skip_damaged = skip_damaged
        self.partial_messages = 0
        self.readable_bytes = len(MAGIC)     # end of the last complete record
        self.chunks = 0
        self.bad_chunks = 0
        self.damaged: list[DamagedChunk] = []
        self.footer_found = False
        self.problem: str | None = None
        self.cut_record: str | None = None

    def records(self) -> Iterator[McapRecord]:
        with open(self.path, "rb") as f:
            f.seek(len(MAGIC))
            pos = len(MAGIC)
            while True:
                head = f.read(RECORD_HEADER.size)
                if not head:
                    break
                if len(head) < RECORD_HEADER.size:
                    self.cut_record = "a record header"
                    break
                opcode, length = RECORD_HEADER.unpack(head)
                name = Opcode(opcode).name if opcode in _KNOWN_OPCODES else f"opcode {opcode}"
                if opcode not in _KNOWN_OPCODES and opcode < 0x80:
                    self.problem = (f"garbled record ({name}) at byte {pos}: not a record an "
                                    "MCAP writer writes")
                    break
                if length > self.size - pos - RECORD_HEADER.size:
                    self.cut_record = f"a {name} record ({length} bytes) at byte {pos}"
                    if opcode == Opcode.CHUNK and self.skip_damaged:
                        inner = partial_chunk_records(f.read())
                        self.partial_messages = sum(isinstance(r, Message) for r in inner)
                        yield from inner
                    break
                body = f.read(length)
                pos += RECORD_HEADER.size + length
                try:
                    yield from self._parse(opcode, body, pos - RECORD_HEADER.size - length)
                except _GarbledError as exc:
                    self.problem = str(exc)
                    break
                self.readable_bytes = pos
                if opcode == Opcode.FOOTER:
                    self.footer_found = True
                    break
        self._conclude()

    def _parse(self, opcode: int, body: bytes, offset: int) -> Iterator[McapRecord]:
        stream = ReadDataStream(io.BytesIO(body))
        try:
            if opcode == Opcode.CHUNK:
                try:
                    chunk = Chunk.read(stream)
                    inner = breakup_chunk(chunk, validate_crc=True)
                except Exception as exc:    # any failure to decode: the chunk is damaged
                    if self.skip_damaged:
                        self.bad_chunks += 1
                        self.damaged.append(DamagedChunk(offset, RECORD_HEADER.size + len(body),
                                                         _reason(exc)))
                        return
                    raise _GarbledError(f"chunk at byte {offset} does not decode "
                                        f"({_reason(exc)})") from None
                self.chunks += 1
                yield chunk
                yield from inner
                return
            reader = _RECORD_READERS.get(opcode)
            if reader is not None:
                yield reader(stream, len(body))
        except (McapError, struct.error, UnicodeDecodeError, ValueError) as exc:
            raise _GarbledError(f"record {Opcode(opcode).name} at byte {offset} does not parse "
                           f"({type(exc).__name__})") from None

    def _conclude(self) -> None:
        if self.problem is None and not self.footer_found:
            lost = self.size - self.readable_bytes
            where = (f"ends inside {self.cut_record}" if self.cut_record
                     else "ends after a complete record")
            self.problem = (f"the writer did not finish this file (no summary, no footer: it "
                            f"was killed, or is still writing): it {where}; {lost} of "
                            f"{self.size} bytes after the last complete record are lost")
        elif self.footer_found and self.readable_bytes + len(MAGIC) > self.size:
            self.problem = "the file ends without the closing MCAP magic"
        elif self.footer_found:
            with open(self.path, "rb") as f:
                f.seek(self.readable_bytes)
                if f.read(len(MAGIC)) != MAGIC:
                    self.problem = "the footer is not followed by the MCAP magic"


class _GarbledError(Exception):
    pass


_CHUNK_FIXED = struct.Struct("<QQQI")   # start time, end time, uncompressed size, CRC


def partial_chunk_records(body: bytes) -> list[McapRecord]:
    """The whole schema, channel and message records at the start of a chunk record cut short
    (``body``: its bytes after the record header, as far as the file goes). zstd and lz4
    frames decode block by block (128 KiB / 64 KiB of records), so what precedes the last
    whole block comes back; no CRC can be checked (it covers the whole chunk)."""
    try:
        pos = _CHUNK_FIXED.size
        (n,) = struct.unpack_from("<I", body, pos)
        compression = body[pos + 4:pos + 4 + n].decode("utf-8")
        data = body[pos + 4 + n + 8:]           # after the records' u64 length
        if compression == "zstd":
            import zstandard

            raw = zstandard.ZstdDecompressor().decompressobj().decompress(data)
        elif compression == "lz4":
            import lz4.frame

            raw = lz4.frame.LZ4FrameDecompressor().decompress(data)
        elif compression == "":
            raw = data
        else:
            return []
    except Exception:       # too short for the chunk's header, or garbled: nothing to get
        return []
    out: list[McapRecord] = []
    i = 0
    while i + RECORD_HEADER.size <= len(raw):
        opcode, length = RECORD_HEADER.unpack_from(raw, i)
        start = i + RECORD_HEADER.size
        if start + length > len(raw) or opcode not in _CHUNK_RECORD_READERS:
            break
        try:
            out.append(_CHUNK_RECORD_READERS[opcode](
                ReadDataStream(io.BytesIO(raw[start:start + length])), length))
        except Exception:
            break
        i = start + length
    return out


_RECORD_READERS: dict[int, Any] = {
    Opcode.HEADER: lambda s, n: Header.read(s),
    Opcode.SCHEMA: lambda s, n: Schema.read(s),
    Opcode.CHANNEL: lambda s, n: Channel.read(s),
    Opcode.MESSAGE: lambda s, n: Message.read(s, n),
    Opcode.METADATA: lambda s, n: Metadata.read(s),
    Opcode.STATISTICS: lambda s, n: Statistics.read(s),
    Opcode.DATA_END: lambda s, n: DataEnd.read(s),
    Opcode.FOOTER: lambda s, n: Footer.read(s),
}


_CHUNK_RECORD_READERS = {op: _RECORD_READERS[op]
                         for op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE)}


def scan_info(path: str | Path) -> FileInfo:
    """``FileInfo`` from a full scan (works on unfinished files)."""
    sc = Scanner(path)
    info = FileInfo(path=sc.path, size_bytes=sc.size)
    schemas: dict[int, Schema] = {}
    metas: list[Metadata] = []
    in_summary = False
    for rec in sc.records():
        if isinstance(rec, DataEnd):
            in_summary = True       # schemas and channels are repeated in the summary
        elif isinstance(rec, Header):
            info.profile, info.library = rec.profile, rec.library
        elif isinstance(rec, Schema) and not in_summary:
            schemas[rec.id] = rec
        elif isinstance(rec, Channel) and not in_summary:
            info.channels[rec.id] = _channel_info(rec, schemas)
        elif isinstance(rec, Chunk):
            info.compression.add(rec.compression or "none")
        elif isinstance(rec, Message):
            info.counts[rec.channel_id] = info.counts.get(rec.channel_id, 0) + 1
            if info.message_count == 0:
                info.start_ns = info.end_ns = rec.log_time
            info.start_ns = min(info.start_ns, rec.log_time)
            info.end_ns = max(info.end_ns, rec.log_time)
            info.message_count += 1
        elif isinstance(rec, Metadata):
            metas.append(rec)
    info.chunk_count = sc.chunks
    info.readable_bytes = sc.readable_bytes
    info.metadata = _rosbag2_metadata(metas)
    info.problem = sc.problem
    info.complete = sc.problem is None
    info.cut_in_chunk = (sc.cut_record or "").startswith(f"a {Opcode.CHUNK.name} ")
    return info


def inspect(path: str | Path) -> FileInfo:
    """What a file holds: from its summary when it has one, else from a scan. Raises
    ``BagError`` only when the file is missing, empty or not an MCAP file; an unfinished file
    gives ``complete=False`` and a ``problem``."""
    p = Path(path)
    size = check_magic(p)
    try:
        with open(p, "rb") as f:
            f.seek(-len(MAGIC), os.SEEK_END)
            if f.read(len(MAGIC)) != MAGIC:
                return scan_info(p)
            if not _summary_crc_ok(f, size):
                info = scan_info(p)
                info.summary_damaged = True
                return info
            f.seek(0)
            reader = SeekingReader(f)
            summary = reader.get_summary()
            header = reader.get_header()
            if summary is None or summary.statistics is None:
                return scan_info(p)
            metadata = _rosbag2_metadata(reader.iter_metadata())
    except Exception:       # a summary section that does not parse, whatever the library raises
        return scan_info(p)
    stats = summary.statistics
    info = FileInfo(path=p, size_bytes=size, profile=header.profile, library=header.library,
                    message_count=stats.message_count, start_ns=stats.message_start_time,
                    end_ns=stats.message_end_time, chunk_count=stats.chunk_count,
                    metadata=metadata, readable_bytes=size)
    info.channels = {cid: _channel_info(ch, summary.schemas)
                     for cid, ch in sorted(summary.channels.items())}
    info.counts = dict(stats.channel_message_counts)
    info.compression = {ci.compression or "none" for ci in summary.chunk_indexes}
    return info


_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, CRC


def _summary_crc_ok(f: Any, size: int) -> bool:
    """Whether the summary section matches the footer's CRC (which covers it and the footer
    up to the CRC); True when the file has no summary or no CRC, and when the footer does
    not parse (the summary reader says what is wrong then)."""
    if size < len(MAGIC) + _FOOTER.size + len(MAGIC):
        return True
    f.seek(size - len(MAGIC) - _FOOTER.size)
    opcode, _, summary_start, _, crc = _FOOTER.unpack(f.read(_FOOTER.size))
    if opcode != Opcode.FOOTER or crc == 0 or summary_start == 0:
        return True
    end = size - len(MAGIC) - 4
    if not len(MAGIC) <= summary_start <= end:
        return False
    f.seek(summary_start)
    return zlib.crc32(f.read(end - summary_start)) == crc


def require_complete(info: FileInfo) -> FileInfo:
    if not info.complete:
        if info.message_count == 0:
            raise TruncatedBagError(f"{info.path}: {info.problem}; no chunk before the damage "
                                    "or the cut is complete", cut_in_chunk=info.cut_in_chunk)
        raise TruncatedBagError(f"{info.path}: {info.problem}; {info.message_count} messages in "
                                f"{info.chunk_count} complete chunks are readable: "
                                f"`contingency-bag recover {info.path} OUT.mcap` rewrites them",
                                readable_messages=info.message_count)
    return info


def iter_messages(path: str | Path, topics: Iterable[str] | None = None, *,
                  log_time_order: bool = True, allow_truncated: bool = False,
                  report: ReadReport | None = None) -> Iterator[RawMessage]:
    """The messages of a file (optionally of some topics), in log-time order by default.

    An unfinished file raises ``TruncatedBagError`` unless ``allow_truncated``: then its
    readable messages are returned, in file order. A damaged chunk raises ``DamagedBagError``
    (naming the file and the chunk's offset) once the messages before it are returned, unless
    ``allow_truncated``: then it is skipped. ``report``, if given, is filled as the messages
    are iterated: how many, which chunks were skipped (and how many messages they held), and
    why an unfinished file ends early."""
    p = Path(path)
    rep = report if report is not None else ReadReport(p)
    info = inspect(p)
    if not info.complete and not allow_truncated:
        require_complete(info)
    wanted = set(topics) if topics is not None else None
    if wanted is not None:
        missing = wanted - {c.topic for c in info.channels.values()}
        if missing and info.complete:       # (an unfinished file's scan says it at the end)
            have = ", ".join(sorted({c.topic for c in info.channels.values()})) or "none"
            raise UnknownTopicError(f"{p}: no topic {', '.join(sorted(missing))} "
                                    f"(topics: {have})")
    if not info.complete:
        rep.problem = info.problem
        yield from _scan_messages(p, wanted, rep, skip_damaged=True)
        return
    if info.summary_damaged:        # the data section holds everything, in file order
        yield from _scan_messages(p, wanted, rep, skip_damaged=allow_truncated)
        return
    with open(p, "rb") as f:
        try:
            summary = SeekingReader(f).get_summary()
        except Exception:       # inspect read it; a file changed since then: scan it
            summary = None
        if summary is None or (not summary.chunk_indexes and info.message_count):
            yield from _scan_messages(p, wanted, rep, skip_damaged=allow_truncated)
            return
        wanted_ids = (None if wanted is None else
                      {cid for cid, c in info.channels.items() if c.topic in wanted})
        yield from _chunk_messages(p, f, summary.chunk_indexes, info.channels, wanted_ids,
                                   log_time_order, allow_truncated, rep)


def _chunk_messages(path: Path, f: Any, indexes: Iterable[ChunkIndex],
                    channels: dict[int, ChannelInfo], wanted_ids: set[int] | None,
                    log_time_order: bool, skip_damaged: bool, report: ReadReport,
                    ) -> Iterator[RawMessage]:
    """The messages of a finished file's chunks, read one chunk at a time through its chunk
    indexes. In log-time order, chunks are taken by their first log time and a message is
    returned once no chunk still to read can hold an earlier one (ties in file order)."""
    chunks = sorted(indexes, key=lambda c: ((c.message_start_time, c.chunk_start_offset)
                                            if log_time_order else (c.chunk_start_offset, 0)))
    if wanted_ids is not None and any(c.message_index_offsets for c in chunks):
        chunks = [c for c in chunks if wanted_ids & set(c.message_index_offsets)]
    pending: list[tuple[int, int, RawMessage]] = []        # (log time, order, message)
    order = 0
    for ci in chunks:
        while pending and pending[0][0] <= ci.message_start_time:
            report.messages += 1
            yield heapq.heappop(pending)[2]
        try:
            messages = _read_chunk(f, ci, channels)
        except _GarbledError as exc:
            damage = DamagedChunk(ci.chunk_start_offset, ci.chunk_length, str(exc),
                                  _indexed_count(f, ci, wanted_ids))
            if not skip_damaged:
                held = "" if damage.messages is None else f", {damage.messages} messages"
                raise DamagedBagError(f"{path}: damaged chunk at byte {damage.offset} "
                                      f"({damage.length} bytes{held}): {damage.reason}",
                                      damage.offset) from None
            report.damaged.append(damage)
            continue
        for m in messages:
            if wanted_ids is not None and m.channel_id not in wanted_ids:
                continue
            raw = RawMessage(channels[m.channel_id], m.log_time, m.publish_time, m.sequence,
                             m.data)
            if log_time_order:
                heapq.heappush(pending, (m.log_time, order, raw))
                order += 1
            else:
                report.messages += 1
                yield raw
    while pending:
        report.messages += 1
        yield heapq.heappop(pending)[2]


def _read_chunk(f: Any, ci: ChunkIndex, channels: dict[int, ChannelInfo]) -> list[Message]:
    """The messages of the chunk ``ci`` points at, decompressed and CRC-checked;
    ``_GarbledError`` (the reason) when any of that fails."""
    try:
        f.seek(ci.chunk_start_offset)
        head = f.read(RECORD_HEADER.size)
        opcode, length = RECORD_HEADER.unpack(head)
        if opcode != Opcode.CHUNK or RECORD_HEADER.size + length != ci.chunk_length:
            raise _GarbledError(f"no chunk record of {ci.chunk_length} bytes there (opcode "
                                f"{opcode}, {RECORD_HEADER.size + length} bytes)")
        body = f.read(length)
        if len(body) != length:
            raise _GarbledError(f"the file ends {length - len(body)} bytes into the chunk")
        records = breakup_chunk(Chunk.read(ReadDataStream(io.BytesIO(body))), validate_crc=True)
    except _GarbledError:
        raise
    except Exception as exc:        # whatever decompression or parsing raises: damaged
        raise _GarbledError(_reason(exc)) from None
    messages = [r for r in records if isinstance(r, Message)]
    unknown = sorted({m.channel_id for m in messages} - set(channels))
    if unknown:
        raise _GarbledError(f"messages of channel {unknown[0]}, which the file does not list")
    return messages


def _indexed_count(f: Any, ci: ChunkIndex, wanted_ids: set[int] | None) -> int | None:
    """How many messages (of ``wanted_ids``) the chunk held, by its message index records;
    None when they cannot be read."""
    try:
        n = 0
        for cid, offset in ci.message_index_offsets.items():
            if wanted_ids is not None and cid not in wanted_ids:
                continue
            f.seek(offset)
            opcode, length = RECORD_HEADER.unpack(f.read(RECORD_HEADER.size))
            if opcode != Opcode.MESSAGE_INDEX:
                return None
            n += len(MessageIndex.read(ReadDataStream(io.BytesIO(f.read(length)))).records)
        return n if ci.message_index_offsets else None
    except Exception:
        return None


def _scan_messages(path: Path, wanted: set[str] | None, report: ReadReport,
                   skip_damaged: bool) -> Iterator[RawMessage]:
    sc = Scanner(path, skip_damaged=skip_damaged)
    schemas: dict[int, Schema] = {}
    channels: dict[int, ChannelInfo] = {}
    for rec in sc.records():
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels.setdefault(rec.id, _channel_info(rec, schemas))
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None or (wanted is not None and ch.topic not in wanted):
                continue
            report.messages += 1
            if sc.cut_record is not None:       # from the chunk the file is cut in
                report.partial_messages += 1
            yield RawMessage(ch, rec.log_time, rec.publish_time, rec.sequence, rec.data)
    report.damaged.extend(sc.damaged)
    if wanted is not None and not wanted & {c.topic for c in channels.values()}:
        have = ", ".join(sorted({c.topic for c in channels.values()})) or "none"
        raise UnknownTopicError(f"{path}: no topic {', '.join(sorted(wanted))} in what is "
                                f"readable of this file (topics: {have}): {sc.problem}")
    if sc.problem is not None and report.problem is None:
        if not skip_damaged:
            raise DamagedBagError(f"{path}: {sc.problem}", sc.readable_bytes)
        report.problem = sc.problem


def bag_files(path: str | Path) -> list[Path]:
    """``path`` if it is a file, else the ``.mcap`` files in the folder (sorted by name)."""
    p = Path(path)
    if p.is_dir():
        files = sorted(q for q in p.iterdir() if q.suffix == ".mcap" and q.is_file())
        if not files:
            raise BagError(f"{p}: no .mcap files in this folder")
        return files
    if not p.exists():
        raise BagError(f"{p}: no such file or folder")
    return [p]

