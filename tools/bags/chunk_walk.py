"""The walk over a chunked bag's records that the damaged-bag readers share
(:mod:`~qada_gtsam.tools.bags.salvage` for mcap, :mod:`~qada_gtsam.tools.bags.salvage_ros1` for
ROS 1; the reading is described there): a chunk's guarded decompression, the bookkeeping of
chunks read, damaged and skipped, and what a walk recovered (:class:`Salvage`)."""

from __future__ import annotations

import mmap
import zlib
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from qada_gtsam.rss_log import RssLog
from qada_gtsam.tools.bags.reader import (
    DECOMPRESSION_ERRORS,
    Collector,
    collect_messages,
    fast_decoders,
    one_line,
    zstd,
)
from qada_gtsam.tools.bags.topics import (
    IMU_TYPE,
    POSE_TYPE,
    RSS_ARRAY_TYPE,
    RSS_SINGLE_TYPE,
    Topics,
    typestore,
)


class DamagedData(Exception):
    """Data that cannot be used: a chunk that does not decompress or check, a garbled record."""


def checked_decompress(compression: str, decompress: Callable[[bytes], bytes], data: bytes, size: int,
             crc: int = 0) -> bytes:
    """``decompress(data)`` checked against the declared size and CRC (0: none written).

    Raises
    ------
    DamagedData
        Data the decompressor rejects, or a size or CRC mismatch.
    """
    try:
        raw = decompress(data)
    except DECOMPRESSION_ERRORS as error:
        raise DamagedData(f"{compression} data corrupt ({one_line(error)})") from None
    if len(raw) != size:
        raise DamagedData(f"{len(raw)} bytes where the chunk declares {size}")
    if crc and zlib.crc32(raw) != crc:
        raise DamagedData("CRC mismatch")
    return raw


@dataclass
class ChunkState:
    """The chunk read last, while its index records follow it."""

    offset: int
    damaged: bool
    taken: int = 0  # messages of the wanted topics taken from it
    indexed: int | None = None  # messages of wanted (or unknown) channels its index records list
    index_damaged: bool = False  # one of its index records is garbled: its count is unknown


class ChunkWalk(ABC):
    """The walk over a chunked file's records and its bookkeeping; a format's subclass sets
    ``start``, ``end``, ``complete`` and ``index_chunks`` and implements :meth:`_scan` and
    :meth:`_listed`."""

    start = end = 0
    complete = False  # the file has its end (mcap: the closing magic; ROS 1: its index)
    index_chunks: list[int]  # chunk offsets the file's index lists (sorted), for resuming

    def __init__(self, data: mmap.mmap, topics: Topics, ros2: bool) -> None:
        self.data, self.size, self.topics, self.ros2 = data, len(data), topics, ros2
        self.wanted = topics.read()
        self.types = {topics.ground_truth: (POSE_TYPE,), topics.imu: (IMU_TYPE,),
                      topics.rss: (RSS_ARRAY_TYPE, RSS_SINGLE_TYPE)}  # what each topic carries
        self.wrong_types: dict[str, str] = {}
        store = typestore(2 if ros2 else 1)
        self.deserialize = store.deserialize_cdr if ros2 else store.deserialize_ros1
        self.per_message = False  # each message zstd-compressed (a rosbag2 compression mode)
        self.channels: dict[int, tuple[str, str]] = {}
        self.collector = Collector()
        self.decoders: dict[str, Callable[[Collector, bytes], bool]] = {}
        self.state: ChunkState | None = None
        self.visited: set[int] = set()
        self.good_chunks: list[int] = []  # wanted messages per intact chunk (for estimates)
        self.damage: list[tuple[int, str]] = []  # (offset, reason) of each damaged chunk
        self.lost = 0  # counted from index records
        self.unindexed = 0  # damaged chunks without index records (estimated)
        self.orphans = 0  # messages of channels whose definition was lost
        self.taken = 0
        self.breaks: list[tuple[int, str, bool]] = []  # where, why, and whether reading resumed
        self.skipped: list[tuple[int, int]] = []  # byte ranges passed over after a break
        self.stopped = False  # a break that nothing resumed after (no index)
        self.tail_bytes = 0  # the bytes after that break

    def run(self) -> None:
        """Walk the file, resuming after breaks where the index allows, then count what the
        breaks skipped."""
        position: int | None = self.start
        while position is not None:
            broken = self._scan(position)
            self._close_chunk()
            position = None
            if broken is None:
                break
            where, why = broken
            later = [offset for offset in self.index_chunks if offset > where]
            if later:
                position = later[0]
                self.skipped.append((where, position))
            elif self.index_chunks:  # nothing listed after it: the index counts what it held
                self.skipped.append((where, self.end))
            else:
                self.stopped, self.tail_bytes = True, self.end - where
            self.breaks.append((where, why, bool(later)))
        for offset in self.index_chunks:
            if offset not in self.visited and any(a <= offset < b for a, b in self.skipped):
                self.damage.append((offset, "skipped after a damaged record"))
                self.state = ChunkState(offset, damaged=True, indexed=self._listed(offset))
                self._close_chunk()

    @abstractmethod
    def _scan(self, position: int) -> tuple[int, str] | None:
        """Read records from ``position`` to ``end``: where and why reading broke off, or
        ``None`` when it reached the end."""

    @abstractmethod
    def _listed(self, offset: int) -> int | None:
        """The messages of wanted (or unknown) channels the index lists in the chunk at
        ``offset`` (``None`` when it cannot tell)."""

    def _begin_chunk(self, offset: int) -> None:
        self._close_chunk()
        self.visited.add(offset)
        self.state = ChunkState(offset, damaged=False)

    def _damaged(self, offset: int, reason: str) -> None:
        self.visited.add(offset)
        if self.state is None or self.state.offset != offset:
            self._close_chunk()
            self.state = ChunkState(offset, damaged=True)
        self.state.damaged = True
        self.damage.append((offset, reason))

    def _indexed(self, channel_id: int, count: int) -> None:
        """An index record after the current chunk: ``count`` messages of a channel."""
        if self.state is not None and self._counted(channel_id):
            self.state.indexed = (self.state.indexed or 0) + count

    def _index_damaged(self) -> None:
        """A garbled index record after the current chunk."""
        if self.state is not None:
            self.state.index_damaged = True

    def _counted(self, channel_id: int) -> bool:
        """Whether the messages of a channel count as lost with their chunk."""
        channel = self.channels.get(channel_id)
        return channel is None or channel[0] in self.wanted

    def _close_chunk(self) -> None:
        state, self.state = self.state, None
        if state is None:
            return
        if not state.damaged:
            self.good_chunks.append(state.taken)
        elif state.indexed is None or state.index_damaged:
            self.unindexed += 1
            self.lost -= state.taken  # taken before the damage: the estimate is the whole chunk
        else:
            self.lost += max(state.indexed - state.taken, 0)

    def _channel(self, channel_id: int, topic: str, msgtype: str) -> None:
        self.channels[channel_id] = (topic, msgtype)
        if topic == self.topics.rss:
            self.decoders = fast_decoders(self.ros2, self.topics, msgtype)

    def _message(self, channel_id: int, raw: bytes) -> None:
        channel = self.channels.get(channel_id)
        if channel is None:
            self.orphans += 1
            return
        topic, msgtype = channel
        if topic not in self.wanted:
            return
        self.taken += 1
        if self.state is not None:
            self.state.taken += 1
        if msgtype not in self.types[topic]:  # a wrong topic, or a garbled definition
            self.wrong_types[topic] = msgtype
            self.collector.undecodable += 1
            return
        if self.per_message:
            try:
                raw = zstd.decompress(raw)
            except DECOMPRESSION_ERRORS:
                self.collector.undecodable += 1
                return
        collect_messages(self.collector, self.deserialize, self.topics, topic, msgtype, raw,
                 self.decoders)

    def report(self, expected: int | None) -> tuple[int, bool, str]:
        """Messages lost, whether that is an estimate, and what was damaged (one clause).

        A damaged chunk counts as its index records list, or as the intact chunks' mean when
        they are missing or garbled; the part after a break that nothing resumed after counts
        in proportion to its bytes, at least one chunk's worth when the file is cut off.
        ``expected`` (the messages of the three topics the bag's index or metadata lists) makes
        the count those not taken, unless that is less than the count above (a damaged index).
        """
        per_chunk = (sum(self.good_chunks) / len(self.good_chunks)) if self.good_chunks else 1.0
        estimate = self.unindexed * per_chunk
        if self.stopped:
            scanned = max(self.end - self.start - self.tail_bytes, 1)
            estimate += max(0.0 if self.complete else per_chunk,
                            self.taken / scanned * self.tail_bytes)
        lost = self.lost + self.orphans + max(round(estimate), 1 if self.stopped else 0)
        estimated = bool(self.unindexed or self.stopped)
        if expected is not None and expected - self.taken >= lost:  # else a damaged index's
            lost, estimated = expected - self.taken, False
        parts = []
        if self.damage:
            chunks = len(set(self.index_chunks) | self.visited)
            offset, reason = self.damage[0]
            others = ", the others read" if chunks > len(self.damage) else ""
            parts.append(f"{len(self.damage)} of {chunks} chunks damaged (the first at byte "
                         f"{offset}: {reason}){others}")
        for where, why, resumed in self.breaks:
            parts.append(f"a damaged record at byte {where} of {self.size} ({why})"
                         + (", read on from the next chunk" if resumed else ""))
        if self.orphans:
            parts.append(f"{self.orphans} messages of channels whose definition was lost")
        for topic, msgtype in sorted(self.wrong_types.items()):
            parts.append(f"topic {topic!r} carries {msgtype or 'an unknown type'}, not "
                         f"{' or '.join(self.types[topic])}")
        if self.stopped and not self.complete:
            parts.append("what was recorded after the cut is not in the file")
        return max(lost, 0), estimated, "; ".join(parts)


@dataclass(frozen=True)
class Salvage:
    """What a chunk by chunk reading recovered: the log (``None`` when no epoch could be read)
    and what was damaged (for the error message when there is no log)."""

    log: RssLog | None
    damage: str


def salvage_walk(walk: ChunkWalk, expected: int | None, prefix: str = "") -> Salvage:
    """Run ``walk`` and turn what it found into a :class:`Salvage`."""
    walk.run()
    lost, estimated, damage = walk.report(expected)
    damage = "; ".join(part for part in (prefix, damage) if part)
    collector = walk.collector
    if not collector.epoch_count:
        return Salvage(None, damage or "no damage found")
    collector.unreadable = lost
    if lost or damage:
        amount = (f"about {lost} messages lost (estimated from the intact chunks)" if estimated
                  else f"{lost} messages lost" if lost else "no message lost")
        collector.break_reason = f"{damage or 'messages missing'}: {amount}"
    return Salvage(collector.log(), damage)


def salvage_mapped(file: Path, magic: bytes, walk: Callable[[mmap.mmap], ChunkWalk],
            expected: int | None, prefix: str = "") -> Salvage | None:
    """:func:`salvage_walk` of ``walk`` over ``file`` mapped in memory, if it starts with ``magic``
    (else ``None``, or the ``prefix``'s damage when there is one)."""
    if file.stat().st_size < len(magic):
        return Salvage(None, prefix) if prefix else None
    with file.open("rb") as handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as data:
        if data[:len(magic)] != magic:
            return Salvage(None, prefix) if prefix else None
        return salvage_walk(walk(data), expected, prefix)


