"""``qada track --follow`` (issue 26, part 2): a recording read while it is written gives the
poses of the offline ``qada track`` of the finished file, each pose written whole at once; the
end at the idle timeout, at SIGTERM and after ``kill -9`` leaves whole lines; bad input is one
line. The latency is measured by ``python -m qada_gtsam.tools.follow_latency``, not here."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from qada_gtsam.config import save_led_map, save_receiver
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.tools.bags import write_bag
from qada_gtsam.tools.bags.follow import McapFollower
from qada_gtsam.tools.bags.live_writer import write_live
from qada_gtsam.tools.trajectory_files import read_covariances, read_tum
from tests.helpers import qada

#: The follower's poses and the offline run's agree to this (m, and quaternion components).
SAME = 1e-9


@cache
def office(duration_s: float = 4.0):
    return office_circle_log(np.random.default_rng(11), duration_s=duration_s)


@pytest.fixture
def files(tmp_path):
    simulated = office()
    save_led_map(simulated.led_map, tmp_path / "office.leds.yaml")
    save_receiver(simulated.receiver, tmp_path / "office.receiver.yaml")
    return tmp_path


def track(files: Path, recording: Path, output: str, *extra) -> int:
    return qada("track", recording, "--leds", files / "office.leds.yaml", "--receiver",
                files / "office.receiver.yaml", "-o", files / output, *extra)


def assert_same_track(files: Path, live: str, offline: str) -> None:
    """The two TUM files (and sidecars) hold the same stamps and agree to :data:`SAME`."""
    a, b = read_tum(files / live), read_tum(files / offline)
    assert a.stamps_ns.tolist() == b.stamps_ns.tolist()
    assert np.abs(a.world_t_rx - b.world_t_rx).max() <= SAME
    assert np.abs(a.world_R_rx - b.world_R_rx).max() <= 10 * SAME  # via 9-decimal quaternions
    ca = read_covariances(files / live.replace(".tum", ".cov.csv"))
    cb = read_covariances(files / offline.replace(".tum", ".cov.csv"))
    assert [c is None for c in ca] == [c is None for c in cb]  # (ISAM2's warm-up: none)
    ca, cb = (np.array([c for c in side if c is not None]) for side in (ca, cb))
    assert ca.shape == cb.shape and np.allclose(ca, cb, rtol=1e-8, atol=0)


@pytest.mark.parametrize(("mode", "chunk_size"), [("isam2", None), ("fixed-lag", 3000),
                                                  ("ekf", None)])
def test_follow_while_written_gives_the_offline_poses(files, mode, chunk_size):
    """A thread writes a 4 s office log at 8x its pace (no chunks, or chunks of 3 kB) while
    ``--follow`` runs; then the offline run of the finished file: the same poses."""
    recording = files / "live.mcap"
    writer = threading.Thread(target=write_live, args=(recording, office().log), kwargs={
        "speed": 8.0, "chunk_size": chunk_size, "start_delay_s": 0.3})
    writer.start()
    try:
        assert track(files, recording, "live.tum", "--mode", mode, "--follow",
                     "--idle-timeout", "3") == 0
    finally:
        writer.join()
    assert track(files, recording, "offline.tum", "--mode", mode) == 0
    assert_same_track(files, "live.tum", "offline.tum")


def test_follow_reads_a_rosbags_recording_and_ends_at_the_idle_timeout(files, capsys):
    """rosbags' mcap writer (``write_bag``), the folder given: read whole; a file cut after its
    last chunk (no data end) ends at the idle timeout with the same poses."""
    bag = write_bag(files / "office", office().log, storage="mcap")
    assert track(files, bag, "folder.tum", "--mode", "isam2", "--follow", "--idle-timeout",
                 "0.5") == 0
    assert "ended at the recording's end" in capsys.readouterr().out
    assert track(files, bag, "offline.tum", "--mode", "isam2") == 0
    assert_same_track(files, "folder.tum", "offline.tum")
    cut = files / "cut.mcap"
    write_live(cut, office().log, speed=None, finish=False)
    assert track(files, cut, "cut.tum", "--mode", "isam2", "--follow", "--idle-timeout",
                 "0.5") == 0
    assert "0.5 s without new data" in capsys.readouterr().out
    assert_same_track(files, "cut.tum", "offline.tum")


@pytest.mark.parametrize("chunk_size", [None, 2000])
def test_a_record_is_read_once_it_is_whole(files, chunk_size):
    """The file grown a few bytes at a time: each message is returned once its record (or its
    chunk's) is whole, never a part of one, and none twice."""
    whole = files / "whole.mcap"
    write_live(whole, office(1.0).log, speed=None, chunk_size=chunk_size)
    data = whole.read_bytes()
    growing = files / "growing.mcap"
    follower = McapFollower(growing)
    assert follower.poll() == []  # no file yet
    read = []
    with growing.open("wb") as stream:
        for start in range(0, len(data), 97):
            stream.write(data[start:start + 97])
            stream.flush()
            read += follower.poll()
    assert follower.ended
    assert [m.stamp_ns for m in read] == [e.stamp_ns for e in office(1.0).log.epochs]
    assert all(np.array_equal(m.rss.reshape(-1, 4), e.rss)
               for m, e in zip(read, office(1.0).log.epochs, strict=True))


def _follower(files: Path, recording: Path) -> subprocess.Popen:
    """``qada track --follow`` in its own process."""
    environment = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "qada_gtsam.tools.cli", "track", str(recording), "--leds",
         str(files / "office.leds.yaml"), "--receiver", str(files / "office.receiver.yaml"),
         "--mode", "ekf", "-o", str(files / "live.tum"), "--out-bag", str(files / "poses.mcap"),
         "--follow", "--idle-timeout", "20"],
        env=environment, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_lines(path: Path, lines: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and path.read_bytes().count(b"\n") > lines:
            return
        time.sleep(0.05)
    raise AssertionError(f"{path} did not reach {lines} lines")


def _whole_lines(files: Path) -> int:
    """The TUM and its sidecar hold whole lines only, each pose with its covariance row."""
    text = (files / "live.tum").read_bytes()
    assert text.endswith(b"\n")
    poses = read_tum(files / "live.tum")
    covariances = (files / "live.cov.csv").read_bytes()
    assert covariances.endswith(b"\n") and covariances.count(b"\n") - 1 >= len(poses.stamps_ns)
    return len(poses.stamps_ns)


def _pose_messages(files: Path) -> tuple[list[int], list[int] | None]:
    """The stamps of the pose bag's messages as the mcap library reads them record by record,
    and as rosbags reads them (``None`` when the file lacks its end: a kill inside a write)."""
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader
    from rosbags.highlevel import AnyReader

    from qada_gtsam.tools.bags.topics import typestore

    path = files / "poses.mcap"
    scanned = []
    with path.open("rb") as stream:
        try:
            for _, _, message in NonSeekingReader(stream).iter_messages(log_time_order=False):
                scanned.append(message.log_time)
        except EndOfFile:
            pass
    if not path.read_bytes().endswith(b"\x89MCAP0\r\n"):
        return scanned, None
    with AnyReader([path], default_typestore=typestore(2)) as reader:
        stamps = []
        for connection, _, raw in reader.messages():
            header = reader.deserialize(raw, connection.msgtype).header
            stamps.append(header.stamp.sec * 1_000_000_000 + header.stamp.nanosec)
    return scanned, stamps


@pytest.mark.parametrize("stop", [signal.SIGKILL, signal.SIGTERM])
def test_killed_or_stopped_the_files_hold_whole_lines(files, stop):
    """A 12 s recording written at twice its pace; the follower killed (``kill -9``) or
    stopped (SIGTERM, then exit 0 with its summary) once 60 poses are out: the TUM holds whole
    lines, the pose bag every pose of the TUM (it is written first), read by the mcap library
    and by rosbags."""
    recording = files / "slow.mcap"
    writer = threading.Thread(target=write_live, args=(recording, office(12.0).log),
                              kwargs={"speed": 2.0})
    writer.start()
    process = _follower(files, recording)
    try:
        _wait_for_lines(files / "live.tum", 60)
        process.send_signal(stop)
        stdout, stderr = process.communicate(timeout=20)
    finally:
        process.kill()
        writer.join()
    if stop == signal.SIGTERM:
        assert process.returncode == 0, stderr
        assert "ended at stopped by SIGTERM" in stdout
    else:
        assert process.returncode == -signal.SIGKILL
    poses = _whole_lines(files)
    assert poses >= 60
    tum = read_tum(files / "live.tum").stamps_ns.tolist()
    scanned, stamps = _pose_messages(files)
    assert scanned[:poses] == tum and len(scanned) - poses in (0, 1)
    assert stamps == scanned or (stop == signal.SIGKILL and stamps is None)


def test_bad_input_is_one_line(files, capsys):
    recording = files / "done.mcap"
    write_live(recording, office(1.0).log, speed=None)
    capsys.readouterr()
    cases = [
        (("--follow", "--imu", files / "office.leds.yaml", "--robust", "huber"),
         "--follow --imu runs the inertial trackers"),
        (("--follow", "--mode", "smooth"), "--follow runs the online trackers: give --mode"),
        (("--idle-timeout", "2"), "--idle-timeout and --out-bag go with --follow"),
        (("--follow", "--idle-timeout", "0"), "--idle-timeout must be > 0 s"),
    ]
    for extra, message in cases:
        if "smooth" not in extra:
            extra = ("--mode", "isam2", *extra)
        assert track(files, recording, "bad.tum", *extra) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and "Traceback" not in err
    (files / "x.db3").write_bytes(b"")
    assert track(files, files / "x.db3", "bad.tum", "--mode", "ekf", "--follow") == 2
    assert "not followed" in capsys.readouterr().err
    (files / "not.mcap").write_bytes(b"hello, world, not an mcap")
    assert track(files, files / "not.mcap", "bad.tum", "--mode", "ekf", "--follow",
                 "--idle-timeout", "1") == 2
    err = capsys.readouterr().err
    assert "is not an mcap file" in err and err.count("error:") == 1
    assert not (files / "bad.tum").exists()
    (files / "taken.tum").write_text("mine\n")
    assert track(files, recording, "taken.tum", "--mode", "ekf", "--follow") == 2
    assert "exists; choose another output or pass --force" in capsys.readouterr().err
    assert (files / "taken.tum").read_text() == "mine\n"


def test_the_pose_bag_holds_the_tum_poses_and_ros_covariances(files):
    """``--out-bag``: rosbags reads one PoseWithCovarianceStamped per TUM line, the same pose,
    frame ``world``, the covariance ``J C J^T`` of the sidecar's; ``J`` maps GTSAM's right
    perturbation to the world-frame position and rotation errors (checked by perturbing)."""
    import gtsam
    from rosbags.highlevel import AnyReader
    from scipy.spatial.transform import Rotation

    from qada_gtsam.tools.bags.pose_bag import ros_covariance
    from qada_gtsam.tools.bags.topics import typestore

    recording = files / "done.mcap"
    write_live(recording, office(2.0).log, speed=None)
    assert track(files, recording, "live.tum", "--mode", "isam2", "--follow", "--out-bag",
                 files / "poses.mcap", "--idle-timeout", "1") == 0
    tum = read_tum(files / "live.tum")
    covariances = read_covariances(files / "live.cov.csv")
    with AnyReader([files / "poses.mcap"], default_typestore=typestore(2)) as reader:
        assert [c.topic for c in reader.connections] == ["/qada/pose"]
        messages = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert len(messages) == len(tum.stamps_ns)
    for message, stamp, rotation, position, covariance in zip(
            messages, tum.stamps_ns, tum.world_R_rx, tum.world_t_rx, covariances, strict=True):
        assert message.header.frame_id == "world"
        assert message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec == stamp
        pose = message.pose.pose
        assert np.allclose([pose.position.x, pose.position.y, pose.position.z], position,
                           atol=SAME)
        quaternion = [pose.orientation.x, pose.orientation.y, pose.orientation.z,
                      pose.orientation.w]
        assert np.allclose(Rotation.from_quat(quaternion).as_matrix(), rotation, atol=1e-8)
        expected = ros_covariance(rotation, covariance)  # from the files' 9 digits
        assert np.allclose(message.pose.covariance, expected, rtol=0,
                           atol=1e-7 * np.abs(expected).max())
    pose = gtsam.Pose3(gtsam.Rot3(tum.world_R_rx[0]), gtsam.Point3(*tum.world_t_rx[0]))
    xi = np.array([1e-6, -2e-6, 3e-6, 4e-6, -5e-6, 6e-6])
    moved = pose.retract(xi)
    error = np.concatenate([np.asarray(moved.translation()) - np.asarray(pose.translation()),
                            Rotation.from_matrix(moved.rotation().matrix()
                                                 @ pose.rotation().matrix().T).as_rotvec()])
    jacobian = ros_covariance(pose.rotation().matrix(), np.eye(6))  # J J^T: J is orthogonal
    assert np.allclose(jacobian.reshape(6, 6), np.eye(6))
    rotation = pose.rotation().matrix()
    assert np.allclose(error, np.concatenate([rotation @ xi[3:], rotation @ xi[:3]]), atol=1e-10)


def test_a_damaged_chunk_is_counted_and_passed_over(files, capsys):
    """One chunk's compressed bytes garbled: the follower counts it, reads the other chunks, and
    ``--follow`` says so in one line and writes the poses of the rest."""
    from mcap.reader import make_reader

    recording = files / "damaged.mcap"
    write_live(recording, office(2.0).log, speed=None, chunk_size=3000)
    with recording.open("rb") as stream:
        chunks = [index for index in make_reader(stream).get_summary().chunk_indexes]
    data = bytearray(recording.read_bytes())
    middle = chunks[len(chunks) // 2]
    start = middle.chunk_start_offset + middle.chunk_length - middle.compressed_size
    data[start:start + 16] = b"\xff" * 16
    recording.write_bytes(bytes(data))
    follower = McapFollower(recording)
    read = []
    while batch := follower.poll():
        read += batch
    assert follower.counts.damaged_chunks == 1 and follower.ended
    assert 0 < len(read) < len(office(2.0).log.epochs)
    capsys.readouterr()
    assert track(files, recording, "damaged.tum", "--mode", "ekf", "--follow") == 0
    err = capsys.readouterr().err
    assert f"warning: {recording}: 1 damaged chunks" in err and "Traceback" not in err
    assert len(read_tum(files / "damaged.tum").stamps_ns) > 0


def test_single_led_messages_are_grouped_into_epochs(files):
    """``QuadRss`` messages, one per LED (rosbags' writer, ``per_led``): grouped by stamp, each
    epoch out when the next stamp's first message arrives, the last at the end; the offline
    poses."""
    bag = write_bag(files / "per_led", office(2.0).log, storage="mcap", per_led=True)
    assert track(files, bag, "per_led.tum", "--mode", "ekf", "--follow", "--idle-timeout",
                 "0.5") == 0
    assert track(files, bag, "offline.tum", "--mode", "ekf") == 0
    assert_same_track(files, "per_led.tum", "offline.tum")


@cache
def office_with_imu(duration_s: float = 4.0):
    from qada_gtsam.benchmarks.inertial import sample_imu

    return office_circle_log(np.random.default_rng(11), duration_s=duration_s,
                             imu=sample_imu())


@pytest.mark.parametrize("mode", ["ekf", "isam2"])
def test_follow_with_the_imu_gives_the_offline_inertial_tracker(tmp_path, mode):
    """RSS and IMU written into one mcap at 8x the log's pace while ``--follow --imu`` runs: the
    poses of the offline ``qada track --imu`` of the finished file, every epoch posed (ISAM2's
    warm-up window at its end)."""
    from importlib.resources import files as package_files

    simulated = office_with_imu()
    save_led_map(simulated.led_map, tmp_path / "office.leds.yaml")
    save_receiver(simulated.receiver, tmp_path / "office.receiver.yaml")
    imu_file = package_files("qada_gtsam.datasets") / "imu" / "mems_200hz.yaml"
    recording = tmp_path / "live.mcap"
    writer = threading.Thread(target=write_live, args=(recording, simulated.log), kwargs={
        "speed": 8.0, "start_delay_s": 0.3})
    writer.start()
    try:
        assert track(tmp_path, recording, "live.tum", "--mode", mode, "--imu", imu_file,
                     "--follow", "--idle-timeout", "3") == 0
    finally:
        writer.join()
    assert track(tmp_path, recording, "offline.tum", "--mode", mode, "--imu", imu_file) == 0
    assert_same_track(tmp_path, "live.tum", "offline.tum")
    assert len(read_tum(tmp_path / "live.tum").stamps_ns) == len(simulated.log.epochs)
