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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, Any, cast

from mcap.writer import CompressionType, Writer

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
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


def _library() -> str:
    try:
        return f"contingency_ros.bag (mcap-python {version('mcap')})"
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

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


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
    """

    def __init__(self, path: str | Path, *, definitions: MessageDefinitions | None = None,
                 chunk_size: int = DEFAULT_CHUNK_BYTES, compression: str = "zstd",
                 ros_distro: str = ROS_DISTRO) -> None:
        if compression not in COMPRESSIONS:
            raise BagError(f"compression {compression!r} is not one of {sorted(COMPRESSIONS)}")
        if chunk_size < 1:
            raise BagError(f"chunk_size must be >= 1 byte, got {chunk_size}")
        self.path = Path(path)
        self.definitions = definitions if definitions is not None else MessageDefinitions()
        self.ros_distro = ros_distro
        try:
            self._sink = _FileSink(self.path)
        except OSError as exc:
            raise BagError(f"cannot create {self.path}: {exc.strerror}") from None
        self._mcap = Writer(cast(IO[Any], self._sink), chunk_size=chunk_size,
                            compression=COMPRESSIONS[compression])
        self._mcap.start(profile=PROFILE, library=_library())
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, _Channel] = {}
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
        self.add_channel(topic, t.full, schema, qos_yaml(qos_profiles), digest)

    def add_channel(self, topic: str, type_name: str, schema_text: str, qos_text: str,
                    type_hash: str, schema_encoding: str = SCHEMA_ENCODING) -> None:
        """A channel with the schema and metadata given as they are (used by ``recover``)."""
        self._check_open()
        if topic in self._channels:
            raise BagError(f"topic {topic} already has a channel in {self.path.name}")
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(type_name, schema_encoding,
                                                   schema_text.encode("utf-8"))
            self._schemas[type_name] = schema_id
        channel_id = self._mcap.register_channel(
            topic, MESSAGE_ENCODING, schema_id,
            {"offered_qos_profiles": qos_text, "topic_type_hash": type_hash})
        try:
            profiles = tuple(parse_qos_yaml(qos_text))
        except ValueError:
            profiles = ()
        self._channels[topic] = _Channel(channel_id, type_name, profiles, type_hash)

    # ----------------------------------------------------------------------- messages
    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """One serialized message; its sequence is its index on the topic in this file."""
        ch = self._channels.get(topic)
        if ch is None:
            self._check_open()
            raise BagError(f"topic {topic} has no channel in {self.path.name}: add_topic first")
        ch.count += 1
        self._mcap.add_message(ch.id, log_time_ns, data,
                               log_time_ns if publish_time_ns is None else publish_time_ns,
                               ch.count)
        self.message_count += 1
        if self.start_ns is None or log_time_ns < self.start_ns:
            self.start_ns = log_time_ns
        if self.end_ns is None or log_time_ns > self.end_ns:
            self.end_ns = log_time_ns

    def flush(self) -> None:
        """End the chunk being filled (if it holds a message) and hand it to the OS."""
        self._check_open()
        self._mcap.flush()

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
            self._mcap.flush()
            meta = metadata_yaml(self.metadata(final.name, custom_data))
            self._mcap.add_metadata(METADATA_NAME, {METADATA_KEY: meta})
            self._mcap.finish()
        finally:
            self._sink.close()
            self.closed = True
        if final != self.path:
            os.replace(self.path, final)
            self.path = final
        return self.path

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
