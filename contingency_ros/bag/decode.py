"""Decoding CDR messages from the schema text in the bag (``mcap_ros2``'s dynamic decoder), so
that reading a bag needs neither rclpy nor the message packages."""

from __future__ import annotations

import contextlib
import io
from typing import Any

from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from .errors import BagError
from .reader import ChannelInfo, RawMessage


class Decoders:
    """One decoder per distinct (type, schema text), built on first use."""

    def __init__(self) -> None:
        self._factory = DecoderFactory()
        self._ids: dict[tuple[str, str], int] = {}
        self._schemas: dict[int, Schema] = {}

    def _schema(self, ch: ChannelInfo) -> Schema:
        key = (ch.type, ch.schema_text)
        sid = self._ids.get(key)
        if sid is None:
            sid = self._ids[key] = len(self._ids) + 1
            self._schemas[sid] = Schema(id=sid, name=ch.type, encoding=ch.schema_encoding,
                                        data=ch.schema_text.encode("utf-8"))
        return self._schemas[sid]

    def decode(self, msg: RawMessage) -> Any:
        ch = msg.channel
        if ch.message_encoding != "cdr" or ch.schema_encoding != "ros2msg":
            raise BagError(f"{ch.topic}: cannot decode encoding {ch.message_encoding!r} with "
                           f"schema encoding {ch.schema_encoding!r} (need cdr / ros2msg)")
        try:
            # The schema parser prints its own complaint about a bad line to stderr before
            # raising: the error below says it, once.
            with contextlib.redirect_stderr(io.StringIO()):
                decoder = self._factory.decoder_for("cdr", self._schema(ch))
            if decoder is None:
                raise BagError(f"{ch.topic}: no decoder for {ch.type}")
            return decoder(msg.data)
        except BagError:
            raise
        except Exception as exc:     # a bad schema text or bytes: say which topic, not where
            text = " ".join(str(exc).split())
            raise BagError(f"{ch.topic}: message of {ch.type} at log time {msg.log_time_ns} "
                           f"does not decode ({type(exc).__name__}: {text[:300]})") from None
