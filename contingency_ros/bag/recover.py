"""``recover``: rewrite a bag whose writer was killed, or whose bytes were damaged, into a valid,
finished file.

A writer killed with SIGKILL leaves the header, the chunks it had finished and maybe part of the
next one: no summary, no footer, no end magic; ordinary readers then see nothing. A file whose
bytes were changed after writing has chunks that fail to decompress or their CRC, though its
footer and summary may be whole. The scan (``reader.Scanner``) takes every complete record and
every chunk that is whole and decodes, skips each damaged chunk (counting what it held from the
message index records after it: ``reader.chunk_loss``) and goes on after it, and stops at a cut
or at a record header that is garbled; this module writes what it got again (same schemas,
channel metadata, log and publish times) and finishes the file with the ``rosbag2`` metadata
record and a summary.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, DataEnd, Message, Metadata, Schema

from .errors import BagError
from .metadata import METADATA_KEY, METADATA_NAME, parse_metadata_yaml
from .reader import DamagedChunk, Scanner, chunk_loss, damage_text, ends_with_footer
from .writer import DEFAULT_CHUNK_BYTES, BagWriter


@dataclass(frozen=True)
class RecoveryReport:
    source: Path
    output: Path
    messages: int
    chunks: int                     # intact chunks of the source whose messages were kept
    topics: dict[str, int]          # topic -> messages recovered
    source_was_complete: bool       # finished, every chunk intact: nothing was wrong
    problem: str | None             # a cut or garbled record of the source (None: none)
    lost_bytes: int                 # bytes after the last complete record of the source
    finished: bool = True           # the source ends with its footer and the MCAP magic
    damaged: tuple[DamagedChunk, ...] = field(default=())     # chunks skipped
    orphaned: int = 0               # intact messages whose channel or schema record was lost

    @property
    def dropped_messages(self) -> int | None:
        """The messages of the damaged chunks (None: their index is not readable)."""
        return chunk_loss(self.damaged)[0]

    def state(self) -> str:
        """What was wrong with the source: ``was already complete``, ``was unfinished: ...``
        (no footer: its writer stopped) or ``was damaged: ...`` (finished, bytes changed)."""
        if self.source_was_complete:
            return "was already complete"
        damage = damage_text(self.damaged) if self.damaged else None
        if not self.finished:
            return (f"was unfinished: {self.problem}"
                    + (f"; and damaged: {damage}" if damage else ""))
        return "was damaged: " + "; ".join(x for x in (damage, self.problem) if x)

    def line(self) -> str:
        dropped = ""
        if self.damaged:
            n = self.dropped_messages
            held = "an unknown number of messages" if n is None else f"{n} messages"
            dropped += f"; dropped {len(self.damaged)} damaged chunk(s) with {held}"
        if self.orphaned:
            dropped += (f"; dropped {self.orphaned} messages whose channel or schema record "
                        "was in a damaged chunk")
        return (f"{self.source} {self.state()}. Wrote {self.output}: {self.messages} messages on "
                f"{len(self.topics)} topics from {self.chunks} intact chunk(s){dropped}")


def recover(source: str | Path, output: str | Path, *, overwrite: bool = False,
            chunk_size: int = DEFAULT_CHUNK_BYTES, compression: str = "zstd") -> RecoveryReport:
    """Rewrite ``source`` into ``output`` (a file, or an existing folder to put
    ``<name>.recovered.mcap`` in): the messages of every intact chunk, in file order. Raises
    ``BagError`` for a missing, empty or non-MCAP source, or an output that exists (unless
    ``overwrite``) or is the source."""
    src = Path(source)
    out = Path(output)
    if out.is_dir():
        stem = src.name[:-len(".mcap")] if src.name.endswith(".mcap") else src.name
        out = out / f"{stem}.recovered.mcap"
    Scanner(src)      # checks the source first
    if out.exists() and out.resolve() == src.resolve():
        raise BagError(f"{out}: the output would overwrite the broken file; name another")
    if out.exists() and not overwrite:
        raise BagError(f"{out} exists; remove it or pass --force")
    # First pass: every schema and channel, the summary's too (a channel first written in a
    # damaged chunk is repeated there), and the recorder's custom data.
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    custom: dict[str, str] = {}
    for rec in Scanner(src, skip_damaged=True, read_cut_chunk=False).records():
        if isinstance(rec, Schema):
            schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            channels.setdefault(rec.id, rec)
        elif (isinstance(rec, Metadata) and rec.name == METADATA_NAME
              and METADATA_KEY in rec.metadata):
            try:
                custom.update(parse_metadata_yaml(rec.metadata[METADATA_KEY]).custom_data)
            except ValueError:
                pass
    tmp = out.with_name(out.name + ".part")
    writer = BagWriter(tmp, chunk_size=chunk_size, compression=compression)
    scanner = Scanner(src, skip_damaged=True, read_cut_chunk=False)
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    orphaned = 0

    def add(channel_id: int) -> str | None:
        """The channel's topic, added to the output when first met; None without its channel
        or schema record (such messages cannot be decoded)."""
        if channel_id in topics:
            return topics[channel_id]
        ch = channels.get(channel_id)
        schema = schemas.get(ch.schema_id) if ch is not None else None
        if ch is None or schema is None:
            return None
        writer.add_channel(ch.topic, schema.name, schema.data.decode("utf-8", errors="replace"),
                           ch.metadata.get("offered_qos_profiles", ""),
                           ch.metadata.get("topic_type_hash", ""), schema.encoding)
        topics[channel_id] = ch.topic
        counts[ch.topic] = 0
        return ch.topic

    in_summary = False      # the summary repeats schemas and channels: nothing new there
    try:
        for rec in scanner.records():       # to the end: the scanner then says what it found
            if isinstance(rec, DataEnd):
                in_summary = True
            elif isinstance(rec, Channel) and not in_summary:
                add(rec.id)         # in the order the source lists them
            elif isinstance(rec, Message):
                topic = add(rec.channel_id)
                if topic is None:
                    orphaned += 1
                    continue
                writer.write(topic, rec.data, rec.log_time, rec.publish_time)
                counts[topic] += 1
        report = RecoveryReport(
            source=src, output=out, messages=sum(counts.values()), chunks=scanner.chunks,
            topics=counts, source_was_complete=scanner.problem is None and not scanner.damaged,
            problem=scanner.problem, lost_bytes=scanner.size - scanner.readable_bytes,
            finished=scanner.footer_found or ends_with_footer(src),
            damaged=tuple(scanner.damaged), orphaned=orphaned)
        if not report.source_was_complete:
            custom["recovered_from"] = src.name
            custom["recovery_problem"] = report.state()
        writer.close(rename_to=out, custom_data=custom)
    except BaseException:
        writer.abandon()
        tmp.unlink(missing_ok=True)
        raise
    return report
