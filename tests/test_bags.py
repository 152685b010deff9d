"""Bag input and output (issue 7): every format round trip, foreign bags, bad input."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from qada_gtsam.rss_log import RssEpoch, RssLog, Skip, log_epochs
from qada_gtsam.simulated_logs import bench_log, office_circle_log
from qada_gtsam.tools.bags import BAG_FORMATS, BagError, Topics, read_bag, write_bag
from qada_gtsam.tools.bags.topics import qada_msg_definitions


@pytest.fixture(scope="module")
def office():
    return office_circle_log(np.random.default_rng(4), duration_s=2.0)


def _bag_path(tmp_path, storage, name="log"):
    return tmp_path / (f"{name}.bag" if storage == "ros1" else name)


def _same_rss(first: RssLog, second: RssLog) -> bool:
    return len(first) == len(second) and all(
        a.stamp_ns == b.stamp_ns and np.array_equal(a.led_ids, b.led_ids)
        and np.array_equal(a.rss, b.rss) for a, b in zip(first.epochs, second.epochs, strict=True))


@pytest.mark.parametrize("per_led", [False, True])
@pytest.mark.parametrize("storage", BAG_FORMATS)
def test_every_format_round_trips_rss_and_ground_truth(tmp_path, office, storage, per_led):
    path = write_bag(_bag_path(tmp_path, storage), office.log, storage=storage, per_led=per_led)
    back = read_bag(path)
    assert _same_rss(office.log, back)  # per-LED messages are grouped back by header stamp
    truth, read = office.log.ground_truth, back.ground_truth
    np.testing.assert_array_equal(read.stamps_ns, truth.stamps_ns)
    np.testing.assert_allclose(read.world_t_rx, truth.world_t_rx, atol=1e-12)
    np.testing.assert_allclose(read.world_R_rx, truth.world_R_rx, atol=1e-12)


def test_a_single_mcap_or_db3_file_can_be_read(tmp_path, office):
    for storage in ("mcap", "sqlite3"):
        folder = write_bag(tmp_path / storage, office.log, storage=storage)
        (single,) = [p for p in folder.iterdir() if p.suffix in (".mcap", ".db3")]
        assert _same_rss(office.log, read_bag(single))


def test_imu_round_trips(tmp_path, office):
    from dataclasses import replace

    from qada_gtsam.rss_log import ImuTrack

    stamps = office.log.ground_truth.stamps_ns
    rng = np.random.default_rng(0)
    imu = ImuTrack(stamps, rng.normal(size=(stamps.size, 3)), rng.normal(size=(stamps.size, 3)))
    path = write_bag(tmp_path / "imu", replace(office.log, imu=imu))
    back = read_bag(path).imu
    np.testing.assert_array_equal(back.stamps_ns, stamps)
    np.testing.assert_allclose(back.angular_velocity, imu.angular_velocity)
    np.testing.assert_allclose(back.linear_acceleration, imu.linear_acceleration)


@pytest.mark.parametrize("storage", BAG_FORMATS)
def test_a_topic_given_as_none_is_not_read(tmp_path, office, storage):
    from dataclasses import replace

    from qada_gtsam.rss_log import ImuTrack
    from qada_gtsam.tools.bags.salvage import read_mcap_chunks

    stamps = office.log.ground_truth.stamps_ns
    imu = ImuTrack(stamps, np.zeros((stamps.size, 3)), np.ones((stamps.size, 3)))
    path = write_bag(_bag_path(tmp_path, storage), replace(office.log, imu=imu), storage=storage)
    rss_only = Topics(ground_truth=None, imu=None)
    back = read_bag(path, rss_only)
    assert _same_rss(office.log, back) and back.imu is None and back.ground_truth is None
    assert not back.skipped  # the messages left unread are neither lost nor unreadable
    assert read_bag(path, Topics(ground_truth=None)).imu is not None
    if storage == "mcap":  # the chunk-by-chunk reader leaves them out too
        salvaged = read_mcap_chunks(path, rss_only, None).log
        assert _same_rss(office.log, salvaged) and salvaged.imu is None
        assert salvaged.ground_truth is None


def _msgdef_with_dependencies(name: str) -> str:
    """A ROS 2 concatenated message definition, built from the .msg text alone."""
    separator = "=" * 80
    header = "builtin_interfaces/Time stamp\nstring frame_id\n"
    time = "int32 sec\nuint32 nanosec\n"
    return (qada_msg_definitions()[name] + f"{separator}\nMSG: std_msgs/Header\n{header}"
            + f"{separator}\nMSG: builtin_interfaces/Time\n{time}")


def test_reads_an_mcap_written_by_the_low_level_writer_from_the_msg_text(tmp_path, office):
    from mcap_ros2.writer import Writer

    path = tmp_path / "foreign.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream)
        schema = writer.register_msgdef("qada_msgs/msg/QuadRssArray",
                                        _msgdef_with_dependencies("qada_msgs/msg/QuadRssArray"))
        for epoch in office.log.epochs:
            stamp = {"sec": epoch.stamp_ns // 1_000_000_000, "nanosec": epoch.stamp_ns % 1_000_000_000}
            writer.write_message("/qada/rss", schema,
                                 {"header": {"stamp": stamp, "frame_id": "rx"},
                                  "led_ids": epoch.led_ids.tolist(),
                                  "rss": epoch.rss.ravel().tolist()},
                                 log_time=epoch.stamp_ns, publish_time=epoch.stamp_ns)
        writer.finish()
    back = read_bag(path)
    assert _same_rss(office.log, back)
    assert back.ground_truth is None


def test_reads_a_bag_without_embedded_message_definitions(tmp_path, office):
    """ROS 2 bags recorded before Iron carry no definitions: ours and the standard ones are used."""
    folder = write_bag(tmp_path / "old", office.log, storage="sqlite3")
    (database,) = folder.glob("*.db3")
    with sqlite3.connect(database) as connection:
        connection.execute("DELETE FROM message_definitions WHERE topic_type LIKE 'qada_msgs/%'")
    back = read_bag(folder)
    assert _same_rss(office.log, back)
    assert back.ground_truth is not None


def test_a_missing_topic_lists_the_topics_the_bag_has(tmp_path, office):
    path = write_bag(tmp_path / "bag", office.log)
    with pytest.raises(BagError, match=r"no topic '/rss'.*/qada/rss \(qada_msgs/msg/QuadRssArray\)"
                                       r".*--rss-topic"):
        read_bag(path, Topics(rss="/rss"))
    with pytest.raises(BagError, match="carries geometry_msgs/msg/PoseStamped"):
        read_bag(path, Topics(rss="/ground_truth/pose"))


@pytest.mark.parametrize("storage", BAG_FORMATS)
def test_a_truncated_bag_is_a_clear_error(tmp_path, office, storage):
    path = write_bag(_bag_path(tmp_path, storage), office.log, storage=storage)
    data_file = path if storage == "ros1" else next(p for p in path.iterdir()
                                                    if p.suffix in (".mcap", ".db3"))
    content = data_file.read_bytes()
    data_file.write_bytes(content[: len(content) // 3])
    with pytest.raises(BagError, match="truncated or corrupt"):
        read_bag(path)


def test_garbage_is_a_clear_error(tmp_path):
    path = tmp_path / "garbage.bag"
    path.write_bytes(b"not a bag at all" * 100)
    with pytest.raises(BagError, match="cannot read the bag"):
        read_bag(path)
    with pytest.raises(FileNotFoundError):
        read_bag(tmp_path / "missing.mcap")


def test_writing_refuses_an_existing_bag_unless_forced(tmp_path, office):
    path = write_bag(tmp_path / "bag", office.log)
    with pytest.raises(FileExistsError, match="--force"):
        write_bag(path, office.log)
    write_bag(path, office.log, overwrite=True)
    (tmp_path / "folder").mkdir()
    with pytest.raises(FileExistsError, match="not a ROS 2 bag"):
        write_bag(tmp_path / "folder", office.log, overwrite=True)
    with pytest.raises(ValueError, match=r"\.bag file"):
        write_bag(tmp_path / "x.mcap", office.log, storage="ros1")


def test_bad_samples_are_counted_per_reason_and_nothing_else_is_lost():
    simulated = bench_log(np.random.default_rng(0), poses=2, epochs_per_pose=3)
    epochs = list(simulated.log.epochs)
    noise = simulated.receiver.noise_std
    first = epochs[0]
    bad_rss = first.rss.copy()
    bad_rss[0, 1] = np.nan
    bad_rss[1, 2] = np.inf
    bad_rss[2, 0] = -1e-3  # far below the noise: a fault
    bad_rss[3, 3] = -0.5 * noise  # noise on a dark quadrant
    ids = first.led_ids.copy()
    ids[4] = 999  # not in the map
    ids[5] = ids[6]  # the same LED twice
    epochs[0] = RssEpoch(first.stamp_ns, ids, bad_rss)
    epochs.insert(2, RssEpoch(epochs[1].stamp_ns, epochs[1].led_ids, epochs[1].rss))  # duplicate
    epochs.insert(4, RssEpoch(epochs[0].stamp_ns - 1, epochs[3].led_ids, epochs[3].rss))  # older
    data = log_epochs(RssLog(epochs, skipped={Skip.MALFORMED.value: 2}), simulated.led_map,
                      simulated.receiver)
    assert data.skipped == {"malformed_message": 2, "non_finite_rss": 2, "negative_rss": 1,
                            "unknown_led": 1, "duplicate_led": 1, "duplicate_stamp": 1,
                            "non_monotonic_stamp": 1}
    assert data.unusable.get("dark_quadrant", 0) >= 1
    assert data.unknown_led_ids == [999]
    assert len(data.epochs) == len(simulated.log.epochs)
    assert np.all(np.diff(data.stamps_ns) > 0)
    assert len(data.epochs[0]) == len(first.led_ids) - 6  # 5 rows skipped, 1 dark
    summary = data.summary()
    for words in ("non finite rss", "negative rss", "unknown led", "duplicate stamp",
                  "non monotonic stamp", "unknown LED ids [999]"):
        assert words in summary


def test_a_log_of_unknown_leds_is_an_error_that_names_the_map():
    simulated = bench_log(np.random.default_rng(0), poses=2, epochs_per_pose=1)
    foreign = RssLog([RssEpoch(e.stamp_ns, e.led_ids + 1000, e.rss) for e in simulated.log.epochs])
    with pytest.raises(ValueError, match=r"none of the logged LED ids.*--leds"):
        log_epochs(foreign, simulated.led_map, simulated.receiver)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_the_direct_cdr_decoders_read_what_rosbags_deserializes(tmp_path, office, storage,
                                                                monkeypatch):
    from qada_gtsam.tools.bags import reader

    path = write_bag(_bag_path(tmp_path, storage), office.log, storage=storage)
    fast = read_bag(path)
    monkeypatch.setattr(reader, "fast_decoders", lambda *args: {})
    generic = read_bag(path)
    assert _same_rss(fast, generic) and fast.skipped == generic.skipped
    np.testing.assert_array_equal(fast.ground_truth.world_t_rx, generic.ground_truth.world_t_rx)
    np.testing.assert_array_equal(fast.ground_truth.world_R_rx, generic.ground_truth.world_R_rx)


def test_the_direct_imu_decoder_and_its_refusals():
    from qada_gtsam.tools.bags import cdr
    from qada_gtsam.tools.bags.topics import typestore

    store = typestore(2)
    Imu = store.types["sensor_msgs/msg/Imu"]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    Vector3 = store.types["geometry_msgs/msg/Vector3"]
    Quaternion = store.types["geometry_msgs/msg/Quaternion"]
    message = Imu(Header(Time(12, 345), "imu_link"), Quaternion(0.0, 0.0, 0.0, 1.0),
                  np.arange(9.0), Vector3(0.1, -0.2, 0.3), np.zeros(9), Vector3(1.0, 2.0, 9.8),
                  np.ones(9))
    raw = store.serialize_cdr(message, "sensor_msgs/msg/Imu")
    stamp, rate, accel = cdr.imu(raw)
    assert stamp == 12_000_000_345
    np.testing.assert_array_equal(rate, [0.1, -0.2, 0.3])
    np.testing.assert_array_equal(accel, [1.0, 2.0, 9.8])
    assert cdr.imu(raw[:-16]) is None  # cut short
    assert cdr.imu(b"\x01\x00" + bytes(raw[2:])) is None  # big-endian: left to rosbags
    assert cdr.quad_rss_array(raw) is None  # another type's layout


def test_a_cut_off_mcap_yields_the_epochs_before_the_cut_with_the_loss_counted(tmp_path):
    """A recording cut at half its size (no summary, no footer) is read up to the cut."""
    simulated = office_circle_log(np.random.default_rng(8), duration_s=120.0)  # six chunks
    path = write_bag(tmp_path / "whole", simulated.log, storage="mcap")
    data = next(path.glob("*.mcap")).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    log = read_bag(cut)
    assert 0.4 * len(simulated.log) <= len(log) < len(simulated.log)
    assert _same_rss(RssLog(simulated.log.epochs[:len(log)]), log)  # what was read is intact
    assert log.skipped[Skip.UNREADABLE] > 0 and "cut off" in log.broken_off
    cut.write_bytes(data[:200])  # nothing but the header: still a clear refusal
    with pytest.raises(BagError, match="truncated or corrupt"):
        read_bag(cut)
