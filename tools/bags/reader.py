"""Read a ROS 1 ``.bag``, a ROS 2 bag (folder, ``.db3`` or ``.mcap``) into an
:class:`~qada_gtsam.rss_log.RssLog`.

rosbags' ``AnyReader`` opens every format. A bag without embedded message definitions (ROS 2
before Iron) is decoded with the standard types plus ``qada_msgs``; so is a bag in which only some
types are embedded. ``QuadRssArray`` messages are one epoch each; single-LED ``QuadRss`` messages
are grouped into epochs by header stamp. Epochs keep the bag's order, so that the validation in
:func:`~qada_gtsam.rss_log.log_epochs` sees (and counts) duplicate or non-monotonic stamps.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Callable
from pathlib import Path

import apsw
import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag2 import ReaderError as Ros2ReaderError
from rosbags.serde import SerdeError
from rosbags.typesys import TypesysError
from scipy.spatial.transform import Rotation

from qada_gtsam.rss_log import ImuTrack, PoseTrack, RssEpoch, RssLog, Skip
from qada_gtsam.tools.bags import cdr
from qada_gtsam.tools.bags.common import BagError
from qada_gtsam.tools.bags.topics import (
    DEFAULT_TOPICS,
    IMU_TYPE,
    POSE_TYPE,
    RSS_ARRAY_TYPE,
    RSS_SINGLE_TYPE,
    Topics,
    typestore,
)

#: What a truncated or corrupt bag raises inside rosbags and its storage back-ends (apsw is the
#: SQLite binding of rosbags' sqlite3 storage; ``ValueError``, ``OverflowError`` and
#: ``MemoryError`` come from garbage lengths in a bit-flipped record).
_READ_ERRORS = (AnyReaderError, Ros1ReaderError, Ros2ReaderError, TypesysError, SerdeError,
                sqlite3.Error, apsw.Error, struct.error, EOFError, KeyError, IndexError, AssertionError,
                UnicodeDecodeError, ValueError, OverflowError, MemoryError, OSError)


def read_bag(path: str | Path, topics: Topics = DEFAULT_TOPICS,
             progress: Callable[[int, int], None] | None = None) -> RssLog:
    """Read the RSS (and ground truth and IMU, when present) of a bag.

    Parameters
    ----------
    path : str or Path
        A ROS 1 ``.bag`` file, a ROS 2 bag folder, or a single ``.db3`` / ``.mcap`` file.
    topics : Topics
        Topic names (defaults ``/qada/rss``, ``/ground_truth/pose``, ``/imu``).
    progress : callable, optional
        Called as ``progress(messages_read, messages_total)``.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    BagError
        A missing RSS topic (the message lists the bag's topics), a topic of the wrong type, or a
        truncated or corrupt bag.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no bag at {path}")
    ros_version = 1 if path.suffix == ".bag" else 2
    try:
        with AnyReader([path], default_typestore=typestore(ros_version)) as reader:
            _register_missing_types(reader, ros_version)
            return _read(reader, path, topics, progress)
    except BagError:
        raise
    except _READ_ERRORS as error:
        recovered = _read_cut_mcap(path, topics)
        if recovered is not None:
            return recovered
        raise BagError(f"cannot read the bag {path}: {error or type(error).__name__}. It may be "
                       "truncated or corrupt (a recording that was cut off): repair it "
                       "(`rosbag reindex` for ROS 1, `mcap recover` for mcap) or re-record it, "
                       "or check that it is a ROS 1 .bag, a ROS 2 folder, .db3 or .mcap") from None


def _register_missing_types(reader: AnyReader, ros_version: int) -> None:
    """Add the standard and ``qada_msgs`` types (with their dependencies) a bag did not embed."""
    lacking = {name: fields for name, fields in typestore(ros_version).fielddefs.items()
               if name not in reader.typestore.fielddefs}
    if any(connection.msgtype in lacking for connection in reader.connections):
        reader.typestore.register(lacking)


def _read(reader: AnyReader, path: Path, topics: Topics,
          progress: Callable[[int, int], None] | None) -> RssLog:
    by_topic: dict[str, Connection] = {}
    for connection in reader.connections:
        by_topic.setdefault(connection.topic, connection)
    if topics.rss not in by_topic:
        listing = ", ".join(f"{topic} ({c.msgtype})" for topic, c in sorted(by_topic.items()))
        raise BagError(f"the bag {path} has no topic {topics.rss!r}; its topics are: "
                       f"{listing or 'none'}. Name the RSS topic with --rss-topic.")
    rss_type = by_topic[topics.rss].msgtype
    if rss_type not in (RSS_ARRAY_TYPE, RSS_SINGLE_TYPE):
        raise BagError(f"topic {topics.rss!r} carries {rss_type}, not {RSS_ARRAY_TYPE} or "
                       f"{RSS_SINGLE_TYPE}")
    for topic, wanted in ((topics.ground_truth, POSE_TYPE), (topics.imu, IMU_TYPE)):
        if topic in by_topic and by_topic[topic].msgtype != wanted:
            raise BagError(f"topic {topic!r} carries {by_topic[topic].msgtype}, not {wanted}")
    selected = [c for c in reader.connections
                if c.topic in (topics.rss, topics.ground_truth, topics.imu)]
    if any(c.msgtype not in reader.typestore.fielddefs for c in selected):
        unknown = sorted({c.msgtype for c in selected} - set(reader.typestore.fielddefs))
        raise BagError(f"the bag {path} has no definition of {unknown} and they are not standard "
                       "types: record with message definitions")
    total = sum(c.msgcount for c in selected)
    collector = _Collector()
    count = 0
    fast = _fast_decoders(reader.is2, topics, rss_type)
    try:
        for count, (connection, _, raw) in enumerate(reader.messages(connections=selected), 1):
            _collect(collector, reader.deserialize, topics, connection.topic, connection.msgtype,
                     raw, fast)
            if progress and (count % 500 == 0 or count == total):
                progress(count, total)
    except _READ_ERRORS as error:
        if not collector.epochs:
            raise
        collector.unreadable = max(total - count, 1)  # a partial log: the rest is counted
        collector.break_reason = (f"reading broke off ({str(error) or type(error).__name__}): "
                                  f"{collector.unreadable} messages after it not read")
    return collector.log()


def _fast_decoders(ros2: bool, topics: Topics, rss_type: str
                   ) -> dict[str, Callable[[_Collector, bytes], bool]]:
    """Direct CDR decoders by topic for a ROS 2 bag (:mod:`~qada_gtsam.tools.bags.cdr`); each
    returns whether it decoded the message (else the reader deserializes it generically)."""
    if not ros2:
        return {}

    def rss(collector: _Collector, raw: bytes) -> bool:
        parsed = cdr.quad_rss_array(raw)
        if parsed is not None:
            collector.add_rss_values(*parsed)
        return parsed is not None

    def pose(collector: _Collector, raw: bytes) -> bool:
        parsed = cdr.pose_stamped(raw)
        if parsed is not None:
            collector.poses.append((parsed[0], parsed[1][:3], parsed[1][3:]))
        return parsed is not None

    def imu(collector: _Collector, raw: bytes) -> bool:
        parsed = cdr.imu(raw)
        if parsed is not None:
            collector.imu.append(parsed)
        return parsed is not None

    decoders = {topics.ground_truth: pose, topics.imu: imu}
    if rss_type == RSS_ARRAY_TYPE:
        decoders[topics.rss] = rss
    return decoders


def _mcap_file(path: Path) -> Path | None:
    """The one ``.mcap`` file of ``path`` (a file, or a ROS 2 bag folder holding one)."""
    if path.is_file():
        return path if path.suffix == ".mcap" else None
    files = sorted(path.glob("*.mcap"))
    return files[0] if len(files) == 1 else None


def _read_cut_mcap(path: Path, topics: Topics) -> RssLog | None:
    """What a cut-off mcap (no summary or footer: a recording that ended with a battery or a
    crash) holds before the cut, read with the ``mcap`` package's streaming reader, or ``None``
    when it is no mcap or nothing can be read.

    The messages of the chunk at the cut are lost; without the file's index their number is
    estimated from the complete chunks' (their message indexes) and counted as
    ``unreadable_messages``.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, MessageIndex, Schema
    from mcap.stream_reader import StreamReader

    file = _mcap_file(path)
    if file is None:
        return None
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    collector, chunk_sizes, in_index = _Collector(), [], False
    store = typestore(2)
    wanted = {topics.rss, topics.ground_truth, topics.imu}
    decoders: dict[str, Callable[[_Collector, bytes], bool]] = {}
    cut = False
    try:
        with open(file, "rb") as stream:
            for record in StreamReader(stream).records:
                if isinstance(record, MessageIndex):
                    if not in_index:
                        chunk_sizes.append(0)
                    chunk_sizes[-1] += len(record.records)
                    in_index = True
                    continue
                in_index = False
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
                    if record.topic == topics.rss:
                        decoders = _fast_decoders(True, topics, channels[record.id][1])
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic, msgtype = channels[record.channel_id]
                    if topic in wanted:
                        _collect(collector, store.deserialize_cdr, topics, topic, msgtype,
                                 record.data, decoders)
    except (McapError, *_READ_ERRORS):
        cut = True
    if not cut or not collector.epochs:
        return None
    lost = round(float(np.mean(chunk_sizes))) if chunk_sizes else 1
    collector.unreadable = max(lost, 1)
    collector.break_reason = (f"the file ends inside a chunk (cut off): read up to the cut, about "
                              f"{collector.unreadable} messages of the chunk at the cut lost "
                              "(estimated from the complete chunks: a cut file has no index)")
    return collector.log()


def _collect(collector: _Collector, deserialize: Callable[[bytes, str], object], topics: Topics,
             topic: str, msgtype: str, raw: bytes,
             decoders: dict[str, Callable[[_Collector, bytes], bool]]) -> None:
    """Decode one message into ``collector``: directly, else with ``deserialize`` (rosbags')."""
    decoded = decoders.get(topic)
    if decoded is not None and decoded(collector, raw):
        return
    try:
        message = deserialize(raw, msgtype)
    except _READ_ERRORS:
        collector.undecodable += 1
        return
    if topic == topics.rss:
        collector.add_rss(message, msgtype == RSS_SINGLE_TYPE)
    elif topic == topics.ground_truth:
        collector.add_pose(message)
    else:
        collector.add_imu(message)


def _stamp_ns(message) -> int:
    stamp = message.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class _Collector:
    """Accumulates decoded messages into the arrays of an :class:`RssLog`."""

    def __init__(self) -> None:
        self.epochs: list[tuple[int, list[int], list[np.ndarray]] | None] = []
        self.arrays: list[tuple[int, int, np.ndarray, np.ndarray]] = []  # (slot, stamp, ids, rss)
        self.single_index: dict[int, int] = {}
        self.malformed = 0
        self.undecodable = 0
        self.unreadable = 0
        self.break_reason = ""
        self.poses: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.imu: list[tuple[int, np.ndarray, np.ndarray]] = []

    def add_rss(self, message, single: bool) -> None:
        stamp = _stamp_ns(message)
        if single:
            values = np.asarray(message.rss, dtype=np.float64)
            if values.size != 4:
                self.malformed += 1
                return
            if stamp not in self.single_index:
                self.single_index[stamp] = len(self.epochs)
                self.epochs.append((stamp, [], []))
            _, ids, rss = self.epochs[self.single_index[stamp]]
            ids.append(int(message.led_id))
            rss.append(values)
            return
        self.add_rss_values(stamp, np.asarray(message.led_ids, dtype=np.int64),
                            np.asarray(message.rss, dtype=np.float64))

    def add_rss_values(self, stamp: int, ids: np.ndarray, values: np.ndarray) -> None:
        """One ``QuadRssArray``'s LED ids and flat RSS values."""
        if values.size != 4 * ids.size:
            self.malformed += 1
            return
        self.arrays.append((len(self.epochs), stamp, ids, values.reshape(-1, 4)))
        self.epochs.append(None)

    def add_pose(self, message) -> None:
        position, orientation = message.pose.position, message.pose.orientation
        self.poses.append((_stamp_ns(message), np.array([position.x, position.y, position.z]),
                           np.array([orientation.x, orientation.y, orientation.z, orientation.w])))

    def add_imu(self, message) -> None:
        rate, accel = message.angular_velocity, message.linear_acceleration
        self.imu.append((_stamp_ns(message), np.array([rate.x, rate.y, rate.z]),
                         np.array([accel.x, accel.y, accel.z])))

    def log(self) -> RssLog:
        epochs = [None if entry is None else
                  RssEpoch(entry[0], np.asarray(entry[1], dtype=np.int64),
                           np.asarray(entry[2], dtype=np.float64).reshape(-1, 4))
                  for entry in self.epochs]
        for slot, stamp, ids, rss in self.arrays:
            epochs[slot] = RssEpoch(stamp, ids, rss)
        truth = None
        if self.poses:
            stamps, positions, quaternions = zip(*sorted(self.poses, key=lambda p: p[0]),
                                                 strict=True)
            truth = PoseTrack(np.asarray(stamps, dtype=np.int64),
                              Rotation.from_quat(np.asarray(quaternions)).as_matrix(),
                              np.asarray(positions))
        imu = None
        if self.imu:  # in the bag's order: the IMU validation counts what is out of order
            stamps, rates, accels = zip(*self.imu, strict=True)
            imu = ImuTrack(np.asarray(stamps, dtype=np.int64), np.asarray(rates),
                           np.asarray(accels))
        counts = {Skip.MALFORMED: self.malformed, Skip.UNDECODABLE: self.undecodable,
                  Skip.UNREADABLE: self.unreadable}
        skipped = {reason.value: count for reason, count in counts.items() if count}
        return RssLog(epochs, truth, imu, skipped, self.break_reason)
