"""Topic names and message types of the bags (DESIGN section 4)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from qada_gtsam.scenarios.catalog import datasets_dir

RSS_ARRAY_TYPE = "qada_msgs/msg/QuadRssArray"
RSS_SINGLE_TYPE = "qada_msgs/msg/QuadRss"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
IMU_TYPE = "sensor_msgs/msg/Imu"


@dataclass(frozen=True)
class Topics:
    """Topic names; the defaults are DESIGN section 4's. ``None`` for the ground truth or the IMU
    leaves that topic unread: a command that does not use it skips its messages (an hour's 720 000
    IMU and 180 000 pose messages were 8 of the 11 s of reading it)."""

    rss: str = "/qada/rss"
    ground_truth: str | None = "/ground_truth/pose"
    imu: str | None = "/imu"

    def read(self) -> set[str]:
        """The topics a reader takes (the RSS, and the others not ``None``)."""
        return {topic for topic in (self.rss, self.ground_truth, self.imu) if topic is not None}


DEFAULT_TOPICS = Topics()


def qada_msg_definitions() -> dict[str, str]:
    """The ``qada_msgs`` message texts shipped in ``datasets/qada_msgs/msg``, by type name."""
    folder = Path(datasets_dir()) / "qada_msgs" / "msg"
    return {f"qada_msgs/msg/{path.stem}": path.read_text() for path in sorted(folder.glob("*.msg"))}


@cache
def typestore(ros_version: int) -> Typestore:
    """The standard ROS 1 (Noetic) or ROS 2 (Humble) types plus ``qada_msgs``."""
    store = get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE)
    types = {}
    for name, text in qada_msg_definitions().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store
