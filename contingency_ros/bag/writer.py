"""``BagWriter``: serialized messages to a rosbag2-compatible MCAP file, no rclpy needed.

The layout is rosbag2's (Jazzy) MCAP storage: header profile ``ros2``; one schema per type
(encoding ``ros2msg``, name ``pkg/msg/Type``, text from ``msgdefs``); one channel per topic
(message encoding ``cdr``, metadata ``offered_qos_profiles`` and ``topic_type_hash``); messages
with log time = the receive time; at close a ``rosbag2`` metadata record, then the summary
(schemas, channels, statistics, chunk and metadata indexes) and the footer. Chunks are
zstd-compressed (1 MiB uncompressed by default).

Durability: each finished chunk is handed to the operating system at once (no user-space
buffer), so a writer killed with SIGKILL loses only the chunk it was filling; ``flush()`` ends
that chunk early, so a caller can bound the loss in time as well as in bytes.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from .errors import BagError
from .metadata import (
    METADATA_KEY,
    METADATA_NAME,
    ROS_DISTRO,
    BagMetadata,
    TopicRecord,
    metadata_yaml,
)
from .msgdefs import MessageDefinitions, TypeName
from .qos import QosProfile, parse_qos_yaml, qos_yaml

PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
DEFAULT_CHUNK_BYTES = 1 << 20
MAGIC = b"\x89MCAP0\r\n"
ZSTD_LEVEL = 1          # fastest: a recorder's chunks must not cost more than receiving them

_MESSAGE = struct.Struct("<BQHIQQ")     # opcode, length, channel, sequence, log, publish time
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, length, start, end, uncompressed size, crc
_INDEX_HEAD = struct.Struct("<BQHI")    # opcode, length, channel, byte length of the pairs


def _compressor(name: str) -> Callable[[bytes], bytes]:
    if name == "zstd":
        import zstandard

        return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress
    if name == "lz4":
        import lz4.frame

        return lz4.frame.compress
    if name == "none":
        return bytes
    raise BagError(f"compression {name!r} is not one of {COMPRESSIONS}")


COMPRESSIONS = ("zstd", "lz4", "none")


def _library() -> str:
    # importlib.metadata costs ~20 ms to import: only when a file is written.
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"contingency_ros.bag (mcap-python {version('mcap')} records)"
    except PackageNotFoundError:
        return "contingency_ros.bag"


class _FileSink:
    """A write-only file without a user-space buffer: what ``write`` got is in the OS (the page
    cache) when it returns, so it survives the process being killed."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        total = len(view)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += total
        return total

    def tell(self) -> int:
        return self._pos

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def _record(rec: McapRecord) -> bytes:
    rb = RecordBuilder()
    rec.write(rb)
    return bytes(rb.end())


@dataclass
class _Channel:
    id: int
    type: str
    qos: tuple[QosProfile, ...]
    type_hash: str
    count: int = 0


class BagWriter:
    """Writes one ``.mcap`` file. Not thread-safe: call from one thread.

    ``add_topic`` (or ``add_channel`` with a given schema text) once per topic, then ``write``
    serialized CDR bytes; ``close`` writes the metadata and summary (and can rename the file).

    The records are MCAP's; messages are packed straight into the chunk buffer (the record
    classes of the ``mcap`` package cost ~20 us a message, this ~2 us), schemas and channels
    go into the chunk before the first message that needs them, as rosbag2's writer does.
    """

    def __init__(self, path: str | Path, *, definitions: MessageDefinitions | None = None,
                 chunk_size: int = DEFAULT_CHUNK_BYTES, compression: str = "zstd",
                 ros_distro: str = ROS_DISTRO) -> None:
        if compression not in COMPRESSIONS:
            raise BagError(f"compression {compression!r} is not one of {list(COMPRESSIONS)}")
        if chunk_size < 1:
            raise BagError(f"chunk_size must be >= 1 byte, got {chunk_size}")
        self.path = Path(path)
        self.definitions = definitions if definitions is not None else MessageDefinitions()
        self.ros_distro = ros_distro
        self.chunk_size = chunk_size
        self.compression = compression
        self._compress = _compressor(compression)
        try:
            self._sink = _FileSink(self.path)
        except OSError as exc:
            raise BagError(f"cannot create {self.path}: {exc.strerror}") from None
        self._sink.write(MAGIC + _record(Header(profile=PROFILE, library=_library())))
        self._schemas: dict[str, Schema] = {}            # by type name
        self._channels: dict[str, _Channel] = {}
        self._channel_records: list[Channel] = []
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_start = 0
        self._chunk_end = 0
        self._chunk_index: dict[int, list[int]] = {}     # channel -> [log time, offset, ...]
        self._chunk_sorted = True
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.closed = False

    # ------------------------------------------------------------------------- topics
    def has_topic(self, topic: str) -> bool:
        return topic in self._channels

    @property
    def topics(self) -> dict[str, str]:
        """Topic -> type of every channel so far."""
        return {t: c.type for t, c in self._channels.items()}

    def add_topic(self, topic: str, type_name: str,
                  qos_profiles: Sequence[QosProfile] = (), type_hash: str | None = None) -> None:
        """A channel for ``topic`` of ``type_name`` (``pkg/msg/Type``), its schema text and type
        hash taken from the installed definitions."""
        t = TypeName.parse(type_name)
        schema = self.definitions.schema_text(t)
        digest = type_hash if type_hash is not None else self.definitions.type_hash(t)
        self.add_channel(topic, t.full, schema, qos_yaml(qos_profiles), digest,
                         profiles=tuple(qos_profiles))

    def add_channel(self, topic: str, type_name: str, schema_text: str, qos_text: str,
                    type_hash: str, schema_encoding: str = SCHEMA_ENCODING,
                    profiles: tuple[QosProfile, ...] | None = None) -> None:
        """A channel with the schema and metadata given as they are (used by ``recover``);
        ``profiles`` are ``qos_text`` parsed, for the metadata (parsed here if not given)."""
        self._check_open()
        if topic in self._channels:
            raise BagError(f"topic {topic} already has a channel in {self.path.name}")
        schema = self._schemas.get(type_name)
        if schema is None:
            if len(self._schemas) >= 0xFFFF:
                raise BagError(f"{self.path.name}: more than 65535 message types")
            schema = Schema(id=len(self._schemas) + 1, name=type_name, encoding=schema_encoding,
                            data=schema_text.encode("utf-8"))
            self._schemas[type_name] = schema
            self._chunk += _record(schema)
        if len(self._channels) >= 0xFFFF:
            raise BagError(f"{self.path.name}: more than 65535 topics")
        channel = Channel(id=len(self._channels) + 1, schema_id=schema.id, topic=topic,
                          message_encoding=MESSAGE_ENCODING,
                          metadata={"offered_qos_profiles": qos_text,
                                    "topic_type_hash": type_hash})
        self._chunk += _record(channel)
        self._channel_records.append(channel)
        if profiles is None:
            try:
                profiles = tuple(parse_qos_yaml(qos_text))
            except ValueError:
                profiles = ()
        self._channels[topic] = _Channel(channel.id, type_name, profiles, type_hash)

    # ----------------------------------------------------------------------- messages
    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """One serialized message; its sequence is its index on the topic in this file."""
        ch = self._channels.get(topic)
        if ch is None:
            self._check_open()
            raise BagError(f"topic {topic} has no channel in {self.path.name}: add_topic first")
        if self.closed:
            raise BagError(f"{self.path.name} is closed")
        ch.count += 1
        chunk = self._chunk
        index = self._chunk_index.get(ch.id)
        if index is None:
            index = self._chunk_index[ch.id] = []
        elif index[-2] > log_time_ns:
            self._chunk_sorted = False
        index += (log_time_ns, len(chunk))
        chunk += _MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), ch.id,
                               ch.count & 0xFFFFFFFF, log_time_ns,
                               log_time_ns if publish_time_ns is None else publish_time_ns)
        chunk += data
        if self._chunk_messages == 0:
            self._chunk_start = self._chunk_end = log_time_ns
        elif log_time_ns < self._chunk_start:
            self._chunk_start = log_time_ns
        elif log_time_ns > self._chunk_end:
            self._chunk_end = log_time_ns
        self._chunk_messages += 1
        self.message_count += 1
        if self.start_ns is None or log_time_ns < self.start_ns:
            self.start_ns = log_time_ns
        if self.end_ns is None or log_time_ns > self.end_ns:
            self.end_ns = log_time_ns
        if len(chunk) >= self.chunk_size:
            self._finish_chunk()

    def flush(self) -> None:
        """End the chunk being filled (if it holds a message) and hand it to the OS."""
        self._check_open()
        self._finish_chunk()

    def _finish_chunk(self) -> None:
        if self._chunk_messages == 0:
            return      # schema and channel records wait for the first message
        raw = bytes(self._chunk)
        packed = self._compress(raw)
        name = b"" if self.compression == "none" else self.compression.encode()
        body_length = 8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(packed)
        start = self._sink.tell()
        out = bytearray(_CHUNK_HEAD.pack(Opcode.CHUNK, body_length, self._chunk_start,
                                         self._chunk_end, len(raw), zlib.crc32(raw)))
        out += struct.pack("<I", len(name)) + name + struct.pack("<Q", len(packed))
        out += packed
        chunk_length = len(out)
        offsets: dict[int, int] = {}
        for cid, flat in self._chunk_index.items():
            if not self._chunk_sorted:
                pairs = sorted(zip(flat[0::2], flat[1::2], strict=True))
                flat = [v for pair in pairs for v in pair]
            offsets[cid] = start + len(out)
            out += _INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + 8 * len(flat), cid,
                                    8 * len(flat))
            out += struct.pack(f"<{len(flat)}Q", *flat)
        self._sink.write(out)       # chunk and its message indexes in one write
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            chunk_start_offset=start, chunk_length=chunk_length,
            message_index_offsets=offsets, message_index_length=len(out) - chunk_length,
            compression=name.decode(), compressed_size=len(packed), uncompressed_size=len(raw)))
        self._chunk = bytearray()
        self._chunk_index = {}
        self._chunk_messages = 0
        self._chunk_sorted = True

    @property
    def bytes_written(self) -> int:
        return self._sink.tell()

    # -------------------------------------------------------------------------- close
    def metadata(self, file_name: str, custom_data: Mapping[str, str] | None = None,
                 ) -> BagMetadata:
        start = self.start_ns or 0
        return BagMetadata(
            file_name=file_name, starting_time_ns=start,
            duration_ns=(self.end_ns or start) - start, message_count=self.message_count,
            topics=tuple(TopicRecord(t, c.type, c.count, c.qos, c.type_hash)
                         for t, c in self._channels.items()),
            custom_data=dict(custom_data or {}), ros_distro=self.ros_distro)

    def close(self, rename_to: str | Path | None = None,
              custom_data: Mapping[str, str] | None = None) -> Path:
        """Finish the file: last chunk, ``rosbag2`` metadata record, summary, footer; then
        rename it if asked. Returns the final path. Closing twice is a no-op."""
        if self.closed:
            return self.path
        final = Path(rename_to) if rename_to is not None else self.path
        try:
            self._finish_chunk()
            if self._chunk:     # channels without a message: still in the data section
                self._finish_empty_chunk()
            meta = Metadata(name=METADATA_NAME, metadata={
                METADATA_KEY: metadata_yaml(self.metadata(final.name, custom_data))})
            offset = self._sink.tell()
            data = _record(meta)
            self._sink.write(data)
            self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(data),
                                                        name=METADATA_NAME))
            self._sink.write(_record(DataEnd(data_section_crc=0)))
            self._write_summary()
        finally:
            self._sink.close()
            self.closed = True
        if final != self.path:
            os.replace(self.path, final)
            self.path = final
        return self.path

    def _finish_empty_chunk(self) -> None:
        raw = bytes(self._chunk)
        packed = self._compress(raw)
        name = b"" if self.compression == "none" else self.compression.encode()
        head = _CHUNK_HEAD.pack(Opcode.CHUNK, 8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(packed),
                                0, 0, len(raw), zlib.crc32(raw))
        self._sink.write(head + struct.pack("<I", len(name)) + name
                         + struct.pack("<Q", len(packed)) + packed)
        self._chunk = bytearray()

    def _write_summary(self) -> None:
        summary_start = self._sink.tell()
        body = bytearray()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: Sequence[McapRecord]) -> None:
            if not records:
                return
            begin = len(body)
            for r in records:
                body.extend(_record(r))
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=len(body) - begin))

        counts = {c.id: c.count for c in self._channels.values()}
        stats = Statistics(
            message_count=self.message_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self.start_ns or 0, message_end_time=self.end_ns or 0,
            channel_message_counts=counts)
        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, self._channel_records)
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + len(body)
        for o in offsets:
            body.extend(_record(o))
        crc = zlib.crc32(bytes(body))
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                     summary_offset_start), crc)
        body.extend(_record(Footer(summary_start=summary_start,
                                   summary_offset_start=summary_offset_start, summary_crc=crc)))
        self._sink.write(bytes(body) + MAGIC)

    def abandon(self) -> None:
        """Close the file descriptor without finishing the file (it stays as a killed writer
        would leave it)."""
        self._sink.close()
        self.closed = True

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f"{self.path.name} is closed")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
