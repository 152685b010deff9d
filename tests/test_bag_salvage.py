"""The chunk by chunk reading of damaged bags (issue 24, ``tools/bags/salvage.py``): what rosbags'
readers refuse, stop at or pass over, each damage made on purpose."""

from __future__ import annotations

import shutil
import struct

import numpy as np
import pytest
from rosbags.rosbag1 import Reader, ReaderError

from qada_gtsam.rss_log import RssLog, Skip
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.tools.bags import BagError, Topics, read_bag, write_bag
from qada_gtsam.tools.bags.salvage import read_mcap_chunks
from tests.test_bag_fuzz import (
    _mcap_chunks,
    _messages_in,
    accounted,
    copy_ros1,
    copy_rosbag2,
    write_mcap_library,
)


@pytest.fixture(scope="module")
def simulated():
    return office_circle_log(np.random.default_rng(5), duration_s=1.0)


@pytest.fixture(scope="module")
def library_zstd(tmp_path_factory, simulated):
    return write_mcap_library(tmp_path_factory.mktemp("salvage") / "library.mcap", simulated.log,
                              "zstd", crcs=True)


def _prefix_of(log: RssLog, written: RssLog) -> bool:
    return len(log) <= len(written) and all(
        a.stamp_ns == b.stamp_ns and np.array_equal(a.rss, b.rss)
        for a, b in zip(log.epochs, written.epochs, strict=False))


def test_a_cut_off_ros1_bag_is_read_up_to_the_cut(tmp_path, simulated):
    """rosbags needs a ROS 1 bag's index, written last: a recording cut off has none."""
    plain = write_bag(tmp_path / "plain.bag", simulated.log, storage="ros1")
    bag = copy_ros1(plain, tmp_path / "bz2.bag", "bz2")
    data = bag.read_bytes()
    bag.write_bytes(data[:int(len(data) * 0.6)])
    log = read_bag(bag)
    assert 0.3 * len(simulated.log) < len(log) < len(simulated.log)
    assert _prefix_of(log, simulated.log)
    assert "cut off" in log.broken_off and log.skipped[Skip.UNREADABLE.value] >= 1


def _ros1_records(data: bytes, position: int, end: int):
    """(position, {field: (value offset, value)}) of the ROS 1 records from ``position``."""
    while position < end:
        (header_length,) = struct.unpack_from("<I", data, position)
        fields, at = {}, position + 4
        while at < position + 4 + header_length:
            (length,) = struct.unpack_from("<I", data, at)
            name, _, value = data[at + 4:at + 4 + length].partition(b"=")
            fields[name.decode()] = (at + 4 + len(name) + 1, value)
            at += 4 + length
        yield position, fields
        (data_length,) = struct.unpack_from("<I", data, at)
        position = at + 4 + data_length


def test_a_ros1_bag_whose_index_renumbers_a_connection_is_read_from_its_chunks(tmp_path,
                                                                             simulated):
    """A flipped bit in the index's connection id made rosbags find no RSS message and say
    nothing; the chunks carry their own connection records."""
    plain = write_bag(tmp_path / "plain.bag", simulated.log, storage="ros1")
    bag = copy_ros1(plain, tmp_path / "lz4.bag", "lz4")
    data = bytearray(bag.read_bytes())
    _, header = next(_ros1_records(bytes(data), 13, len(data)))
    index = int.from_bytes(header["index_pos"][1], "little")
    for _, fields in _ros1_records(bytes(data), index, len(data)):
        if fields["op"][1] == b"\x07" and fields["topic"][1] == b"/qada/rss":
            data[fields["conn"][0] + 3] ^= 0x40  # connection 0 becomes 1 << 30
            break
    bag.write_bytes(bytes(data))
    log = read_bag(bag)
    assert len(log) == len(simulated.log) and _prefix_of(log, simulated.log)
    for position, fields in _ros1_records(bytes(data), index, len(data)):
        if fields["op"][1] == b"\x06":  # a chunk info's header length: rosbags cannot open it
            data[position + 3] ^= 0x10
            break
    bag.write_bytes(bytes(data))
    with pytest.raises(ReaderError, match="index looks damaged"):
        Reader(bag).open()
    log = read_bag(bag)  # the data end where the bag's header says the index begins: all read
    assert len(log) == len(simulated.log) and not log.skipped and not log.broken_off


def test_a_damaged_record_header_is_skipped_to_the_next_chunk_the_summary_lists(tmp_path,
                                                                              simulated,
                                                                              library_zstd):
    data = bytearray(library_zstd.read_bytes())
    chunks = _mcap_chunks(bytes(data))
    offset, chunk = chunks[4]
    messages, rss = _messages_in(chunk)
    data[offset + 8] ^= 0x80  # the chunk record's length: the walk cannot step over it
    damaged = tmp_path / "length.mcap"
    damaged.write_bytes(bytes(data))
    log = read_mcap_chunks(damaged, Topics()).log
    assert len(log) == len(simulated.log) - rss
    assert log.skipped == {Skip.UNREADABLE.value: messages}  # from the summary's indexes
    assert "read on from the next chunk" in log.broken_off
    cut = tmp_path / "length_no_summary.mcap"  # without a summary the walk stops there
    cut.write_bytes(bytes(data[:chunks[-1][0]]))
    log = read_mcap_chunks(cut, Topics()).log
    assert len(log) == sum(_messages_in(c)[1] for _, c in chunks[:4])
    assert "about" in log.broken_off and log.skipped[Skip.UNREADABLE.value] >= messages


def test_a_damaged_zstd_file_is_read_up_to_the_damage(tmp_path, simulated, library_zstd):
    """rosbag2's file compression: rosbags decompresses the whole file before reading it."""
    from backports import zstd

    plain = write_bag(tmp_path / "plain", simulated.log, storage="mcap")
    folder = copy_rosbag2(plain, tmp_path / "file", "mcap", "file")
    (compressed,) = folder.glob("*.mcap.zstd")
    content = library_zstd.read_bytes()  # several chunks, written as several zstd frames
    frames = [zstd.compress(content[i:i + 8192]) for i in range(0, len(content), 8192)]
    data = bytearray(b"".join(frames))
    damaged_frame = len(frames) - 2
    start = sum(len(frame) for frame in frames[:damaged_frame])
    data[start] ^= 0xFF  # its magic number: zstd rejects it (a byte of its data may pass)
    compressed.write_bytes(bytes(data))
    log = read_bag(folder)
    assert 0 < len(log) < len(simulated.log) and _prefix_of(log, simulated.log)
    assert "zstd-compressed file is damaged" in log.broken_off
    assert accounted(log) >= len(simulated.log)  # the metadata's message counts make it exact
    assert "about" not in log.broken_off


def test_a_cut_off_mcap_whose_rss_topic_has_another_type_says_so(tmp_path):
    from mcap_ros2.writer import Writer

    path = tmp_path / "string.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream, chunk_size=200)
        schema = writer.register_msgdef("std_msgs/msg/String", "string data")
        for ns in range(50):
            writer.write_message("/qada/rss", schema, {"data": "x" * 30}, log_time=ns,
                                 publish_time=ns)
        writer.finish()
    content = path.read_bytes()
    path.write_bytes(content[:len(content) // 2])
    with pytest.raises(BagError, match=r"'/qada/rss' carries std_msgs/msg/String, not "
                                       r"qada_msgs/msg/QuadRssArray"):
        read_bag(path)
    shutil.rmtree(tmp_path)
