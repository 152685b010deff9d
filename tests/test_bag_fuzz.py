"""Fuzzing of the bag import (issues 9 and 24): truncated and bit-flipped bags of every reading
path and chunk compression, seeded and bounded. Reading never raises anything but a ``BagError``
(a clear one-line message), or returns a (possibly partial) log whose losses are counted;
validation and the command line then never show a traceback.

The cases: mcap files written by the ``mcap`` library itself (chunks uncompressed, zstd and lz4,
with CRCs, and zstd without), rosbag2 bags written by rosbags (mcap storage with chunks
uncompressed and zstd, sqlite3; rosbag2's message and file compression), ROS 1 bags with chunks
uncompressed, bz2 and lz4. ``QADA_FUZZ_MUTATIONS`` sets the mutations per case and kind (see
ROBUSTNESS.md for the long run and its table).
"""

from __future__ import annotations

import io
import os
import shutil
import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from qada_gtsam.rss_log import RssLog, Skip, log_epochs
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.tools.bags import BagError, read_bag, write_bag
from qada_gtsam.tools.bags.topics import POSE_TYPE, RSS_ARRAY_TYPE, typestore
from tests.helpers import qada

#: Mutations per case and kind (in CI; ROBUSTNESS.md's table comes from 200).
MUTATIONS = int(os.environ.get("QADA_FUZZ_MUTATIONS", "6"))
KINDS = ("truncated", "one flipped byte", "1-20 flipped bits")
#: Chunk size of the bags written here: a 1 s log then has 10-15 chunks.
CHUNK_BYTES = 4096

MCAP_LIBRARY = {"mcap library, chunks uncompressed": ("none", True),
                "mcap library, zstd chunks": ("zstd", True),
                "mcap library, lz4 chunks": ("lz4", True),
                "mcap library, zstd chunks without CRCs": ("zstd", False)}
ROSBAG2 = {"rosbag2 mcap": ("mcap", None), "rosbag2 mcap, zstd chunks": ("mcap", "storage"),
           "rosbag2 mcap, zstd messages": ("mcap", "message"),
           "rosbag2 mcap, zstd file": ("mcap", "file"), "rosbag2 sqlite3": ("sqlite3", None),
           "rosbag2 sqlite3, zstd messages": ("sqlite3", "message"),
           "rosbag2 sqlite3, zstd file": ("sqlite3", "file")}
ROS1 = {"ros1, chunks uncompressed": None, "ros1, bz2 chunks": "bz2", "ros1, lz4 chunks": "lz4"}
CASES = [*MCAP_LIBRARY, *ROSBAG2, *ROS1]
#: Cases whose chunks carry a CRC: every epoch read from them is the one written.
CHECKSUMMED = {name for name, (_, crcs) in MCAP_LIBRARY.items() if crcs}


@pytest.fixture(scope="module")
def simulated():
    return office_circle_log(np.random.default_rng(4), duration_s=1.0)


def write_mcap_library(path: Path, log: RssLog, compression: str, crcs: bool) -> Path:
    """``log`` (RSS and ground truth) as an mcap written by ``mcap_ros2``'s writer, its CDR
    encoder and chunking, with small chunks."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    store = typestore(2)

    def stamp(ns: int) -> dict:
        return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}

    with path.open("wb") as stream:
        writer = Writer(stream, chunk_size=CHUNK_BYTES, enable_crcs=crcs,
                        compression=CompressionType[compression.upper()])
        rss, pose = (writer.register_msgdef(name, store.generate_msgdef(name, ros_version=2)[0])
                     for name in (RSS_ARRAY_TYPE, POSE_TYPE))
        messages = [(epoch.stamp_ns, "/qada/rss", rss,
                     {"header": {"stamp": stamp(epoch.stamp_ns), "frame_id": "rx"},
                      "led_ids": epoch.led_ids.tolist(), "rss": epoch.rss.ravel().tolist()})
                    for epoch in log.epochs]
        truth = log.ground_truth
        for ns, position, quaternion in zip(truth.stamps_ns.tolist(), truth.world_t_rx,
                                            Rotation.from_matrix(truth.world_R_rx).as_quat(),
                                            strict=True):
            messages.append((ns, "/ground_truth/pose", pose, {
                "header": {"stamp": stamp(ns), "frame_id": "world"},
                "pose": {"position": dict(zip("xyz", map(float, position), strict=True)),
                         "orientation": dict(zip("xyzw", map(float, quaternion), strict=True))}}))
        for ns, topic, schema, message in sorted(messages, key=lambda item: item[0]):
            writer.write_message(topic, schema, message, log_time=ns, publish_time=ns)
        writer.finish()
    return path


def copy_rosbag2(source: Path, target: Path, storage: str, mode: str | None) -> Path:
    """The bag ``source`` copied by rosbags' writer with a rosbag2 compression mode (``storage``:
    zstd chunks, mcap only; ``message``; ``file``)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer

    writer = Writer(target, version=9, storage_plugin=StoragePlugin[storage.upper()])
    if mode is not None:
        writer.set_compression(CompressionMode[mode.upper()], CompressionFormat.ZSTD)
    with Reader(source) as reader, writer:
        added = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                             rihs01=c.digest) for c in reader.connections}
        for connection, ns, raw in reader.messages():
            writer.write(added[connection.id], ns, raw)
    return target


def copy_ros1(source: Path, target: Path, compression: str | None) -> Path:
    """The ROS 1 bag ``source`` copied by rosbags' writer with small chunks, compressed."""
    from rosbags.rosbag1 import Reader, Writer

    writer = Writer(target)
    if compression is not None:
        writer.set_compression(Writer.CompressionFormat[compression.upper()])
    writer.chunk_threshold = CHUNK_BYTES
    with Reader(source) as reader, writer:
        added = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                             md5sum=c.digest) for c in reader.connections}
        for connection, ns, raw in reader.messages():
            writer.write(added[connection.id], ns, raw)
    return target


@pytest.fixture(scope="module")
def bags(tmp_path_factory, simulated) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("fuzz_sources")
    plain = {storage: write_bag(folder / ("plain.bag" if storage == "ros1" else storage),
                                simulated.log, storage=storage)
             for storage in ("mcap", "sqlite3", "ros1")}
    made = {name: write_mcap_library(folder / f"library_{index}.mcap", simulated.log, *settings)
            for index, (name, settings) in enumerate(MCAP_LIBRARY.items())}
    made |= {name: copy_rosbag2(plain[storage], folder / f"rosbag2_{index}", storage, mode)
             for index, (name, (storage, mode)) in enumerate(ROSBAG2.items())}
    made |= {name: copy_ros1(plain["ros1"], folder / f"ros1_{index}.bag", compression)
             for index, (name, compression) in enumerate(ROS1.items())}
    return made


def data_file(bag: Path) -> Path:
    """The file of a bag that holds its messages (a folder's is all but its metadata)."""
    if bag.is_file():
        return bag
    return next(p for p in sorted(bag.iterdir()) if p.name != "metadata.yaml")


def mutate(source: Path, target: Path, kind: str, seed: int) -> Path:
    """A copy of the bag at ``source`` whose data file is truncated at a random length, has one
    random byte inverted, or 1-20 random bits flipped (``kind``, one of :data:`KINDS`)."""
    rng = np.random.default_rng([KINDS.index(kind), seed])
    if source.is_dir():
        shutil.copytree(source, target)
        file = target / data_file(source).name
    else:
        target = target.with_suffix(source.suffix)
        shutil.copy(source, target)
        file = target
    data = bytearray(file.read_bytes())
    if kind == "truncated":
        data = data[:int(rng.integers(0, len(data)))]
    elif kind == "one flipped byte":
        data[int(rng.integers(0, len(data)))] ^= 0xFF
    else:
        for position in rng.integers(0, len(data), size=int(rng.integers(1, 21))):
            data[position] ^= 1 << int(rng.integers(0, 8))
    file.write_bytes(bytes(data))
    return target


def intact(log: RssLog, written: RssLog) -> bool:
    """Whether every epoch of ``log`` is one of ``written``, unchanged."""
    by_stamp = {epoch.stamp_ns: epoch for epoch in written.epochs}
    return all(epoch.stamp_ns in by_stamp and np.array_equal(epoch.led_ids,
                                                             by_stamp[epoch.stamp_ns].led_ids)
               and np.array_equal(epoch.rss, by_stamp[epoch.stamp_ns].rss)
               for epoch in log.epochs)


def accounted(log: RssLog) -> int:
    """The epochs of ``log`` plus every message reading counted as lost or unusable."""
    return len(log) + sum(log.skipped.get(reason.value, 0)
                          for reason in (Skip.UNREADABLE, Skip.UNDECODABLE, Skip.MALFORMED))


@pytest.mark.parametrize("case", CASES)
def test_corrupt_bags_give_a_bag_error_or_a_counted_partial_log(tmp_path, bags, simulated, case):
    written = simulated.log
    outcomes: dict[str, Counter] = {kind: Counter() for kind in KINDS}
    for kind in KINDS:
        for seed in range(MUTATIONS):
            bag = mutate(bags[case], tmp_path / f"{KINDS.index(kind)}_{seed}", kind, seed)
            try:
                log = read_bag(bag)
            except BagError as error:  # anything else fails the test
                assert str(error) and "\n" not in str(error)
                outcomes[kind]["BagError"] += 1
                continue
            finally:
                shutil.rmtree(bag) if bag.is_dir() else bag.unlink()
            if kind == "truncated" or case in CHECKSUMMED:
                assert intact(log, written), (kind, seed)  # the bytes read are the ones written
            if len(log) < len(written):  # what was lost is counted and said
                assert log.broken_off or log.skipped, (kind, seed)
            if kind == "one flipped byte":  # one damage: counted in full
                assert accounted(log) >= len(written), (kind, seed, log.skipped, log.broken_off)
            complete = len(log) == len(written) and not log.skipped and not log.broken_off
            outcomes[kind]["complete" if complete else "partial log"] += 1
            outcomes[kind]["values changed"] += not intact(log, written)
            try:
                data = log_epochs(log, simulated.led_map, simulated.receiver)
            except ValueError as error:  # nothing usable left: a clear message too
                assert str(error)
                outcomes[kind]["no usable epoch"] += 1
                continue
            assert len(data.epochs) == data.stamps_ns.size
            assert np.all(np.diff(data.stamps_ns) > 0)
    for kind, counts in outcomes.items():  # the table of ROBUSTNESS.md (pytest -s shows it)
        print(f"| {case} | {kind} | {counts['BagError']} | {counts['partial log']} | "
              f"{counts['complete']} | {counts['values changed']} | "
              f"{counts['no usable epoch']} |")
        assert counts["BagError"] + counts["partial log"] + counts["complete"] == MUTATIONS


def _mcap_chunks(data: bytes) -> list[tuple[int, object]]:
    """(offset, record) of the chunk records of an mcap, read with the mcap package."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk

    chunks, position = [], 8
    while position < len(data):
        opcode, length = data[position], struct.unpack_from("<Q", data, position + 1)[0]
        if opcode == 0x06:
            chunks.append((position, Chunk.read(ReadDataStream(io.BytesIO(
                data[position + 9:position + 9 + length])))))
        elif opcode == 0x0F:  # data end
            break
        position += 9 + length
    return chunks


def _a_byte_zstd_rejects(data: bytes, chunk_offset: int, chunk) -> int:
    """A byte of the chunk's compressed data whose inversion ``zstandard`` fails to decompress
    (the issue's ``ZstdError``), searched from the middle of the data."""
    import zstandard

    start = data.index(chunk.data, chunk_offset)
    for position in range(start + len(chunk.data) // 2, start + len(chunk.data)):
        damaged = bytearray(chunk.data)
        damaged[position - start] ^= 0xFF
        try:
            zstandard.decompress(bytes(damaged), chunk.uncompressed_size)
        except zstandard.ZstdError:
            return position
    raise AssertionError("no byte of the chunk breaks its zstd data")


def _messages_in(chunk) -> tuple[int, int]:
    """The messages of an intact chunk, and how many of them are RSS (channel 1 is the RSS)."""
    from mcap.records import Message
    from mcap.stream_reader import breakup_chunk

    messages = [r for r in breakup_chunk(chunk) if isinstance(r, Message)]
    return len(messages), sum(m.channel_id == 1 for m in messages)


def test_a_flipped_byte_in_a_zstd_chunk_costs_that_chunk_only(tmp_path, bags, simulated, capsys):
    """Issue 24: an mcap written by the mcap library, zstd chunks, one byte inverted in a chunk's
    compressed data ended in ``ZstdError: ... Data corruption detected`` (through rosbags on the
    whole file, through the reading of cut-off files on a cut one). Now the chunk's messages are
    counted as lost, every other chunk is read, and ``qada track`` runs."""
    from qada_gtsam.config import save_led_map, save_receiver

    leds, receiver = tmp_path / "leds.yaml", tmp_path / "rx.yaml"
    save_led_map(simulated.led_map, leds)
    save_receiver(simulated.receiver, receiver)
    written = simulated.log
    data = bags["mcap library, zstd chunks"].read_bytes()
    chunks = _mcap_chunks(data)
    assert len(chunks) >= 8 and all(chunk.compression == "zstd" for _, chunk in chunks)
    offset, chunk = chunks[3]
    messages, rss = _messages_in(chunk)
    damaged = bytearray(data)
    damaged[_a_byte_zstd_rejects(data, offset, chunk)] ^= 0xFF
    whole = tmp_path / "flipped.mcap"
    whole.write_bytes(bytes(damaged))
    log = read_bag(whole)
    assert len(log) == len(written) - rss and intact(log, written)
    assert log.skipped == {Skip.UNREADABLE.value: messages}
    assert "1 of" in log.broken_off and "zstd data corrupt" in log.broken_off
    cut_at = chunks[6][0] + 100  # inside the seventh chunk: no summary, no footer
    cut = tmp_path / "flipped_and_cut.mcap"
    cut.write_bytes(bytes(damaged[:cut_at]))
    log = read_bag(cut)
    before_cut = sum(_messages_in(c)[1] for _, c in chunks[:6])
    assert len(log) == before_cut - rss and intact(log, written)
    assert log.skipped[Skip.UNREADABLE.value] > messages  # the chunk at the cut, estimated
    assert "zstd data corrupt" in log.broken_off and "cut off" in log.broken_off
    for bag in (whole, cut):
        code = qada("track", bag, "--leds", leds, "--receiver", receiver, "--mode", "epoch",
                    "-o", bag.with_suffix(".tum"))
        assert code == 0 and bag.with_suffix(".tum").exists()
        err = capsys.readouterr().err
        assert "Traceback" not in err and "chunks damaged" in " ".join(err.split())


#: (case, mutation kind, seed) of the command-line runs: compressed chunks of every format.
CLI_RUNS = [("mcap library, zstd chunks", "one flipped byte", 0),
            ("mcap library, lz4 chunks", "1-20 flipped bits", 1),
            ("ros1, bz2 chunks", "one flipped byte", 2), ("ros1, lz4 chunks", "truncated", 3),
            ("rosbag2 mcap, zstd chunks", "1-20 flipped bits", 4),
            ("rosbag2 sqlite3, zstd messages", "1-20 flipped bits", 5)]


def test_the_command_line_reports_corrupt_bags_without_a_traceback(tmp_path, bags, simulated,
                                                                   capsys):
    from qada_gtsam.config import save_led_map, save_receiver

    leds, receiver = tmp_path / "leds.yaml", tmp_path / "rx.yaml"
    save_led_map(simulated.led_map, leds)
    save_receiver(simulated.receiver, receiver)
    for index, (case, kind, seed) in enumerate(CLI_RUNS):
        bag = mutate(bags[case], tmp_path / f"c{index}", kind, seed)
        code = qada("track", bag, "--leds", leds, "--receiver", receiver, "--mode", "epoch",
                    "-o", tmp_path / f"c{index}.tum")  # an unhandled exception fails the test
        captured = capsys.readouterr()
        assert code in (0, 2) and "Traceback" not in captured.out + captured.err
        if code == 2:
            assert "error:" in captured.err
