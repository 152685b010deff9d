"""Read a ROS 1 ``.bag``, a ROS 2 bag (folder, ``.db3`` or ``.mcap``) into an
:class:`~qada_gtsam.rss_log.RssLog`.

rosbags' ``AnyReader`` opens every format. A bag without embedded message definitions (ROS 2
before Iron) is decoded with the standard types plus ``qada_msgs``; so is a bag in which only some
types are embedded. ``QuadRssArray`` messages are one epoch each; single-LED ``QuadRss`` messages
are grouped into epochs by header stamp. Epochs keep the bag's order, so that the validation in
:func:`~qada_gtsam.rss_log.log_epochs` sees (and counts) duplicate or non-monotonic stamps.

Where rosbags stops at damage, cannot open a file (no index: a recording cut off) or reads no
epoch, an mcap or ROS 1 file is read chunk by chunk instead (:mod:`~qada_gtsam.tools.bags.salvage`):
past its damaged chunks, their messages counted.
"""

from __future__ import annotations

import sqlite3
import struct
from array import array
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

from qada_gtsam.rss_log import ImuTrack, PoseTrack, RssEpoch, RssEpochs, RssLog, Skip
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

try:
    from compression import zstd  # Python 3.14
except ImportError:
    from backports import zstd  # what rosbags decompresses zstd with before 3.14

#: What the decompressors of a bag's chunks, messages or files raise on damaged data: zstd's
#: ``ZstdError`` (mcap chunks, rosbag2 message and file compression), lz4.frame's
#: ``RuntimeError`` (mcap and ROS 1 chunks), bz2's ``OSError`` (invalid data) and
#: ``ValueError`` (data ending early; ROS 1 chunks), and ``MemoryError`` when a damaged frame
#: header declares an absurd size.
DECOMPRESSION_ERRORS = (zstd.ZstdError, RuntimeError, OSError, ValueError, MemoryError)

#: What a truncated or corrupt bag raises inside rosbags and its storage back-ends (apsw is the
#: SQLite binding of rosbags' sqlite3 storage; ``ValueError``, ``OverflowError`` and
#: ``MemoryError`` come from garbage lengths in a bit-flipped record). Caught only around calls
#: into rosbags, so that the broad types cannot hide an error of this module.
_READ_ERRORS = (AnyReaderError, Ros1ReaderError, Ros2ReaderError, TypesysError, SerdeError,
                sqlite3.Error, apsw.Error, struct.error, EOFError, KeyError, IndexError,
                AssertionError, UnicodeDecodeError, OverflowError, *DECOMPRESSION_ERRORS)


def one_line(error: BaseException | str, limit: int = 200) -> str:
    """An error's text on one line (whitespace runs collapsed), at most ``limit`` characters,
    or its type's name when it has no text: quoted in a one-line message."""
    text = " ".join(str(error).split()) or (
        type(error).__name__ if isinstance(error, BaseException) else "")
    return text if len(text) <= limit else text[:limit - 3] + "..."


def read_bag(path: str | Path, topics: Topics = DEFAULT_TOPICS,
             progress: Callable[[int, int], None] | None = None) -> RssLog:
    """Read the RSS (and ground truth and IMU, when present) of a bag.

    Parameters
    ----------
    path : str or Path
        A ROS 1 ``.bag`` file, a ROS 2 bag folder, or a single ``.db3`` / ``.mcap`` file.
    topics : Topics
        Topic names (defaults ``/qada/rss``, ``/ground_truth/pose``, ``/imu``); a ``None``
        ground-truth or IMU topic is not read.
    progress : callable, optional
        Called as ``progress(messages_read, messages_total)``.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    BagError
        A missing RSS topic (the message lists the bag's topics), a topic of the wrong type, or a
        truncated or corrupt bag of which no epoch can be read (one line: what was damaged).

    Notes
    -----
    A damaged bag gives the epochs that could be read: its ``skipped`` counts the messages lost
    (``unreadable_messages``; exact where an index or the metadata lists them, else estimated and
    said so) and ``broken_off`` says what was damaged.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no bag at {path}")
    ros_version = 1 if path.suffix == ".bag" else 2
    expected: int | None = None
    partial: RssLog | None = None
    from qada_gtsam.tools.bags.salvage import read_mcap_chunks
    from qada_gtsam.tools.bags.salvage_ros1 import read_ros1_chunks, ros1_listed_messages

    # rosbags counts a ROS 1 bag's messages by the index records after each chunk; the chunk
    # infos of its index count them on their own, and a damaged index record shows as fewer
    listed = ros1_listed_messages(path, topics) if ros_version == 1 else None
    reader = AnyReader([path], default_typestore=typestore(ros_version))
    try:
        reader.open()
    except _READ_ERRORS as failure:  # no index, or a damaged one: nothing read yet
        error: Exception | None = failure
    else:
        try:
            try:
                _register_missing_types(reader, ros_version)
            except _READ_ERRORS as failure:  # embedded definitions that do not register
                error = failure
            else:
                expected, partial, error = _read(reader, path, topics, progress, listed)
        finally:
            reader.close()
    if error is None and partial is not None and partial.epochs:
        return partial
    # rosbags stopped at damage, could not open the file, read fewer messages than the index
    # lists, or found no epoch (a damaged index can hide them): read mcap and ROS 1 files
    # chunk by chunk, past their damaged chunks
    salvage = (read_ros1_chunks if ros_version == 1 else read_mcap_chunks)(path, topics, expected)
    if salvage is not None and salvage.log is not None and (
            partial is None or len(salvage.log) >= len(partial)):
        return salvage.log
    if partial is not None:
        return partial
    damage = (f" Read chunk by chunk: {salvage.damage}; no RSS epoch in what could be read."
              if salvage is not None else "")
    raise BagError(f"cannot read the bag {path}: {one_line(error).rstrip('.')}.{damage} It may "
                   "be truncated or corrupt (a recording that was cut off, a damaged file): "
                   "repair it (`rosbag reindex` for ROS 1, `mcap recover` for mcap) or re-record "
                   "it, or check that it is a ROS 1 .bag, a ROS 2 folder, .db3 or .mcap") from None


def _register_missing_types(reader: AnyReader, ros_version: int) -> None:
    """Add the standard and ``qada_msgs`` types (with their dependencies) a bag did not embed."""
    lacking = {name: fields for name, fields in typestore(ros_version).fielddefs.items()
               if name not in reader.typestore.fielddefs}
    if any(connection.msgtype in lacking for connection in reader.connections):
        reader.typestore.register(lacking)


def _read(reader: AnyReader, path: Path, topics: Topics,
          progress: Callable[[int, int], None] | None, listed: int | None = None
          ) -> tuple[int, RssLog | None, Exception | None]:
    """The messages of the three topics in the bag's index (at least ``listed``, another count
    of them), the log read, and the error reading broke off with (``None`` when it read them
    all; the log is ``None`` when it broke off before the first epoch, else the epochs before the
    break with the rest counted as unreadable)."""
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
    selected = [c for c in reader.connections if c.topic in topics.read()]
    if any(c.msgtype not in reader.typestore.fielddefs for c in selected):
        unknown = sorted({c.msgtype for c in selected} - set(reader.typestore.fielddefs))
        raise BagError(f"the bag {path} has no definition of {unknown} and they are not standard "
                       "types: record with message definitions")
    total = max(sum(c.msgcount for c in selected), listed or 0)
    collector = Collector()
    count = 0
    fast = fast_decoders(reader.is2, topics, rss_type)
    messages = reader.messages(connections=selected)
    while True:
        try:  # only rosbags' reading: an error of the decoding below is no damaged bag
            item = next(messages, None)
        except _READ_ERRORS as error:
            if not collector.epoch_count:
                return total, None, error
            collector.unreadable = max(total - count, 1)  # a partial log: the rest is counted
            collector.break_reason = (f"reading broke off ({one_line(error)}): "
                                      f"{collector.unreadable} messages after it not read")
            return total, collector.log(), error
        if item is None:
            if count >= total:
                return total, collector.log(), None
            # fewer than the index lists, without an error: a damaged index (a chunk's time
            # range, say) made the reader pass messages over; they are counted as unreadable
            error = BagError(f"its index lists {total} messages of the topics read, "
                             f"{count} could be read")
            if not collector.epoch_count:
                return total, None, error
            collector.unreadable = total - count
            collector.break_reason = (f"the bag's index lists {total} messages of these topics "
                                      f"but {count} could be read (a damaged index or data): "
                                      f"{collector.unreadable} not read")
            return total, collector.log(), error
        connection, _, raw = item
        count += 1
        collect_messages(collector, reader.deserialize, topics, connection.topic, connection.msgtype,
                 raw, fast)
        if progress and (count % 500 == 0 or count == total):
            progress(count, total)


def fast_decoders(ros2: bool, topics: Topics, rss_type: str
                   ) -> dict[str, Callable[[Collector, bytes], bool]]:
    """Direct CDR decoders by topic for a ROS 2 bag (:mod:`~qada_gtsam.tools.bags.cdr`); each
    returns whether it decoded the message (else the reader deserializes it generically)."""
    if not ros2:
        return {}

    def rss(collector: Collector, raw: bytes) -> bool:
        parsed = cdr.quad_rss_array(raw)
        if parsed is not None:
            collector.add_rss_values(*parsed)
        return parsed is not None

    def pose(collector: Collector, raw: bytes) -> bool:
        parsed = cdr.pose_stamped(raw)
        if parsed is not None:
            collector.add_pose_values(parsed[0], parsed[1][:3], parsed[1][3:])
        return parsed is not None

    def imu(collector: Collector, raw: bytes) -> bool:
        parsed = cdr.imu(raw)
        if parsed is not None:
            collector.add_imu_values(*parsed)
        return parsed is not None

    decoders = {topic: decoder for topic, decoder in ((topics.ground_truth, pose), (topics.imu, imu))
                if topic is not None}
    if rss_type == RSS_ARRAY_TYPE:
        decoders[topics.rss] = rss
    return decoders


def collect_messages(collector: Collector, deserialize: Callable[[bytes, str], object], topics: Topics,
             topic: str, msgtype: str, raw: bytes,
             decoders: dict[str, Callable[[Collector, bytes], bool]]) -> None:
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


class Collector:
    """Accumulates decoded messages into the arrays of an :class:`RssLog`.

    Rows go into growing flat buffers (``array.array``), never an object per message: an hour
    with its IMU is 180 000 RSS, 180 000 pose and 720 000 IMU messages.
    """

    def __init__(self) -> None:
        self.stamps = array("q")  # per QuadRssArray epoch
        self.counts = array("q")
        self.ids = array("q")  # their rows
        self.values = array("d")  # 4 per row
        # single-LED QuadRss messages grouped by stamp: stamp -> (epoch slot, ids, quad-tuples)
        self.singles: dict[int, tuple[int, list[int], list[np.ndarray]]] = {}
        self.malformed = 0
        self.undecodable = 0
        self.unreadable = 0
        self.break_reason = ""
        self.pose_stamps, self.pose_values = array("q"), array("d")  # x y z qx qy qz qw
        self.imu_stamps, self.imu_values = array("q"), array("d")  # rate xyz, acceleration xyz

    @property
    def epoch_count(self) -> int:
        """Epochs collected so far."""
        return len(self.stamps) + len(self.singles)

    def add_rss(self, message, single: bool) -> None:
        stamp = _stamp_ns(message)
        if single:
            values = np.asarray(message.rss, dtype=np.float64)
            if values.size != 4:
                self.malformed += 1
                return
            if stamp not in self.singles:
                self.singles[stamp] = (self.epoch_count, [], [])
            _, ids, rss = self.singles[stamp]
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
        self.stamps.append(stamp)
        self.counts.append(ids.size)
        self.ids.frombytes(np.ascontiguousarray(ids, dtype=np.int64).tobytes())
        self.values.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())

    def add_pose_values(self, stamp: int, position: np.ndarray, quaternion: np.ndarray) -> None:
        """One pose: position (3,), m, and quaternion ``[x y z w]`` (4,)."""
        self.pose_stamps.append(stamp)
        self.pose_values.frombytes(np.concatenate([position, quaternion]).astype(np.float64)
                                   .tobytes())

    def add_imu_values(self, stamp: int, rate: np.ndarray, acceleration: np.ndarray) -> None:
        """One IMU sample: angular velocity (3,), rad/s, and linear acceleration (3,), m/s^2."""
        self.imu_stamps.append(stamp)
        self.imu_values.frombytes(np.concatenate([rate, acceleration]).astype(np.float64)
                                  .tobytes())

    def add_pose(self, message) -> None:
        position, orientation = message.pose.position, message.pose.orientation
        self.add_pose_values(_stamp_ns(message), np.array([position.x, position.y, position.z]),
                             np.array([orientation.x, orientation.y, orientation.z,
                                       orientation.w]))

    def add_imu(self, message) -> None:
        rate, accel = message.angular_velocity, message.linear_acceleration
        self.add_imu_values(_stamp_ns(message), np.array([rate.x, rate.y, rate.z]),
                            np.array([accel.x, accel.y, accel.z]))

    def _epochs(self) -> RssEpochs:
        arrays = RssEpochs(np.frombuffer(self.stamps, np.int64),
                           np.concatenate([[0], np.cumsum(np.frombuffer(self.counts, np.int64))]
                                          ).astype(np.int64),
                           np.frombuffer(self.ids, np.int64),
                           np.frombuffer(self.values, np.float64).reshape(-1, 4))
        if not self.singles:
            return arrays
        # grouped single-LED epochs at their slots, QuadRssArray epochs in the others
        merged: list[RssEpoch | None] = [None] * self.epoch_count
        for stamp, (slot, ids, rss) in self.singles.items():
            merged[slot] = RssEpoch(stamp, np.asarray(ids, dtype=np.int64),
                                    np.asarray(rss, dtype=np.float64).reshape(-1, 4))
        free = (slot for slot, entry in enumerate(merged) if entry is None)
        for epoch, slot in zip(arrays, free, strict=False):
            merged[slot] = epoch
        return RssEpochs.of(merged)

    def log(self) -> RssLog:
        """The log collected: its RSS columns are the buffers' memory (no copy), so this is the
        collection's last call."""
        truth = None
        if self.pose_stamps:
            stamps = np.frombuffer(self.pose_stamps, np.int64)
            order = np.argsort(stamps, kind="stable")
            values = np.frombuffer(self.pose_values, np.float64).reshape(-1, 7)[order]
            truth = PoseTrack(stamps[order], Rotation.from_quat(values[:, 3:]).as_matrix(),
                              values[:, :3].copy())
        imu = None
        if self.imu_stamps:  # in the bag's order: the IMU validation counts what is out of order
            values = np.frombuffer(self.imu_values, np.float64).reshape(-1, 6)
            imu = ImuTrack(np.frombuffer(self.imu_stamps, np.int64).copy(), values[:, :3].copy(),
                           values[:, 3:].copy())
        counts = {Skip.MALFORMED: self.malformed, Skip.UNDECODABLE: self.undecodable,
                  Skip.UNREADABLE: self.unreadable}
        skipped = {reason.value: count for reason, count in counts.items() if count}
        return RssLog(self._epochs(), truth, imu, skipped, self.break_reason)
