"""ROS bag input and output (ROS 1 ``.bag``, ROS 2 sqlite3 and mcap) with rosbags.

:func:`read_bag` turns a bag into an :class:`~qada_gtsam.rss_log.RssLog`; :func:`write_bag` writes
one (from the simulator) in any of the three formats. Message types: ``qada_msgs`` (shipped in
``datasets/qada_msgs/msg``), ``geometry_msgs/PoseStamped`` ground truth, ``sensor_msgs/Imu``.

The reader and writer (and rosbags) are imported when first used, so that a command that opens
no bag does not pay for them.
"""

from importlib import import_module

from qada_gtsam.tools.bags.common import BAG_FORMATS, BagError

__all__ = ["BAG_FORMATS", "DEFAULT_TOPICS", "BagError", "Topics", "read_bag", "write_bag"]

_LAZY = {"read_bag": "reader", "write_bag": "writer", "Topics": "topics",
         "DEFAULT_TOPICS": "topics"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(f"qada_gtsam.tools.bags.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
