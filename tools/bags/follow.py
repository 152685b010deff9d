"""Follow an mcap that is still being written (``qada track --follow``): each RSS message as soon
as its record is whole in the file.

An mcap is a sequence of records (opcode, length, body). :class:`McapFollower` keeps the offset
of the first record it has not read and, at each :meth:`~McapFollower.poll`, reads every record
that is now whole; a record whose bytes are not all written yet (its header or its body runs
past the file's current end) is read at a later poll. Messages written outside chunks are
readable as soon as the writer has flushed them; messages inside a chunk only once the whole
chunk is written, which a writer does when the chunk is full or at a flush (README, "Tracking
live": the chunk's latency). The data end record (or the footer) ends the recording.

A chunk that does not decompress or check is counted (``damaged_chunks``) and passed over, a
message that does not decode counted (``undecodable``); a garbled record header stops the
follower with a :class:`~qada_gtsam.tools.bags.common.BagError`, since no record after it can
be found.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, McapRecord, Message, Schema
from numpy.typing import NDArray

from qada_gtsam.tools.bags import cdr
from qada_gtsam.tools.bags.chunk_walk import DamagedData
from qada_gtsam.tools.bags.common import BagError
from qada_gtsam.tools.bags.salvage import (
    MCAP_MAGIC,
    MCAP_RECORD_HEADER,
    mcap_chunk_records,
    mcap_inflate,
    mcap_parse,
)
from qada_gtsam.tools.bags.topics import IMU_TYPE, RSS_ARRAY_TYPE, RSS_SINGLE_TYPE, typestore

#: Most messages one poll returns (a recording already long is caught up in steps).
MAX_MESSAGES_PER_POLL = 1000


@dataclass(frozen=True)
class RssMessage:
    """One epoch's RSS as read from the recording.

    Attributes
    ----------
    stamp_ns : int
        Header stamp, ns.
    led_ids : ndarray of int64, shape (N,)
    rss : ndarray of float64, shape (4 N,) or (N, 4)
        ``[q1 q2 q3 q4]`` per LED, row-major, in the recording's unit (as the message holds it:
        a wrong size is the streaming tracker's to count).
    """

    stamp_ns: int
    led_ids: NDArray[np.int64]
    rss: NDArray[np.float64]


@dataclass(frozen=True)
class ImuMessage:
    """One IMU sample as read from the recording: header stamp (ns), angular velocity (3,
    rad/s) and linear acceleration (3, m/s^2)."""

    stamp_ns: int
    angular_velocity: NDArray[np.float64]
    linear_acceleration: NDArray[np.float64]


@dataclass
class FollowCounts:
    """What the follower passed over (all zero for a healthy recording)."""

    damaged_chunks: int = 0
    undecodable: int = 0
    other_topics: int = 0
    wrong_type: dict[str, tuple[str, str]] = field(default_factory=dict)  # topic: found, wanted

    def summary(self) -> str:
        """The counts that are not zero, one clause (empty when all are)."""
        parts = [f"{count} {name.replace('_', ' ')}" for name, count in
                 (("damaged_chunks", self.damaged_chunks), ("undecodable", self.undecodable))
                 if count]
        parts += [f"topic {topic!r} carries {msgtype}, not {expected}"
                  for topic, (msgtype, expected) in sorted(self.wrong_type.items())]
        return ", ".join(parts)


class McapFollower:
    """Reads the RSS messages of a growing ``.mcap`` (module docstring).

    Parameters
    ----------
    path : Path
        The mcap file (it may not exist yet: :meth:`poll` returns nothing until it does).
    rss_topic : str
        The ``qada_msgs/QuadRssArray`` or ``QuadRss`` topic. Single-LED ``QuadRss`` messages
        are grouped by stamp: an epoch is complete when a message of a later stamp arrives (or
        at :meth:`flush`), one message's delay.
    imu_topic : str, optional
        A ``sensor_msgs/Imu`` topic to read as well (:class:`ImuMessage`).
    """

    def __init__(self, path: Path, rss_topic: str = "/qada/rss",
                 imu_topic: str | None = None) -> None:
        self.path, self.rss_topic, self.imu_topic = Path(path), rss_topic, imu_topic
        self.offset = 0  # of the first record not read (0: the magic not checked yet)
        self.ended = False  # the data end record was read
        self.counts = FollowCounts()
        self._schemas: dict[int, str] = {}
        self._channels: dict[int, str | None] = {}  # id: the RSS or IMU type, None: not read
        self._handle = None
        self._single: tuple[int, list[int], list[NDArray[np.float64]]] | None = None
        self._deserialize = typestore(2).deserialize_cdr

    def close(self) -> None:
        """Close the file."""
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def size(self) -> int:
        """The file's current size, bytes (0 before it exists)."""
        try:
            return os.stat(self.path).st_size
        except FileNotFoundError:
            return 0

    def poll(self) -> list[RssMessage | ImuMessage]:
        """The RSS (and IMU) messages whose records became whole since the last poll, in file
        order.

        Raises
        ------
        BagError
            The file is no mcap, or a record header is garbled.
        """
        if self.ended or self.size() <= self.offset:
            return []
        if self._handle is None:
            self._handle = self.path.open("rb")
        if self.offset == 0:
            magic = self._read(0, len(MCAP_MAGIC))
            if len(magic) < len(MCAP_MAGIC):
                return []
            if magic != MCAP_MAGIC:
                raise BagError(f"{self.path} is not an mcap file (its first bytes are not the "
                               "mcap magic): --follow reads .mcap recordings")
            self.offset = len(MCAP_MAGIC)
        out: list[RssMessage | ImuMessage] = []
        while not self.ended:
            head = self._read(self.offset, MCAP_RECORD_HEADER)
            if len(head) < MCAP_RECORD_HEADER:
                break
            length = int.from_bytes(head[1:], "little")
            if length > 1 << 40:
                raise BagError(f"{self.path}: a garbled record header at byte {self.offset} "
                               f"(a length of {length} bytes): no record after it can be found")
            body = self._read(self.offset + MCAP_RECORD_HEADER, length)
            if len(body) < length:
                break  # not all written yet
            self.offset += MCAP_RECORD_HEADER + length
            out += self._record(head[0], body)
            if len(out) >= MAX_MESSAGES_PER_POLL:
                break
        return out

    def flush(self) -> list[RssMessage]:
        """The epoch of single-LED messages still being grouped (the end of the stream)."""
        if self._single is None:
            return []
        stamp, ids, rss = self._single
        self._single = None
        return [RssMessage(stamp, np.asarray(ids, dtype=np.int64),
                           np.asarray(rss, dtype=np.float64).reshape(-1, 4))]

    def _read(self, offset: int, size: int) -> bytes:
        self._handle.seek(offset)
        return self._handle.read(size)

    def _record(self, opcode: int, body: bytes) -> list[RssMessage | ImuMessage]:
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            self.ended = True
            return []
        try:
            record = mcap_parse(opcode, body)
            if isinstance(record, Chunk):
                return list(self._records(mcap_chunk_records(mcap_inflate(record))))
        except DamagedData:
            if opcode == Opcode.MESSAGE:
                self.counts.undecodable += 1
            else:
                self.counts.damaged_chunks += opcode == Opcode.CHUNK
            return []
        return list(self._records(iter([record])))

    def _records(self, records: Iterator[McapRecord | None]
                 ) -> Iterator[RssMessage | ImuMessage]:
        for record in records:
            if isinstance(record, Schema):
                self._schemas[record.id] = record.name
            elif isinstance(record, Channel):
                self._channel(record)
            elif isinstance(record, Message):
                yield from self._message(record)

    def _channel(self, channel: Channel) -> None:
        if channel.topic == self.rss_topic:
            wanted = (RSS_ARRAY_TYPE, RSS_SINGLE_TYPE)
        elif self.imu_topic is not None and channel.topic == self.imu_topic:
            wanted = (IMU_TYPE,)
        else:
            self._channels[channel.id] = None
            return
        msgtype = self._schemas.get(channel.schema_id, "")
        if msgtype not in wanted:
            self.counts.wrong_type[channel.topic] = (msgtype or "no known type",
                                                     " or ".join(wanted))
            self._channels[channel.id] = None
            return
        self._channels[channel.id] = msgtype

    def _message(self, message: Message) -> Iterator[RssMessage | ImuMessage]:
        msgtype = self._channels.get(message.channel_id)
        if msgtype is None:
            self.counts.other_topics += 1
            return
        if msgtype == IMU_TYPE:
            sample = cdr.imu(message.data)
            if sample is None:
                self.counts.undecodable += 1
                return
            yield ImuMessage(*sample)
            return
        if msgtype == RSS_ARRAY_TYPE and (parsed := cdr.quad_rss_array(message.data)):
            yield RssMessage(*parsed)
            return
        try:
            decoded = self._deserialize(message.data, msgtype)
        except Exception:  # rosbags raises many types on garbage: count it, go on
            self.counts.undecodable += 1
            return
        stamp = int(decoded.header.stamp.sec) * 1_000_000_000 + int(decoded.header.stamp.nanosec)
        if msgtype == RSS_ARRAY_TYPE:
            yield RssMessage(stamp, np.asarray(decoded.led_ids, dtype=np.int64),
                             np.asarray(decoded.rss, dtype=np.float64))
            return
        if self._single is not None and self._single[0] != stamp:
            yield from self.flush()
        if self._single is None:
            self._single = (stamp, [], [])
        self._single[1].append(int(decoded.led_id))
        self._single[2].append(np.asarray(decoded.rss, dtype=np.float64))
