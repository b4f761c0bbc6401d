"""The bag library's exceptions: one base class, each message one line a person can act on."""

from __future__ import annotations


class BagError(Exception):
    """Anything wrong with a bag file or a request about one; ``str()`` is one line."""


class NotMcapError(BagError):
    """The file is empty or does not start with the MCAP magic."""


class TruncatedBagError(BagError):
    """The file starts like an MCAP but its writer never finished it (no summary, no footer,
    no end magic): typically a recorder killed mid-write. ``recover`` can rewrite it."""


class DefinitionNotFoundError(BagError):
    """No ``.msg`` file (or type-hash JSON) for a message type in the searched share folders."""


class UnknownTopicError(BagError):
    """A topic asked for is not in the bag."""
