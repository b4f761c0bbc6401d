"""``recover``: rewrite a bag whose writer was killed into a valid, finished file.

A writer killed with SIGKILL leaves the header, the chunks it had finished and maybe part of the
next one: no summary, no footer, no end magic; ordinary readers then see nothing. The scan
(``reader.Scanner``) takes every complete record, every chunk that is whole and decodes, and
stops at the cut; this module writes them again (same schemas, channel metadata, log and
publish times) and finishes the file with the ``rosbag2`` metadata record and a summary.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, DataEnd, Message, Metadata, Schema

from .errors import BagError
from .metadata import METADATA_KEY, METADATA_NAME, parse_metadata_yaml
from .reader import Scanner
from .writer import DEFAULT_CHUNK_BYTES, BagWriter


@dataclass(frozen=True)
class RecoveryReport:
    source: Path
    output: Path
    messages: int
    chunks: int
    topics: dict[str, int]          # topic -> messages recovered
    source_was_complete: bool
    problem: str | None             # what was wrong with the source (None: nothing)
    lost_bytes: int                 # bytes after the last complete record of the source

    def line(self) -> str:
        state = ("was already complete" if self.source_was_complete
                 else f"was unfinished: {self.problem}")
        return (f"{self.source} {state}. Wrote {self.output}: {self.messages} messages on "
                f"{len(self.topics)} topics from {self.chunks} complete chunks")


def recover(source: str | Path, output: str | Path, *, overwrite: bool = False,
            chunk_size: int = DEFAULT_CHUNK_BYTES, compression: str = "zstd") -> RecoveryReport:
    """Rewrite ``source`` into ``output`` (a file, or an existing folder to put
    ``<name>.recovered.mcap`` in). Raises ``BagError`` for a missing, empty or non-MCAP source,
    or an output that exists (unless ``overwrite``) or is the source."""
    src = Path(source)
    out = Path(output)
    if out.is_dir():
        stem = src.name[:-len(".mcap")] if src.name.endswith(".mcap") else src.name
        out = out / f"{stem}.recovered.mcap"
    scanner = Scanner(src)      # checks the source first
    if out.exists() and out.resolve() == src.resolve():
        raise BagError(f"{out}: the output would overwrite the broken file; name another")
    if out.exists() and not overwrite:
        raise BagError(f"{out} exists; remove it or pass --force")
    tmp = out.with_name(out.name + ".part")
    writer = BagWriter(tmp, chunk_size=chunk_size, compression=compression)
    schemas: dict[int, Schema] = {}
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    custom: dict[str, str] = {}
    in_summary = False
    try:
        for rec in scanner.records():
            if isinstance(rec, DataEnd):
                in_summary = True
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel) and not in_summary and rec.id not in topics:
                schema = schemas.get(rec.schema_id)
                if schema is None:
                    continue        # a channel without its schema cannot be decoded: skip it
                writer.add_channel(rec.topic, schema.name,
                                   schema.data.decode("utf-8", errors="replace"),
                                   rec.metadata.get("offered_qos_profiles", ""),
                                   rec.metadata.get("topic_type_hash", ""), schema.encoding)
                topics[rec.id] = rec.topic
                counts[rec.topic] = 0
            elif isinstance(rec, Message):
                topic = topics.get(rec.channel_id)
                if topic is None:
                    continue
                writer.write(topic, rec.data, rec.log_time, rec.publish_time)
                counts[topic] += 1
            elif (isinstance(rec, Metadata) and rec.name == METADATA_NAME
                  and METADATA_KEY in rec.metadata):
                try:
                    custom.update(parse_metadata_yaml(rec.metadata[METADATA_KEY]).custom_data)
                except ValueError:
                    pass
        if scanner.problem is not None:
            custom["recovered_from"] = src.name
            custom["recovery_problem"] = scanner.problem
        writer.close(rename_to=out, custom_data=custom)
    except BaseException:
        writer.abandon()
        tmp.unlink(missing_ok=True)
        raise
    return RecoveryReport(
        source=src, output=out, messages=sum(counts.values()), chunks=scanner.chunks,
        topics=counts, source_was_complete=scanner.problem is None, problem=scanner.problem,
        lost_bytes=scanner.size - scanner.readable_bytes)
