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
- ROS 1 (bag format 2.0): :func:`~qada_gtsam.tools.bags.salvage_ros1.read_ros1_chunks`.

The walk both share is :mod:`~qada_gtsam.tools.bags.chunk_walk`.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from tempfile import TemporaryDirectory

import lz4.frame
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, McapRecord, Message, MessageIndex, Schema

from qada_gtsam.tools.bags.chunk_walk import (
    ChunkWalk,
    DamagedData,
    Salvage,
    checked_decompress,
    salvage_mapped,
)
from qada_gtsam.tools.bags.reader import (
    DECOMPRESSION_ERRORS,
    one_line,
    zstd,
)
from qada_gtsam.tools.bags.topics import (
    Topics,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: An mcap record's opcode (1 byte) and length (8 bytes).
MCAP_RECORD_HEADER = 9
#: An mcap footer record: header, summary start, summary offset start, summary CRC.
MCAP_FOOTER_SIZE = MCAP_RECORD_HEADER + 8 + 8 + 4
#: What an mcap record type's ``read`` raises on a garbled body (read from the body's own bytes:
#: a short read is ``EndOfFile``, a short integer ``struct.error``).
MCAP_RECORD_ERRORS = (McapError, struct.error, UnicodeDecodeError, ValueError, OverflowError,
                      MemoryError)
_MCAP_OPCODES = frozenset(Opcode)


def mcap_split(data: bytes | mmap.mmap, position: int, end: int) -> tuple[int, int, int]:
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


def mcap_parse(opcode: int, body: bytes) -> McapRecord | None:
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


def mcap_inflate(chunk: Chunk) -> bytes:
    """The records of an mcap chunk, decompressed and checked against its size and CRC."""
    decompress = {"": bytes, "zstd": zstd.decompress, "lz4": lz4.frame.decompress}.get(
        chunk.compression)
    if decompress is None:
        raise DamagedData(f"unknown chunk compression {chunk.compression!r}")
    return checked_decompress(chunk.compression, decompress, chunk.data, chunk.uncompressed_size,
                    chunk.uncompressed_crc)


def mcap_chunk_records(raw: bytes) -> Iterator[McapRecord]:
    """The schema, channel and message records of an mcap chunk's decompressed bytes; raises
    :class:`DamagedData` at the first that does not parse (those before it are yielded)."""
    position = 0
    while position < len(raw):
        opcode, body, position = mcap_split(raw, position, len(raw))
        if opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            yield mcap_parse(opcode, raw[body:position])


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
            opcode, body, position = mcap_split(data, position, footer)
            record = mcap_parse(opcode, data[body:position])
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


class _McapWalk(ChunkWalk):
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
                opcode, body, end = mcap_split(self.data, position, self.end)
            except DamagedData as damage:
                return position, str(damage) + ("" if self.complete else ": the file is cut off")
            if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                return None
            if opcode != Opcode.MESSAGE_INDEX:
                self._close_chunk()
            if opcode not in _MCAP_OPCODES and opcode < 0x80:  # 0x80 and up: private records
                return position, f"an unknown record type (opcode {opcode:#04x})"
            try:
                record = mcap_parse(opcode, self.data[body:end])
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
            for record in mcap_chunk_records(mcap_inflate(chunk)):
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
                    opcode, body, end = mcap_split(self.data, position, self.end)
                    index = mcap_parse(opcode, self.data[body:end])
                    if not isinstance(index, MessageIndex) or index.channel_id != channel_id:
                        return None
                    count += len(index.records)
        except DamagedData:
            return None
        return count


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
    wanted = topics.read()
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

    def walk(data: mmap.mmap) -> ChunkWalk:
        return _McapWalk(data, topics, per_message)

    if not compressed:
        return salvage_mapped(file, MCAP_MAGIC, walk, expected)
    with TemporaryDirectory() as scratch:  # whole-file compression: read up to the damage
        inflated = Path(scratch) / file.stem
        consumed, error = _decompress_prefix(file, inflated)
        prefix = (f"the zstd-compressed file is damaged after {consumed} of its "
                  f"{file.stat().st_size} bytes ({error}), read up to there") if error else ""
        return salvage_mapped(inflated, MCAP_MAGIC, walk, expected, prefix)
