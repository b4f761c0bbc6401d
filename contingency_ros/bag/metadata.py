"""The ``rosbag2`` Metadata record: the bag's metadata (version 9, Jazzy) as YAML under the key
``serialized_metadata``, written when a file is closed, as rosbag2's MCAP storage does.

The map has rosbag2's ``BagMetadata`` fields (without the ``rosbag2_bagfile_information:`` root
that ``metadata.yaml`` adds): version, storage_identifier, duration, starting_time,
message_count, topics_with_message_count (name, type, serialization_format,
offered_qos_profiles as a YAML list, type_description_hash; message_count), compression_format,
compression_mode, relative_file_paths, files, custom_data, ros_distro.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import yaml

from .qos import (
    QosProfile,
    emit_block,
    load_yaml,
    parse_qos_list,
    parse_qos_yaml,
    profile_dict,
)

METADATA_NAME = "rosbag2"
METADATA_KEY = "serialized_metadata"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"


@dataclass(frozen=True)
class TopicRecord:
    name: str
    type: str                       # pkg/msg/Type
    message_count: int
    offered_qos_profiles: tuple[QosProfile, ...] = ()
    type_description_hash: str = ""
    serialization_format: str = "cdr"


@dataclass(frozen=True)
class BagMetadata:
    file_name: str                  # relative path of the .mcap
    starting_time_ns: int
    duration_ns: int
    message_count: int
    topics: tuple[TopicRecord, ...]
    custom_data: Mapping[str, str] = field(default_factory=dict)
    ros_distro: str = ROS_DISTRO
    compression_format: str = ""    # rosbag2 file compression; MCAP chunk compression is not it
    compression_mode: str = ""
    version: int = METADATA_VERSION


def metadata_dict(m: BagMetadata) -> dict[str, Any]:
    return {
        "version": m.version,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": m.duration_ns},
        "starting_time": {"nanoseconds_since_epoch": m.starting_time_ns},
        "message_count": m.message_count,
        "topics_with_message_count": [
            {"topic_metadata": {
                "name": t.name, "type": t.type, "serialization_format": t.serialization_format,
                "offered_qos_profiles": [profile_dict(p) for p in t.offered_qos_profiles],
                "type_description_hash": t.type_description_hash},
             "message_count": t.message_count}
            for t in m.topics],
        "compression_format": m.compression_format,
        "compression_mode": m.compression_mode,
        "relative_file_paths": [m.file_name],
        "files": [{"path": m.file_name,
                   "starting_time": {"nanoseconds_since_epoch": m.starting_time_ns},
                   "duration": {"nanoseconds": m.duration_ns},
                   "message_count": m.message_count}],
        "custom_data": dict(m.custom_data) or None,
        "ros_distro": m.ros_distro,
    }


def metadata_yaml(m: BagMetadata) -> str:
    return "\n".join(emit_block(metadata_dict(m)))


def parse_metadata_yaml(text: str) -> BagMetadata:
    """A ``serialized_metadata`` text back into ``BagMetadata``; ``ValueError`` if it is not
    one. Accepts the ``metadata.yaml`` form with its ``rosbag2_bagfile_information`` root."""
    try:
        data = load_yaml(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"rosbag2 metadata is not YAML: {exc}") from None
    if isinstance(data, dict) and "rosbag2_bagfile_information" in data:
        data = data["rosbag2_bagfile_information"]
    if not isinstance(data, dict):
        raise ValueError("rosbag2 metadata is not a map")
    try:
        version = int(data["version"])
        topics = []
        for item in data.get("topics_with_message_count") or []:
            tm = item["topic_metadata"]
            qos = tm.get("offered_qos_profiles", [])
            profiles = (parse_qos_yaml(qos) if isinstance(qos, str)
                        else parse_qos_list(qos))
            topics.append(TopicRecord(
                name=str(tm["name"]), type=str(tm["type"]),
                message_count=int(item["message_count"]),
                offered_qos_profiles=tuple(profiles),
                type_description_hash=str(tm.get("type_description_hash", "")),
                serialization_format=str(tm.get("serialization_format", "cdr"))))
        files: Sequence[Any] = data.get("relative_file_paths") or [""]
        custom = data.get("custom_data") or {}
        return BagMetadata(
            file_name=str(files[0]),
            starting_time_ns=int(data["starting_time"]["nanoseconds_since_epoch"]),
            duration_ns=int(data["duration"]["nanoseconds"]),
            message_count=int(data["message_count"]), topics=tuple(topics),
            custom_data={str(k): str(v) for k, v in custom.items()},
            ros_distro=str(data.get("ros_distro", "")),
            compression_format=str(data.get("compression_format", "") or ""),
            compression_mode=str(data.get("compression_mode", "") or ""), version=version)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"rosbag2 metadata lacks or garbles a field: {exc!r}") from None
