"""Chunk by chunk reading of a damaged bag: what rosbags' readers cannot open, stop at, or pass
over.

rosbags' readers end at the first damaged chunk (their message iterator ends with the error),
cannot open a file without its index (a recording cut off by a battery or a crash), and trust the
index they open (a damaged one makes them pass messages over). The readers here walk a file's
records in order, each record parsed from its own bytes (a garbled record cannot shift the ones
after it), and decompress every chunk in one guarded call. A chunk whose data do not decompress,
whose size or CRC does not match, or whose records do not parse is *damaged*: the messages before
the damage in it are kept, the others are counted as lost from the index records that follow the
chunk (uncompressed, outside the damage), and reading goes on with the next chunk. A damaged
record header (a flipped length) stops the walk; it resumes at the next chunk the file's index
lists (an mcap summary whose CRC checks, a ROS 1 bag's chunk infos) and the chunks skipped are
counted from that index; without an index (a cut-off file) what follows is estimated.

- mcap: :func:`read_mcap_chunks`, records read with the ``mcap`` package's record types; a ROS 2
  folder's metadata says whether each message, or the whole file, is zstd-compressed.
- ROS 1 (bag format 2.0): :func:`read_ros1_chunks`.
"""

from __future__ import annotations

import bz2
import mmap
import struct
import zlib
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from tempfile import TemporaryDirectory

import lz4.frame
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, McapRecord, Message, MessageIndex, Schema
from rosbags.typesys.msg import normalize_msgtype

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

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS1_MAGIC = b"#ROSBAG V2.0\n"
#: An mcap record's opcode (1 byte) and length (8 bytes).
MCAP_RECORD_HEADER = 9
#: An mcap footer record: header, summary start, summary offset start, summary CRC.
MCAP_FOOTER_SIZE = MCAP_RECORD_HEADER + 8 + 8 + 4
#: What an mcap record type's ``read`` raises on a garbled body (read from the body's own bytes:
#: a short read is ``EndOfFile``, a short integer ``struct.error``).
MCAP_RECORD_ERRORS = (McapError, struct.error, UnicodeDecodeError, ValueError, OverflowError,
                      MemoryError)
_MCAP_OPCODES = frozenset(Opcode)


class DamagedData(Exception):
    """Data that cannot be used: a chunk that does not decompress or check, a garbled record."""


def _checked(compression: str, decompress: Callable[[bytes], bytes], data: bytes, size: int,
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
class _ChunkState:
    """The chunk read last, while its index records follow it."""

    offset: int
    damaged: bool
    taken: int = 0  # messages of the wanted topics taken from it
    indexed: int | None = None  # messages of wanted (or unknown) channels its index records list
    index_damaged: bool = False  # one of its index records is garbled: its count is unknown


class _ChunkWalk(ABC):
    """The walk over a chunked file's records and its bookkeeping; a format's subclass sets
    ``start``, ``end``, ``complete`` and ``index_chunks`` and implements :meth:`_scan` and
    :meth:`_listed`."""

    start = end = 0
    complete = False  # the file has its end (mcap: the closing magic; ROS 1: its index)
    index_chunks: list[int]  # chunk offsets the file's index lists (sorted), for resuming

    def __init__(self, data: mmap.mmap, topics: Topics, ros2: bool) -> None:
        self.data, self.size, self.topics, self.ros2 = data, len(data), topics, ros2
        self.wanted = {topics.rss, topics.ground_truth, topics.imu}
        self.types = {topics.ground_truth: (POSE_TYPE,), topics.imu: (IMU_TYPE,),
                      topics.rss: (RSS_ARRAY_TYPE, RSS_SINGLE_TYPE)}  # what each topic carries
        self.wrong_types: dict[str, str] = {}
        store = typestore(2 if ros2 else 1)
        self.deserialize = store.deserialize_cdr if ros2 else store.deserialize_ros1
        self.per_message = False  # each message zstd-compressed (a rosbag2 compression mode)
        self.channels: dict[int, tuple[str, str]] = {}
        self.collector = Collector()
        self.decoders: dict[str, Callable[[Collector, bytes], bool]] = {}
        self.state: _ChunkState | None = None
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
                self.state = _ChunkState(offset, damaged=True, indexed=self._listed(offset))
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
        self.state = _ChunkState(offset, damaged=False)

    def _damaged(self, offset: int, reason: str) -> None:
        self.visited.add(offset)
        if self.state is None or self.state.offset != offset:
            self._close_chunk()
            self.state = _ChunkState(offset, damaged=True)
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


def _mcap_split(data: bytes | mmap.mmap, position: int, end: int) -> tuple[int, int, int]:
    """Opcode, body start and body end of the mcap record at ``position``.

    Raises
    ------
    DamagedData
        The header is incomplete or the declared length runs past ``end``.
    """
    if end - position < MCAP_RECORD_HEADER:
        raise DamagedData("an incomplete record header")
    opcode = data[position]
    (length,) = struct.unpack_from("<Q", data, position + 1)
    body = position + MCAP_RECORD_HEADER
    if length > end - body:
        raise DamagedData(f"a record of {length} bytes where {end - body} remain")
    return opcode, body, body + length


def _mcap_parse(opcode: int, body: bytes) -> McapRecord | None:
    """The mcap record of ``opcode`` read from ``body`` (``None`` for types not needed here).

    Raises
    ------
    DamagedData
        The body does not parse as its type.
    """
    stream = ReadDataStream(BytesIO(body))
    try:
        if opcode == Opcode.MESSAGE:
            if len(body) < 22:
                raise DamagedData(f"a message record of {len(body)} bytes")
            return Message.read(stream, len(body))
        read = {Opcode.CHUNK: Chunk.read, Opcode.CHANNEL: Channel.read, Opcode.SCHEMA: Schema.read,
                Opcode.MESSAGE_INDEX: MessageIndex.read,
                Opcode.CHUNK_INDEX: ChunkIndex.read}.get(opcode)
        return None if read is None else read(stream)
    except MCAP_RECORD_ERRORS as error:
        name = Opcode(opcode).name.lower().replace("_", " ")
        raise DamagedData(f"a garbled {name} record ({one_line(error)})") from None


def _mcap_inflate(chunk: Chunk) -> bytes:
    """The records of an mcap chunk, decompressed and checked against its size and CRC."""
    decompress = {"": bytes, "zstd": zstd.decompress, "lz4": lz4.frame.decompress}.get(
        chunk.compression)
    if decompress is None:
        raise DamagedData(f"unknown chunk compression {chunk.compression!r}")
    return _checked(chunk.compression, decompress, chunk.data, chunk.uncompressed_size,
                    chunk.uncompressed_crc)


def _mcap_chunk_records(raw: bytes) -> Iterator[McapRecord]:
    """The schema, channel and message records of an mcap chunk's decompressed bytes; raises
    :class:`DamagedData` at the first that does not parse (those before it are yielded)."""
    position = 0
    while position < len(raw):
        opcode, body, position = _mcap_split(raw, position, len(raw))
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            yield _mcap_parse(opcode, raw[body:position])


@dataclass
class _McapSummary:
    """What an mcap's summary section lists (its CRC checked)."""

    schemas: dict[int, str]
    channels: dict[int, tuple[str, int]]
    chunks: dict[int, dict[int, int]]  # chunk start offset: {channel id: message index offset}


def _mcap_summary(data: mmap.mmap) -> _McapSummary | None:
    """The summary section of a complete mcap, when its CRC is written and matches."""
    size, magic = len(data), len(MCAP_MAGIC)
    footer = size - magic - MCAP_FOOTER_SIZE
    if footer < magic or data[size - magic:] != MCAP_MAGIC or data[footer] != Opcode.FOOTER:
        return None
    start, _, crc = struct.unpack_from("<QQI", data, footer + MCAP_RECORD_HEADER)
    if not crc or not magic <= start <= footer or zlib.crc32(data[start:size - magic - 4]) != crc:
        return None
    summary = _McapSummary({}, {}, {})
    position = start
    try:
        while position < footer:
            opcode, body, position = _mcap_split(data, position, footer)
            record = _mcap_parse(opcode, data[body:position])
            if isinstance(record, Schema):
                summary.schemas[record.id] = record.name
            elif isinstance(record, Channel):
                summary.channels[record.id] = (record.topic, record.schema_id)
            elif isinstance(record, ChunkIndex):
                summary.chunks[record.chunk_start_offset] = record.message_index_offsets
    except DamagedData:  # the CRC matched: a writer's bug, not damage; go without the summary
        return None
    summary.chunks = dict(sorted(summary.chunks.items()))
    return summary


class _McapWalk(_ChunkWalk):
    """The records of an mcap's data section (see :func:`read_mcap_chunks`)."""

    def __init__(self, data: mmap.mmap, topics: Topics, per_message: bool) -> None:
        super().__init__(data, topics, ros2=True)
        self.per_message = per_message
        self.complete = self.size >= 2 * len(MCAP_MAGIC) and data[-len(MCAP_MAGIC):] == MCAP_MAGIC
        self.start = len(MCAP_MAGIC)
        self.end = self.size - len(MCAP_MAGIC) if self.complete else self.size
        self.summary = _mcap_summary(data)
        self.schemas: dict[int, str] = {}
        self.index_chunks = []
        if self.summary:
            self.schemas.update(self.summary.schemas)
            for channel_id, (topic, schema_id) in self.summary.channels.items():
                self._channel(channel_id, topic, self.schemas.get(schema_id, ""))
            self.index_chunks = list(self.summary.chunks)

    def _scan(self, position: int) -> tuple[int, str] | None:
        while position < self.end:
            try:
                opcode, body, end = _mcap_split(self.data, position, self.end)
            except DamagedData as damage:
                return position, str(damage) + ("" if self.complete else ": the file is cut off")
            if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                return None
            if opcode != Opcode.MESSAGE_INDEX:
                self._close_chunk()
            if opcode not in _MCAP_OPCODES and opcode < 0x80:  # 0x80 and up: private records
                return position, f"an unknown record type (opcode {opcode:#04x})"
            try:
                record = _mcap_parse(opcode, self.data[body:end])
            except DamagedData as damage:
                if opcode == Opcode.CHUNK:
                    self._damaged(position, str(damage))
                elif opcode == Opcode.MESSAGE:
                    self.collector.undecodable += 1
                elif opcode == Opcode.MESSAGE_INDEX:
                    self._index_damaged()
                position = end
                continue
            if isinstance(record, Chunk):
                self._chunk(position, record)
            elif isinstance(record, MessageIndex):
                self._indexed(record.channel_id, len(record.records))
            elif record is not None:
                self._record(record)
            position = end
        if not self.complete:  # cut at a record's end: the data end record is missing too
            return position, "the file ends without the end of its data section: it is cut off"
        return None

    def _chunk(self, offset: int, chunk: Chunk) -> None:
        self._begin_chunk(offset)
        try:
            for record in _mcap_chunk_records(_mcap_inflate(chunk)):
                self._record(record)
        except DamagedData as damage:
            self._damaged(offset, str(damage))

    def _record(self, record: McapRecord) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record.name
        elif isinstance(record, Channel):
            self._channel(record.id, record.topic, self.schemas.get(record.schema_id, ""))
        elif isinstance(record, Message):
            self._message(record.channel_id, record.data)

    def _listed(self, offset: int) -> int | None:
        indexes = self.summary.chunks[offset]
        if not indexes:
            return None
        count = 0
        try:
            for channel_id, position in indexes.items():
                if self._counted(channel_id):
                    opcode, body, end = _mcap_split(self.data, position, self.end)
                    index = _mcap_parse(opcode, self.data[body:end])
                    if not isinstance(index, MessageIndex) or index.channel_id != channel_id:
                        return None
                    count += len(index.records)
        except DamagedData:
            return None
        return count


class _Ros1Fields(dict[str, bytes]):
    """The ``name=value`` fields of a ROS 1 record header."""

    @classmethod
    def parse(cls, header: bytes) -> _Ros1Fields:
        fields, position = cls(), 0
        while position < len(header):
            if len(header) - position < 4:
                raise DamagedData("a garbled record header")
            (length,) = struct.unpack_from("<I", header, position)
            position += 4
            if length > len(header) - position:
                raise DamagedData("a garbled record header")
            name, equals, value = header[position:position + length].partition(b"=")
            if not equals:
                raise DamagedData("a garbled record header")
            fields[name.decode("latin-1")] = value
            position += length
        return fields

    def integer(self, name: str, size: int) -> int:
        value = self.get(name)
        if value is None or len(value) != size:
            raise DamagedData(f"a record header without its {name!r} field")
        return int.from_bytes(value, "little")

    def text(self, name: str) -> str:
        try:
            return self[name].decode()
        except (KeyError, UnicodeDecodeError):
            raise DamagedData(f"a record header without its {name!r} field") from None


#: ROS 1 record ops (the ``op`` header field).
ROS1_MESSAGE, ROS1_BAG_HEADER, ROS1_INDEX, ROS1_CHUNK, ROS1_CHUNK_INFO, ROS1_CONNECTION = (
    2, 3, 4, 5, 6, 7)
_ROS1_DECOMPRESS: dict[str, Callable[[bytes], bytes]] = {
    "none": bytes, "bz2": bz2.decompress, "lz4": lz4.frame.decompress}


def _ros1_split(data: bytes | mmap.mmap, position: int, end: int
                ) -> tuple[int, _Ros1Fields, int, int]:
    """Op, header fields, data start and data end of the ROS 1 record at ``position``.

    Raises
    ------
    DamagedData
        The record runs past ``end`` or its header does not parse.
    """
    if end - position < 4:
        raise DamagedData("an incomplete record header")
    (header_length,) = struct.unpack_from("<I", data, position)
    header_end = position + 4 + header_length
    if header_end + 4 > end:
        raise DamagedData(f"a record header of {header_length} bytes where "
                          f"{end - position - 4} remain")
    fields = _Ros1Fields.parse(data[position + 4:header_end])
    (length,) = struct.unpack_from("<I", data, header_end)
    if header_end + 4 + length > end:
        raise DamagedData(f"a record of {length} bytes where {end - header_end - 4} remain")
    return fields.integer("op", 1), fields, header_end + 4, header_end + 4 + length


class _Ros1Walk(_ChunkWalk):
    """The records of a ROS 1 bag (see :func:`read_ros1_chunks`)."""

    def __init__(self, data: mmap.mmap, topics: Topics) -> None:
        super().__init__(data, topics, ros2=False)
        self.start, self.end = len(ROS1_MAGIC), self.size
        self.chunk_counts: dict[int, dict[int, int]] = {}
        try:
            op, fields, _, self.start = _ros1_split(data, len(ROS1_MAGIC), self.size)
            self.index_pos = fields.integer("index_pos", 8) if op == ROS1_BAG_HEADER else 0
        except DamagedData:
            self.index_pos = 0  # 0 is also what a recording that did not close has
        if self.start < self.index_pos < self.size and self._read_index(self.index_pos):
            self.complete, self.end = True, self.index_pos
        self.index_chunks = sorted(self.chunk_counts)

    def _read_index(self, position: int) -> bool:
        """Read the connections and chunk infos of the index at ``position``; whether it
        parsed (a damaged index is not used)."""
        connections: list[tuple[int, str, str]] = []
        counts: dict[int, dict[int, int]] = {}
        try:
            while position < self.size:
                op, fields, start, position = _ros1_split(self.data, position, self.size)
                if op == ROS1_CONNECTION:
                    connections.append(self._connection(fields, self.data[start:position]))
                elif op == ROS1_CHUNK_INFO:
                    pairs = self.data[start:position]
                    counts[fields.integer("chunk_pos", 8)] = {
                        conn: count for conn, count in struct.iter_unpack("<II", pairs)}
                else:
                    raise DamagedData("an index record of another type")
        except (DamagedData, struct.error):
            return False
        for connection in connections:
            self._channel(*connection)
        self.chunk_counts = counts
        return True

    @staticmethod
    def _connection(fields: _Ros1Fields, data: bytes) -> tuple[int, str, str]:
        details = _Ros1Fields.parse(data)
        return (fields.integer("conn", 4), fields.text("topic"),
                normalize_msgtype(details.text("type")))

    def _scan(self, position: int) -> tuple[int, str] | None:
        while position < self.end:
            if position == self.index_pos:  # a record ends where the header says the index
                self.complete = True  # begins: the data are complete, the index is damaged
                return None
            try:
                op, fields, start, end = _ros1_split(self.data, position, self.end)
            except DamagedData as damage:
                return position, str(damage) + ("" if self.complete else ": the file is cut off")
            if op != ROS1_INDEX:
                self._close_chunk()
            try:
                if op == ROS1_CHUNK:
                    self._chunk(position, fields, self.data[start:end])
                elif op == ROS1_INDEX:
                    count = fields.integer("count", 4)
                    if end - start != 12 * count:  # (time, offset) per message
                        raise DamagedData("a garbled index record")
                    self._indexed(fields.integer("conn", 4), count)
                elif op == ROS1_CONNECTION:
                    self._channel(*self._connection(fields, self.data[start:end]))
                elif op == ROS1_MESSAGE:
                    self._message(fields.integer("conn", 4), self.data[start:end])
                elif op not in (ROS1_BAG_HEADER, ROS1_CHUNK_INFO):
                    return position, f"an unknown record type (op {op})"
            except DamagedData:
                if op == ROS1_CHUNK:  # its header fields: the chunk is lost
                    self._damaged(position, "a garbled chunk header")
                elif op == ROS1_INDEX:
                    self._index_damaged()
            position = end
        if not self.complete:
            return position, "the file ends without its index: it is cut off"
        return None

    def _chunk(self, offset: int, fields: _Ros1Fields, data: bytes) -> None:
        compression, size = fields.text("compression"), fields.integer("size", 4)
        self._begin_chunk(offset)
        decompress = _ROS1_DECOMPRESS.get(compression)
        try:
            if decompress is None:
                raise DamagedData(f"unknown chunk compression {compression!r}")
            raw = _checked(compression, decompress, data, size)
            position = 0
            while position < len(raw):
                op, inner, start, position = _ros1_split(raw, position, len(raw))
                if op == ROS1_CONNECTION:
                    self._channel(*self._connection(inner, raw[start:position]))
                elif op == ROS1_MESSAGE:
                    self._message(inner.integer("conn", 4), raw[start:position])
        except DamagedData as damage:
            self._damaged(offset, str(damage))

    def _listed(self, offset: int) -> int | None:
        counts = self.chunk_counts.get(offset)
        if not counts:
            return None
        return sum(count for conn, count in counts.items() if self._counted(conn))


def _bag_metadata(path: Path) -> dict:
    """The ``rosbag2_bagfile_information`` of a ROS 2 bag folder (empty when unreadable)."""
    import yaml

    metadata = path / "metadata.yaml"
    if not path.is_dir() or not metadata.is_file():
        return {}
    try:
        info = yaml.safe_load(metadata.read_text()).get("rosbag2_bagfile_information", {})
    except (yaml.YAMLError, AttributeError, UnicodeDecodeError, OSError):
        return {}
    return info if isinstance(info, dict) else {}


def _expected_messages(info: dict, topics: Topics) -> int | None:
    """The messages of the three topics a ROS 2 bag's metadata counts (``None`` if it cannot)."""
    wanted = {topics.rss, topics.ground_truth, topics.imu}
    try:
        return sum(int(entry["message_count"]) for entry in info["topics_with_message_count"]
                   if entry["topic_metadata"]["name"] in wanted)
    except (KeyError, TypeError, ValueError):
        return None


def _mcap_file(path: Path, info: dict) -> tuple[Path, bool] | None:
    """The one mcap of ``path`` (a file, or a ROS 2 bag folder holding one) and whether it is
    zstd-compressed as a whole (the folder's metadata says ``compression_mode: file``)."""
    if path.is_file():
        return (path, False) if path.suffix == ".mcap" else None
    compressed = str(info.get("compression_mode", "")).lower() == "file"
    files = sorted(path.glob("*.mcap.zstd" if compressed else "*.mcap"))
    return (files[0], compressed) if len(files) == 1 else None


def _decompress_prefix(source: Path, target: Path) -> tuple[int, str]:
    """Decompress the zstd file ``source`` into ``target`` as far as its data allow: how many
    bytes of ``source`` decompressed (to within a 64 KiB block of the damage) and the error
    (``""`` when the whole file decompressed)."""
    decompressor, consumed, in_frame = zstd.ZstdDecompressor(), 0, False
    with source.open("rb") as compressed, target.open("wb") as output:
        while block := compressed.read(1 << 16):
            while block:
                try:
                    output.write(decompressor.decompress(block))
                except DECOMPRESSION_ERRORS as error:
                    return consumed, one_line(error)
                if decompressor.eof:  # a frame ended: the rest of the block starts the next
                    rest = decompressor.unused_data
                    consumed += len(block) - len(rest)
                    decompressor, block, in_frame = zstd.ZstdDecompressor(), rest, False
                else:
                    consumed, block, in_frame = consumed + len(block), b"", True
    return consumed, "the compressed file ends inside a frame" if in_frame else ""


@dataclass(frozen=True)
class Salvage:
    """What a chunk by chunk reading recovered: the log (``None`` when no epoch could be read)
    and what was damaged (for the error message when there is no log)."""

    log: RssLog | None
    damage: str


def _salvage(walk: _ChunkWalk, expected: int | None, prefix: str = "") -> Salvage:
    """Run ``walk`` and turn what it found into a :class:`Salvage`."""
    walk.run()
    lost, estimated, damage = walk.report(expected)
    damage = "; ".join(part for part in (prefix, damage) if part)
    collector = walk.collector
    if not collector.epochs:
        return Salvage(None, damage or "no damage found")
    collector.unreadable = lost
    if lost or damage:
        amount = (f"about {lost} messages lost (estimated from the intact chunks)" if estimated
                  else f"{lost} messages lost" if lost else "no message lost")
        collector.break_reason = f"{damage or 'messages missing'}: {amount}"
    return Salvage(collector.log(), damage)


def _mapped(file: Path, magic: bytes, walk: Callable[[mmap.mmap], _ChunkWalk],
            expected: int | None, prefix: str = "") -> Salvage | None:
    """:func:`_salvage` of ``walk`` over ``file`` mapped in memory, if it starts with ``magic``
    (else ``None``, or the ``prefix``'s damage when there is one)."""
    if file.stat().st_size < len(magic):
        return Salvage(None, prefix) if prefix else None
    with file.open("rb") as handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as data:
        if data[:len(magic)] != magic:
            return Salvage(None, prefix) if prefix else None
        return _salvage(walk(data), expected, prefix)


def read_mcap_chunks(path: Path, topics: Topics, expected: int | None = None) -> Salvage | None:
    """Read an mcap (or the one mcap of a ROS 2 bag folder) chunk by chunk, past damaged chunks.

    Parameters
    ----------
    path : Path
        A ``.mcap`` file or a ROS 2 bag folder.
    topics : Topics
    expected : int, optional
        The messages of the three topics the bag holds (from the index rosbags read; else a ROS 2
        folder's metadata tells): the lost messages are then counted exactly, as those not read.

    Returns
    -------
    Salvage or None
        ``None`` when ``path`` is no mcap. The log's ``unreadable_messages`` counts the lost
        messages and its ``broken_off`` says what was damaged.
    """
    info = _bag_metadata(path)
    found = _mcap_file(path, info)
    if found is None:
        return None
    file, compressed = found
    if expected is None:
        expected = _expected_messages(info, topics)
    per_message = str(info.get("compression_mode", "")).lower() == "message"

    def walk(data: mmap.mmap) -> _ChunkWalk:
        return _McapWalk(data, topics, per_message)

    if not compressed:
        return _mapped(file, MCAP_MAGIC, walk, expected)
    with TemporaryDirectory() as scratch:  # whole-file compression: read up to the damage
        inflated = Path(scratch) / file.stem
        consumed, error = _decompress_prefix(file, inflated)
        prefix = (f"the zstd-compressed file is damaged after {consumed} of its "
                  f"{file.stat().st_size} bytes ({error}), read up to there") if error else ""
        return _mapped(inflated, MCAP_MAGIC, walk, expected, prefix)


def ros1_listed_messages(path: Path, topics: Topics) -> int | None:
    """The messages of the three topics a ROS 1 bag's chunk infos list.

    Parameters
    ----------
    path : Path
        A ``.bag`` file (format 2.0).
    topics : Topics

    Returns
    -------
    int or None
        The count (independent of the index records after each chunk, which rosbags counts), or
        ``None`` when the file is no ROS 1 bag or its index cannot be read.
    """
    if not path.is_file() or path.suffix != ".bag" or path.stat().st_size < len(ROS1_MAGIC):
        return None
    with path.open("rb") as handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as data:
        if data[:len(ROS1_MAGIC)] != ROS1_MAGIC:
            return None
        walk = _Ros1Walk(data, topics)
    if not walk.complete:
        return None
    return sum(count for counts in walk.chunk_counts.values() for conn, count in counts.items()
               if conn in walk.channels and walk.channels[conn][0] in walk.wanted)


def read_ros1_chunks(path: Path, topics: Topics, expected: int | None = None) -> Salvage | None:
    """Read a ROS 1 bag chunk by chunk, past damaged chunks, without needing its index.

    Parameters
    ----------
    path : Path
        A ``.bag`` file (format 2.0).
    topics : Topics
    expected : int, optional
        As in :func:`read_mcap_chunks` (from the index rosbags read).

    Returns
    -------
    Salvage or None
        ``None`` when ``path`` is no ROS 1 bag.
    """
    if not path.is_file() or path.suffix != ".bag":
        return None
    return _mapped(path, ROS1_MAGIC, lambda data: _Ros1Walk(data, topics), expected)
