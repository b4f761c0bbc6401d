"""The ``/sim/episode`` events the recorder splits its files on: (event, episode, seed,
outcome) of a serialized message, a contingency_msgs/EpisodeEvent or the JSON in a
std_msgs/String."""

from __future__ import annotations

import json

from rclpy.serialization import deserialize_message

from contingency_ros.bag.errors import BagError
from contingency_ros.bag.msgdefs import message_class

from .topics import EPISODE

EPISODE_TOPIC = EPISODE

# What a message that is not an episode event raises in ``episode_event_fields``.
NOT_AN_EVENT = (ValueError, KeyError, TypeError, AttributeError, RuntimeError, BagError)


def episode_event_fields(type_name: str, data: bytes) -> tuple[str, int, int | None, str]:
    """(event, episode, seed or None, outcome or "ended") of a serialized /sim/episode message:
    a contingency_msgs/EpisodeEvent, or the JSON in a std_msgs/String. Raises one of
    ``NOT_AN_EVENT`` when it is neither."""
    if type_name == "std_msgs/msg/String":
        event = json.loads(data[8:].rstrip(b"\x00").decode("utf-8"))
        seed = event.get("seed")
        return (str(event["event"]), int(event["episode"]),
                seed if isinstance(seed, int) else None, str(event.get("outcome", "ended")))
    msg = deserialize_message(data, message_class(type_name))
    return str(msg.event), int(msg.episode), int(msg.seed), str(msg.outcome) or "ended"
