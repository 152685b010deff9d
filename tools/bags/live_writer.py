"""Write an mcap message by message as a recorder does (the ``mcap`` package's ``Writer``, ROS 2
profile, CDR): the recordings that ``qada track --follow`` is tested and timed on.

``chunk_size=None`` writes no chunks (each message readable once written); a size in bytes
writes chunks of about that size, each readable only once it is closed. Every message is
flushed to the operating system as it is written (``flush_each``), so that a reader sees it
without waiting for Python's buffer.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from qada_gtsam.inertial.ekf import IMU_MESSAGE, time_ordered
from qada_gtsam.rss_log import RssLog
from qada_gtsam.tools.bags.topics import IMU_TYPE, RSS_ARRAY_TYPE, typestore
from qada_gtsam.tools.bags.writer import RECEIVER_FRAME


def ros2_schema(writer: Writer, msgtype: str) -> int:
    """Register ``msgtype``'s ROS 2 message definition (with its dependencies) on ``writer``."""
    text, _ = typestore(2).generate_msgdef(msgtype, ros_version=2)
    return writer.register_schema(msgtype, "ros2msg", text.encode())


def rss_payload(stamp_ns: int, led_ids: np.ndarray, rss: np.ndarray) -> bytes:
    """One ``qada_msgs/QuadRssArray`` in CDR."""
    store = typestore(2)
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    message = store.types[RSS_ARRAY_TYPE](
        header=Header(stamp=Time(sec=int(stamp_ns // 1_000_000_000),
                                 nanosec=int(stamp_ns % 1_000_000_000)), frame_id=RECEIVER_FRAME),
        led_ids=np.asarray(led_ids, dtype=np.uint32),
        rss=np.asarray(rss, dtype=np.float64).ravel())
    return bytes(store.serialize_cdr(message, RSS_ARRAY_TYPE))


def imu_payload(stamp_ns: int, angular_velocity: np.ndarray,
                linear_acceleration: np.ndarray) -> bytes:
    """One ``sensor_msgs/Imu`` in CDR (orientation unknown: its covariance's first entry -1)."""
    store = typestore(2)
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    Vector3 = store.types["geometry_msgs/msg/Vector3"]
    Quaternion = store.types["geometry_msgs/msg/Quaternion"]
    unknown = np.zeros(9)
    unknown[0] = -1.0
    message = store.types[IMU_TYPE](
        header=Header(stamp=Time(sec=int(stamp_ns // 1_000_000_000),
                                 nanosec=int(stamp_ns % 1_000_000_000)), frame_id="imu"),
        orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=unknown,
        angular_velocity=Vector3(*map(float, angular_velocity)),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=Vector3(*map(float, linear_acceleration)),
        linear_acceleration_covariance=np.zeros(9))
    return bytes(store.serialize_cdr(message, IMU_TYPE))


def write_live(path: str | Path, log: RssLog, *, speed: float | None = 1.0,
               chunk_size: int | None = None, topic: str = "/qada/rss",
               finish: bool = True, on_write: Callable[[int, int, float], None] | None = None,
               start_delay_s: float = 0.0, imu_topic: str = "/imu") -> Path:
    """Write ``log``'s RSS (and its IMU samples, if it has them) into a new mcap at the log's
    own pace, the two streams interleaved by stamp.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` to create (refused when it exists).
    log : RssLog
    speed : float or None
        Times the log's real time (1: its own pace; ``None``: as fast as it can).
    chunk_size : int, optional
        Chunk size, bytes (``None``: no chunks).
    topic : str
    finish : bool
        Write the summary and footer at the end (``False``: the recorder stops, the file ends
        after the last message, as after a crash).
    on_write : callable, optional
        Called as ``on_write(index, stamp_ns, wall_s)`` after each message is flushed
        (``time.time()``), for latency measurements.
    start_delay_s : float
        Wait before the first message, s (the header is written at once).
    imu_topic : str
        Where the log's IMU samples go (``sensor_msgs/Imu``).

    Returns
    -------
    Path
    """
    path = Path(path)
    with path.open("xb") as stream:
        writer = Writer(stream, chunk_size=chunk_size or 1 << 20, use_chunking=chunk_size is not None,
                        compression=CompressionType.NONE if chunk_size is None
                        else CompressionType.ZSTD)
        writer.start(profile="ros2", library="qada-gtsam live_writer")
        channel = writer.register_channel(topic, "cdr", ros2_schema(writer, RSS_ARRAY_TYPE))
        imu = log.imu
        imu_channel = (None if imu is None else
                       writer.register_channel(imu_topic, "cdr", ros2_schema(writer, IMU_TYPE)))
        stream.flush()
        time.sleep(start_delay_s)
        rss_stamps = np.array([epoch.stamp_ns for epoch in log.epochs], dtype=np.int64)
        imu_stamps = (np.zeros(0, np.int64) if imu is None
                      else np.asarray(imu.stamps_ns, dtype=np.int64))
        begin = time.perf_counter()
        first_ns = int(min(rss_stamps.min(initial=2**62), imu_stamps.min(initial=2**62)))
        for sequence, (kind, row) in enumerate(time_ordered(rss_stamps, imu_stamps)):
            stamp = int(imu_stamps[row] if kind == IMU_MESSAGE else rss_stamps[row])
            if speed is not None:
                wait = (stamp - first_ns) * 1e-9 / speed - (time.perf_counter() - begin)
                if wait > 0:
                    time.sleep(wait)
            if kind == IMU_MESSAGE:
                writer.add_message(imu_channel, stamp, imu_payload(
                    stamp, imu.angular_velocity[row], imu.linear_acceleration[row]), stamp,
                    sequence)
                stream.flush()
                continue
            epoch = log.epochs[row]
            writer.add_message(channel, stamp, rss_payload(stamp, epoch.led_ids, epoch.rss),
                               stamp, sequence)
            stream.flush()
            if on_write is not None:
                on_write(int(row), stamp, time.time())
        if finish:
            writer.finish()
    return path
