"""Chunk by chunk reading of a damaged ROS 1 bag (format 2.0), as
:mod:`~qada_gtsam.tools.bags.salvage` describes: :func:`read_ros1_chunks`, and the messages a
bag's chunk infos list (:func:`ros1_listed_messages`)."""

from __future__ import annotations

import bz2
import mmap
import struct
from collections.abc import Callable
from pathlib import Path

import lz4.frame
from rosbags.typesys.msg import normalize_msgtype

from qada_gtsam.tools.bags.chunk_walk import (
    ChunkWalk,
    DamagedData,
    Salvage,
    checked_decompress,
    salvage_mapped,
)
from qada_gtsam.tools.bags.topics import (
    Topics,
)

ROS1_MAGIC = b"#ROSBAG V2.0\n"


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


class _Ros1Walk(ChunkWalk):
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
            raw = checked_decompress(compression, decompress, data, size)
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
    return salvage_mapped(path, ROS1_MAGIC, lambda data: _Ros1Walk(data, topics), expected)
