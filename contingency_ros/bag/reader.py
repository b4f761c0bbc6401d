"""Reading bags: what a file holds (``inspect``), its messages (``iter_messages``), and a record
by record scan that survives a file cut short by a killed writer (``Scanner``).

A finished file is read through its summary (statistics, chunk indexes). A file without a
footer or end magic is scanned from the start: every complete record is used, every chunk whose
bytes are all there and decompress is read, and the scan stops at the first record that is cut
or garbled; ``FileInfo.problem`` then says what is wrong, in one line.
"""

from __future__ import annotations

import io
import os
import struct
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
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import CRCValidationError, breakup_chunk

from .errors import BagError, NotMcapError, TruncatedBagError, UnknownTopicError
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
    complete file and one line about the damage otherwise."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.size = check_magic(self.path)
        self.readable_bytes = len(MAGIC)     # end of the last complete record
        self.chunks = 0
        self.bad_chunks = 0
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
                chunk = Chunk.read(stream)
                try:
                    inner = breakup_chunk(chunk, validate_crc=True)
                except Exception as exc:    # any failure to decode: the chunk is damaged
                    raise _GarbledError(f"chunk at byte {offset} does not decode "
                                   f"({type(exc).__name__})") from None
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
        elif isinstance(rec, Schema):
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
            f.seek(0)
            reader = SeekingReader(f)
            summary = reader.get_summary()
            header = reader.get_header()
            if summary is None or summary.statistics is None:
                return scan_info(p)
            metadata = _rosbag2_metadata(reader.iter_metadata())
    except (McapError, struct.error, EOFError, ValueError, UnicodeDecodeError, StopIteration):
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


def require_complete(info: FileInfo) -> FileInfo:
    if not info.complete:
        raise TruncatedBagError(f"{info.path}: {info.problem}; {info.message_count} messages in "
                                f"{info.chunk_count} complete chunks are readable: "
                                f"`contingency-bag recover {info.path} OUT.mcap` rewrites them")
    return info


def iter_messages(path: str | Path, topics: Iterable[str] | None = None, *,
                  log_time_order: bool = True, allow_truncated: bool = False,
                  ) -> Iterator[RawMessage]:
    """The messages of a file (optionally of some topics), in log-time order by default.
    An unfinished file raises ``TruncatedBagError`` unless ``allow_truncated``: then its
    readable messages are returned, in file order."""
    p = Path(path)
    info = inspect(p)
    wanted = set(topics) if topics is not None else None
    if wanted is not None:
        missing = wanted - {c.topic for c in info.channels.values()}
        if missing:
            have = ", ".join(sorted({c.topic for c in info.channels.values()})) or "none"
            raise UnknownTopicError(f"{p}: no topic {', '.join(sorted(missing))} "
                                    f"(topics: {have})")
    if not info.complete:
        if not allow_truncated:
            require_complete(info)
        yield from _scan_messages(p, wanted)
        return
    with open(p, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        try:
            for _schema, channel, message in reader.iter_messages(
                    topics=list(wanted) if wanted is not None else None,
                    log_time_order=log_time_order):
                yield RawMessage(info.channels[channel.id], message.log_time,
                                 message.publish_time, message.sequence, message.data)
        except (McapError, struct.error, EOFError, CRCValidationError) as exc:
            raise BagError(f"{p}: damaged while reading messages ({type(exc).__name__}: "
                           f"{exc})") from None


def _scan_messages(path: Path, wanted: set[str] | None) -> Iterator[RawMessage]:
    sc = Scanner(path)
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
            yield RawMessage(ch, rec.log_time, rec.publish_time, rec.sequence, rec.data)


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

