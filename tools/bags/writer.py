"""Write an :class:`~qada_gtsam.rss_log.RssLog` as a ROS 1 ``.bag`` or a ROS 2 bag (sqlite3 or
mcap) with rosbags, message definitions embedded. Log time is the header stamp."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from scipy.spatial.transform import Rotation

from qada_gtsam.rss_log import RssLog
from qada_gtsam.tools.bags.common import BAG_FORMATS
from qada_gtsam.tools.bags.topics import (
    DEFAULT_TOPICS,
    IMU_TYPE,
    POSE_TYPE,
    RSS_ARRAY_TYPE,
    RSS_SINGLE_TYPE,
    Topics,
    typestore,
)

#: ``frame_id`` of the RSS and IMU headers, and of the ground truth's parent frame.
RECEIVER_FRAME, WORLD_FRAME = "qada_rx", "world"


def write_bag(path: str | Path, log: RssLog, *, storage: str = "mcap",
              topics: Topics = DEFAULT_TOPICS, per_led: bool = False, overwrite: bool = False,
              progress: Callable[[int, int], None] | None = None) -> Path:
    """Write ``log`` (RSS, and ground truth and IMU when present).

    Parameters
    ----------
    path : str or Path
        A ``.bag`` file for ``ros1``; a bag folder for ``mcap`` and ``sqlite3``.
    log : RssLog
    storage : {"mcap", "sqlite3", "ros1"}
    topics : Topics
    per_led : bool
        One ``QuadRss`` message per LED and epoch instead of one ``QuadRssArray`` per epoch.
    overwrite : bool
        Replace an existing bag (otherwise refuse with ``FileExistsError``).
    progress : callable, optional
        Called as ``progress(epochs_written, epochs_total)``.
    """
    if storage not in BAG_FORMATS:
        raise ValueError(f"storage must be one of {BAG_FORMATS}, got {storage!r}")
    path = Path(path)
    if storage == "ros1" and path.suffix != ".bag":
        raise ValueError(f"a ROS 1 bag is a .bag file, got {path}")
    if path.exists():
        if not overwrite:
            raise FileExistsError(f"{path} exists; choose another output or pass --force")
        _remove_bag(path)
    ros_version = 1 if storage == "ros1" else 2
    store = typestore(ros_version)
    writer = (Ros1Writer(path) if storage == "ros1" else
              Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap"
                         else StoragePlugin.SQLITE3))
    serialize = store.serialize_ros1 if ros_version == 1 else store.serialize_cdr
    rss_type = RSS_SINGLE_TYPE if per_led else RSS_ARRAY_TYPE
    with writer:
        rss = writer.add_connection(topics.rss, rss_type, typestore=store)
        messages = [(stamp, rss, message, rss_type)
                    for stamp, message in _rss_messages(log, store, per_led)]
        if log.ground_truth is not None:
            pose = writer.add_connection(topics.ground_truth, POSE_TYPE, typestore=store)
            messages += [(stamp, pose, message, POSE_TYPE)
                         for stamp, message in _pose_messages(log, store)]
        if log.imu is not None:
            imu = writer.add_connection(topics.imu, IMU_TYPE, typestore=store)
            messages += [(stamp, imu, message, IMU_TYPE)
                         for stamp, message in _imu_messages(log, store)]
        messages.sort(key=lambda item: item[0])
        for count, (stamp, connection, message, msgtype) in enumerate(messages, 1):
            writer.write(connection, stamp, serialize(message, msgtype))
            if progress and (count % 1000 == 0 or count == len(messages)):
                progress(count, len(messages))
    return path


def _remove_bag(path: Path) -> None:
    """Remove an existing bag, refusing anything that does not look like one."""
    if path.is_dir():
        if not (path / "metadata.yaml").exists():
            raise FileExistsError(f"{path} is a folder but not a ROS 2 bag: not replacing it")
        shutil.rmtree(path)
    else:
        path.unlink()


def _header(store, stamp_ns: int, frame_id: str):
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    time = Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
    if "seq" in Header.__dataclass_fields__:  # ROS 1
        return Header(seq=0, stamp=time, frame_id=frame_id)
    return Header(stamp=time, frame_id=frame_id)


def _rss_messages(log: RssLog, store, per_led: bool):
    if per_led:
        QuadRss = store.types[RSS_SINGLE_TYPE]
        for epoch in log.epochs:
            for led_id, quad in zip(epoch.led_ids, epoch.rss, strict=True):
                yield epoch.stamp_ns, QuadRss(header=_header(store, epoch.stamp_ns, RECEIVER_FRAME),
                                              led_id=int(led_id), rss=np.asarray(quad, np.float64))
        return
    QuadRssArray = store.types[RSS_ARRAY_TYPE]
    for epoch in log.epochs:
        yield epoch.stamp_ns, QuadRssArray(
            header=_header(store, epoch.stamp_ns, RECEIVER_FRAME),
            led_ids=np.asarray(epoch.led_ids, dtype=np.uint32),
            rss=np.asarray(epoch.rss, dtype=np.float64).ravel())


def _pose_messages(log: RssLog, store):
    types = store.types
    truth = log.ground_truth
    quaternions = Rotation.from_matrix(truth.world_R_rx).as_quat()  # x, y, z, w
    for stamp, position, quaternion in zip(truth.stamps_ns, truth.world_t_rx, quaternions,
                                           strict=True):
        pose = types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](*map(float, position)),
            orientation=types["geometry_msgs/msg/Quaternion"](*map(float, quaternion)))
        yield int(stamp), types[POSE_TYPE](header=_header(store, int(stamp), WORLD_FRAME), pose=pose)


def _imu_messages(log: RssLog, store):
    types = store.types
    imu = log.imu
    Vector3 = types["geometry_msgs/msg/Vector3"]
    unknown = np.zeros(9)
    unknown[0] = -1.0  # orientation not provided (REP 145)
    for stamp, rate, accel in zip(imu.stamps_ns, imu.angular_velocity, imu.linear_acceleration,
                                  strict=True):
        yield int(stamp), types[IMU_TYPE](
            header=_header(store, int(stamp), RECEIVER_FRAME),
            orientation=types["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0),
            orientation_covariance=unknown, angular_velocity=Vector3(*map(float, rate)),
            angular_velocity_covariance=np.zeros(9), linear_acceleration=Vector3(*map(float, accel)),
            linear_acceleration_covariance=np.zeros(9))
