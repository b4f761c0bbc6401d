"""Reading bags: what a file holds (``inspect``), its messages (``iter_messages``), and a record
by record scan that survives a file cut short by a killed writer (``Scanner``).

A finished file is read through its summary (statistics, chunk indexes), chunk by chunk. A file
without a footer or end magic is scanned from the start: every complete record is used, every
chunk whose bytes are all there and decompress is read, and the scan stops at the first record
that is cut or garbled; ``FileInfo.problem`` then says what is wrong, in one line.

A chunk whose bytes were changed (it does not decompress, fails its CRC, or its records do not
parse) raises ``DamagedBagError`` naming the file and the chunk's offset; when the caller allows
it (``allow_truncated``), it is skipped instead, and a ``ReadReport`` says what was left out.
What a damaged chunk loses is every message it held, whatever topics were asked for, counted by
the message index records the writer put after it (``chunk_loss``): ``echo``, ``summary``,
``info`` and ``recover`` all say that number. ``check_chunks`` decodes and CRC-checks every
chunk of a file.
"""

from __future__ import annotations

import heapq
import io
import os
import re
import struct
import zlib
from collections.abc import Collection, Iterable, Iterator, Mapping, Sequence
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
# Where a scan may resume after a garbled record header: a chunk or the data end record.
_RESYNC_OPCODES = re.compile(b"[%c%c]" % (Opcode.CHUNK, Opcode.DATA_END))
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
    and how many messages of each channel id it held, by the message index records after it
    (``index``; None when they cannot be read: a file cut after the chunk, or garbled ones)."""

    offset: int
    length: int
    reason: str
    index: Mapping[int, int] | None = None

    @property
    def messages(self) -> int | None:
        """Every message the chunk held (all channels); None when its index is not readable."""
        return None if self.index is None else sum(self.index.values())

    def text(self) -> str:
        """``damaged chunk at byte 4285 (630 bytes, 8 messages): CRCValidationError: ...``"""
        held = "" if self.messages is None else f", {self.messages} messages"
        return f"damaged chunk at byte {self.offset} ({self.length} bytes{held}): {self.reason}"


def chunk_loss(damaged: Sequence[DamagedChunk], topic_of: Mapping[int, str] | None = None,
               topics: Collection[str] | None = None) -> tuple[int | None, int | None]:
    """What damaged chunks lose: (every message they held, those of them on ``topics``), by
    their message index records; ``topic_of`` maps channel ids to topics. Either number is
    None when a chunk's index is not readable; the second also when ``topics`` is None.

    The first number does not depend on the topics a command reads: the chunk is lost whole,
    so ``echo --topic T`` and ``summary`` report the same count for the same chunk."""
    if any(d.index is None for d in damaged):
        return None, None
    total = sum(d.messages or 0 for d in damaged)
    if topics is None:
        return total, None
    names = topic_of or {}
    wanted = set(topics)
    asked = sum(n for d in damaged for cid, n in (d.index or {}).items()
                if names.get(cid) in wanted)
    return total, asked


def damage_text(damaged: Sequence[DamagedChunk]) -> str:
    """One damaged chunk's ``text()``, or ``3 damaged chunks (N messages): at byte ...; ...``
    (the first five)."""
    if len(damaged) == 1:
        return damaged[0].text()
    total, _ = chunk_loss(damaged)
    held = "" if total is None else f" ({total} messages)"
    where = "; ".join(f"at byte {d.offset} ({d.length} bytes): {d.reason}" for d in damaged[:5])
    more = f"; and {len(damaged) - 5} more" if len(damaged) > 5 else ""
    return f"{len(damaged)} damaged chunks{held}: {where}{more}"


@dataclass
class ReadReport:
    """What ``iter_messages`` read of a file and what it had to leave out (filled while the
    messages are iterated): skipped damaged chunks, and why an unfinished file ends early."""

    path: Path
    messages: int = 0
    damaged: list[DamagedChunk] = field(default_factory=list)
    problem: str | None = None          # the unreadable rest of an unfinished file
    partial_messages: int = 0           # of ``messages``: decoded from the chunk it is cut in
    topics: set[str] | None = None      # the topics read (None: all)
    topic_of: dict[int, str] = field(default_factory=dict)     # channel id -> topic

    def lost(self) -> tuple[int | None, int | None]:
        """``chunk_loss`` of the skipped chunks: (all their messages, those of the topics
        read)."""
        return chunk_loss(self.damaged, self.topic_of, self.topics)

    def warnings(self) -> list[str]:
        """One line per thing left out; none for a file read whole."""
        out = []
        if self.damaged:
            total, asked = self.lost()
            lost = ("the messages in it not read" if total is None
                    else f"{total} message(s) in it not read")
            if (asked is not None and self.topics is not None
                    and set(self.topic_of.values()) - self.topics):
                lost += f" ({asked} of them on {', '.join(sorted(self.topics))})"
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
    chunk the file is cut inside are returned too (``partial_messages``: how many messages;
    ``read_cut_chunk=False`` leaves them out). A skipped chunk's ``DamagedChunk`` is complete
    (its message counts read from the index records after it) once ``records()`` is exhausted."""

    def __init__(self, path: str | Path, skip_damaged: bool = False,
                 read_cut_chunk: bool | None = None) -> None:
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
        self.read_cut_chunk = skip_damaged if read_cut_chunk is None else read_cut_chunk
        # the damaged chunk just skipped, while its message index records are read
        self._pending: tuple[int, int, str, dict[int, int]] | None = None
        self._pending_index_ok = True

    def _close_pending(self) -> None:
        if self._pending is not None:
            offset, length, reason, counts = self._pending
            index = counts if counts and self._pending_index_ok else None
            self.damaged.append(DamagedChunk(offset, length, reason, index))
            self._pending = None

    def records(self) -> Iterator[McapRecord]:
        with open(self.path, "rb") as f:
            f.seek(len(MAGIC))
            pos = record_start = len(MAGIC)
            while True:
                # A resync searches from inside the record before: its length may be the
                # garbled one.
                previous_start, record_start = record_start, pos
                head = f.read(RECORD_HEADER.size)
                if not head:
                    break
                if len(head) < RECORD_HEADER.size:
                    self.cut_record = "a record header"
                    break
                opcode, length = RECORD_HEADER.unpack(head)
                name = Opcode(opcode).name if opcode in _KNOWN_OPCODES else f"opcode {opcode}"
                garbled = opcode not in _KNOWN_OPCODES and opcode < 0x80
                overflows = length > self.size - pos - RECORD_HEADER.size
                if (garbled or overflows) and self.skip_damaged:
                    # A garbled record header (a damaged chunk's length, say): the scan goes on
                    # at the next chunk that decodes, if any.
                    found = self._resync(f, previous_start + 1)
                    if found is not None:
                        skipped = self._pending[0] if self._pending is not None else None
                        self._pending = None
                        self._resumed(found, pos, previous_start, skipped,
                                      f"garbled record header ({name}, {length} bytes) at "
                                      f"byte {pos}")
                        f.seek(found)
                        pos = found
                        continue
                    f.seek(pos + RECORD_HEADER.size)
                if garbled:
                    self.problem = (f"garbled record ({name}) at byte {pos}: not a record an "
                                    "MCAP writer writes")
                    break
                if overflows:
                    self.cut_record = f"a {name} record ({length} bytes) at byte {pos}"
                    if opcode != Opcode.MESSAGE_INDEX:
                        self._close_pending()       # its index records all came before
                    if opcode == Opcode.CHUNK and self.read_cut_chunk:
                        inner = partial_chunk_records(f.read())
                        self.partial_messages = sum(isinstance(r, Message) for r in inner)
                        yield from inner
                    break
                body = f.read(length)
                pos += RECORD_HEADER.size + length
                if opcode == Opcode.MESSAGE_INDEX and self._pending is not None:
                    self._count_index(body)
                    self.readable_bytes = pos
                    continue
                at = pos - RECORD_HEADER.size - length
                skipped = self._pending[0] if self._pending is not None else None
                self._close_pending()
                try:
                    yield from self._parse(opcode, body, at)
                except _GarbledError as exc:
                    found = self._resync(f, previous_start + 1) if self.skip_damaged else None
                    if found is None:
                        self.problem = str(exc)
                        break
                    if skipped is not None:     # the chunk before: its length was wrong
                        self.damaged.pop()
                    self._resumed(found, at, previous_start, skipped, str(exc))
                    f.seek(found)
                    pos = found
                    continue
                self.readable_bytes = pos
                if opcode == Opcode.FOOTER:
                    self.footer_found = True
                    break
        if self._pending is not None:       # the file stops in or right after its index
            self._pending_index_ok = False
        self._close_pending()
        self._conclude()

    def _resumed(self, found: int, here: int, previous_start: int, skipped: int | None,
                 reason: str) -> None:
        """Record the damage that the scan skipped to resume at ``found``: it starts at the
        chunk skipped just before (``skipped``, already counted), else at the record before
        ``here`` when ``found`` lies inside it (its length overshot), else at ``here``."""
        if skipped is None:
            self.bad_chunks += 1
            start = previous_start if found < here else here
        else:
            start = skipped
        self.damaged.append(DamagedChunk(start, found - start,
                                         f"{reason}; the scan resumed at byte {found}"))

    def _resync(self, f: Any, start: int) -> int | None:
        """The offset, at or after ``start``, of the next chunk record that decodes with a
        valid CRC (or of the data end record, then the summary), or None. Leaves ``f``
        anywhere."""
        f.seek(start)
        rest = f.read()
        for hit in _RESYNC_OPCODES.finditer(rest):
            j = hit.start()
            if j + RECORD_HEADER.size > len(rest):
                return None
            opcode, length = RECORD_HEADER.unpack_from(rest, j)
            body_at = j + RECORD_HEADER.size
            if length > len(rest) - body_at:
                continue
            body = rest[body_at:body_at + length]
            if opcode == Opcode.DATA_END:
                # Four bytes of CRC, then a record header with a known opcode (or the magic).
                after = rest[body_at + length:body_at + length + 1]
                if length == 4 and (not after or after[0] in _KNOWN_OPCODES
                                    or rest[body_at + length:].startswith(MAGIC)):
                    return start + j
                continue
            try:
                breakup_chunk(Chunk.read(ReadDataStream(io.BytesIO(body))), validate_crc=True)
            except Exception:
                continue
            return start + j
        return None

    def _count_index(self, body: bytes) -> None:
        assert self._pending is not None
        try:
            index = MessageIndex.read(ReadDataStream(io.BytesIO(body)))
        except Exception:       # a garbled index record: the count is not known
            self._pending_index_ok = False
            return
        counts = self._pending[3]
        counts[index.channel_id] = counts.get(index.channel_id, 0) + len(index.records)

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
                        self._pending = (offset, RECORD_HEADER.size + len(body), _reason(exc),
                                         {})
                        self._pending_index_ok = True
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


def ends_with_footer(path: str | Path) -> bool:
    """Whether the file ends with a footer record and the closing MCAP magic: its writer
    finished it, whatever happened to the bytes before."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size < len(MAGIC) + _FOOTER.size + len(MAGIC):
            return False
        with open(p, "rb") as f:
            f.seek(size - len(MAGIC) - _FOOTER.size)
            tail = f.read(_FOOTER.size + len(MAGIC))
    except OSError:
        return False
    opcode, length = RECORD_HEADER.unpack_from(tail)
    return (tail[-len(MAGIC):] == MAGIC and opcode == Opcode.FOOTER
            and length == _FOOTER.size - RECORD_HEADER.size)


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
    are iterated: how many, which chunks were skipped (and how many messages they held, of
    every topic: ``chunk_loss``), and why an unfinished file ends early."""
    p = Path(path)
    rep = report if report is not None else ReadReport(p)
    info = inspect(p)
    if not info.complete and not allow_truncated:
        require_complete(info)
    wanted = set(topics) if topics is not None else None
    rep.topics = wanted
    rep.topic_of.update({cid: c.topic for cid, c in info.channels.items()})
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
                                  _index_counts(f, ci))
            if not skip_damaged:
                raise DamagedBagError(f"{path}: {damage.text()}", damage.offset) from None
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


def _index_counts(f: Any, ci: ChunkIndex) -> dict[int, int] | None:
    """How many messages of each channel id the chunk held, by the message index records its
    chunk index points at; None when there are none or they cannot be read."""
    try:
        counts: dict[int, int] = {}
        for cid, offset in ci.message_index_offsets.items():
            f.seek(offset)
            opcode, length = RECORD_HEADER.unpack(f.read(RECORD_HEADER.size))
            if opcode != Opcode.MESSAGE_INDEX:
                return None
            index = MessageIndex.read(ReadDataStream(io.BytesIO(f.read(length))))
            counts[cid] = counts.get(cid, 0) + len(index.records)
        return counts if ci.message_index_offsets else None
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
    report.topic_of.update({cid: c.topic for cid, c in channels.items()})
    if wanted is not None and not wanted & {c.topic for c in channels.values()}:
        have = ", ".join(sorted({c.topic for c in channels.values()})) or "none"
        raise UnknownTopicError(f"{path}: no topic {', '.join(sorted(wanted))} in what is "
                                f"readable of this file (topics: {have}): {sc.problem}")
    if sc.problem is not None and report.problem is None:
        if not skip_damaged:
            raise DamagedBagError(f"{path}: {sc.problem}", sc.readable_bytes)
        report.problem = sc.problem


def check_chunks(path: str | Path) -> ReadReport:
    """Decode and CRC-check every chunk of a file (as ``iter_messages`` with
    ``allow_truncated`` reads them); the report lists the damaged ones (``damaged``) and, for
    an unfinished file, what is not readable (``problem``)."""
    report = ReadReport(Path(path))
    for _ in iter_messages(path, log_time_order=False, allow_truncated=True, report=report):
        pass
    return report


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

