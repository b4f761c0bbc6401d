"""The bag library's exceptions: one base class, each message one line a person can act on."""

from __future__ import annotations


class BagError(Exception):
    """Anything wrong with a bag file or a request about one; ``str()`` is one line."""


class NotMcapError(BagError):
    """The file is empty or does not start with the MCAP magic."""


class TruncatedBagError(BagError):
    """The file starts like an MCAP but its writer never finished it (no summary, no footer,
    no end magic): typically a recorder killed mid-write. ``recover`` can rewrite it;
    ``readable_messages`` is how many of its messages are in complete chunks, ``cut_in_chunk``
    whether it ends inside a chunk (whose first records may still decode)."""

    def __init__(self, message: str, readable_messages: int = 0,
                 cut_in_chunk: bool = False) -> None:
        super().__init__(message)
        self.readable_messages = readable_messages
        self.cut_in_chunk = cut_in_chunk


class DamagedBagError(BagError):
    """A chunk of the file does not decode (it fails to decompress, its CRC does not match,
    its records do not parse): the bytes were changed after writing. ``offset`` is the byte
    where the chunk's record starts."""

    def __init__(self, message: str, offset: int) -> None:
        super().__init__(message)
        self.offset = offset


class DefinitionNotFoundError(BagError):
    """No ``.msg`` file (or type-hash JSON) for a message type in the searched share folders."""


class UnknownTopicError(BagError):
    """A topic asked for is not in the bag."""
