"""ROS bag input and output (ROS 1 ``.bag``, ROS 2 sqlite3 and mcap) with rosbags.

:func:`read_bag` turns a bag into an :class:`~qada_gtsam.rss_log.RssLog`; :func:`write_bag` writes
one (from the simulator) in any of the three formats. Message types: ``qada_msgs`` (shipped in
``datasets/qada_msgs/msg``), ``geometry_msgs/PoseStamped`` ground truth, ``sensor_msgs/Imu``.
"""

from qada_gtsam.tools.bags.reader import BagError, read_bag
from qada_gtsam.tools.bags.topics import DEFAULT_TOPICS, Topics
from qada_gtsam.tools.bags.writer import BAG_FORMATS, write_bag

__all__ = ["BAG_FORMATS", "DEFAULT_TOPICS", "BagError", "Topics", "read_bag", "write_bag"]
