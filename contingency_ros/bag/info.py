"""``info``: what ``ros2 bag info`` prints, for one file or a folder of them."""

from __future__ import annotations

from collections.abc import Sequence

from .echo import stamp_text
from .reader import FileInfo, human_size

KEY_WIDTH = 19


def _row(key: str, value: str) -> str:
    return f"{key + ':' if key else '':<{KEY_WIDTH}}{value}"


def format_info(info: FileInfo) -> list[str]:
    """The lines of ``ros2 bag info`` for one file (plus chunks and the recorder's notes)."""
    meta = info.metadata
    lines = [
        _row("Files", str(info.path)),
        _row("Bag size", human_size(info.size_bytes)),
        _row("Storage id", "mcap"),
        _row("ROS Distro", meta.ros_distro if meta and meta.ros_distro else "unknown"),
        _row("Duration", f"{info.duration_ns / 1e9:.9f}s"),
        _row("Start", stamp_text(info.start_ns) if info.message_count else "-"),
        _row("End", stamp_text(info.end_ns) if info.message_count else "-"),
        _row("Messages", str(info.message_count)),
        _row("Chunks", f"{info.chunk_count} ({', '.join(sorted(info.compression)) or '-'})"),
    ]
    topics = info.topic_counts()
    if topics:
        width_topic = max(len(t) for t, _, _ in topics)
        width_type = max(len(ty) for _, ty, _ in topics)
        for i, (topic, type_name, count) in enumerate(topics):
            key = "Topic information" if i == 0 else ""
            lines.append(_row(key, f"Topic: {topic:<{width_topic}} | Type: "
                                   f"{type_name:<{width_type}} | Count: {count} | "
                                   "Serialization Format: cdr"))
    else:
        lines.append(_row("Topic information", "(none)"))
    lines.append(_row("Service", "0"))
    if meta and meta.custom_data:
        notes = ", ".join(f"{k}={v}" for k, v in sorted(meta.custom_data.items()))
        lines.append(_row("Recorder notes", notes))
    if not info.complete:
        lines.append(_row("PROBLEM", str(info.problem)))
    return lines


def format_total(infos: Sequence[FileInfo]) -> list[str]:
    """The folder's total after the files' own blocks."""
    n = sum(i.message_count for i in infos)
    start = min((i.start_ns for i in infos if i.message_count), default=0)
    end = max((i.end_ns for i in infos if i.message_count), default=0)
    return [
        _row("Total files", str(len(infos))),
        _row("Total size", human_size(sum(i.size_bytes for i in infos))),
        _row("Total messages", str(n)),
        _row("Span", f"{(end - start) / 1e9:.9f}s" if n else "-"),
    ]
