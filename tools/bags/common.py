"""What the bag commands need before any bag is opened (no rosbags import): the error type and the
storage formats."""

from __future__ import annotations

#: Storage formats :func:`~qada_gtsam.tools.bags.write_bag` writes.
BAG_FORMATS = ("mcap", "sqlite3", "ros1")


class BagError(Exception):
    """A bag that cannot be used as asked; the message says what is wrong and what to do."""
