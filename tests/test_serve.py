"""``qada serve`` (issue 26, part 4): on loopback, a Zenoh peer in the test publishes the CDR
RSS messages of a short simulated office log (a malformed payload, a duplicate and a message
out of order among them) and receives CDR poses equal to the offline ``qada track``'s; the bad
input is counted, the run ends at SIGINT with exit 0. No multicast scouting: the server
listens on a free loopback port, the test's peer connects to it."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from functools import cache

import numpy as np
import pytest
import zenoh
from scipy.spatial.transform import Rotation

from qada_gtsam.config import save_led_map, save_receiver
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.tools.bags import write_bag
from qada_gtsam.tools.bags.pose_bag import POSE_COVARIANCE_TYPE, ros_covariance
from qada_gtsam.tools.bags.topics import RSS_ARRAY_TYPE, typestore
from qada_gtsam.tools.trajectory_files import read_covariances, read_tum
from qada_gtsam.tools.zenoh_transport import decode_rss, key_expression
from tests.helpers import qada

#: Positions agree to this (m); rotations to twice it (rad), the TUM's 9-decimal quaternions.
SAME = 1e-9


@cache
def office():
    return office_circle_log(np.random.default_rng(11), duration_s=3.0)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _rss_payload(epoch) -> bytes:
    """One epoch's ``QuadRssArray`` as CDR, serialized as ``write_bag`` does."""
    store = typestore(2)
    types = store.types
    stamp = types["builtin_interfaces/msg/Time"](sec=epoch.stamp_ns // 1_000_000_000,
                                                 nanosec=epoch.stamp_ns % 1_000_000_000)
    message = types[RSS_ARRAY_TYPE](
        header=types["std_msgs/msg/Header"](stamp=stamp, frame_id="qada_rx"),
        led_ids=np.asarray(epoch.led_ids, dtype=np.uint32),
        rss=np.asarray(epoch.rss, dtype=np.float64).ravel())
    return bytes(store.serialize_cdr(message, RSS_ARRAY_TYPE))


def _rss_payloads() -> list[bytes]:
    """The log's ``QuadRssArray`` messages as CDR."""
    return [_rss_payload(epoch) for epoch in office().log.epochs]


def test_key_expressions_are_the_bridges():
    assert key_expression("/qada/pose") == "qada/pose"
    assert key_expression("/qada/rss", "/bot1") == "bot1/qada/rss"
    assert key_expression("/qada/rss", "/fleet/bot1/") == "fleet/bot1/qada/rss"
    for topic, namespace in (("qada/rss", "/"), ("/qada/*", "/"), ("/qada/rss", "bot1")):
        with pytest.raises(ValueError, match="absolute ROS 2 name"):
            key_expression(topic, namespace)


def test_rss_payloads_decode_and_garbage_does_not():
    payloads = _rss_payloads()
    first = decode_rss(payloads[0])
    epoch = office().log.epochs[0]
    assert first.stamp_ns == epoch.stamp_ns and first.led_ids.tolist() == list(epoch.led_ids)
    assert np.array_equal(first.rss.reshape(-1, 4), epoch.rss)
    for garbage in (b"", b"\x00\x01\x00\x00garbage", payloads[0][:-9], b"\xff" * 64):
        assert decode_rss(garbage) is None


def _serve(tmp_path, port: int, *extra: str) -> subprocess.Popen:
    environment = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "qada_gtsam.tools.cli", "serve", "--leds",
         str(tmp_path / "office.leds.yaml"), "--receiver", str(tmp_path / "office.receiver.yaml"),
         "--listen", f"tcp/127.0.0.1:{port}", "--no-scouting", "--namespace", "/bot1", "--json",
         *(extra or ("--mode", "isam2"))],
        env=environment, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _peer_config(port: int) -> zenoh.Config:
    """A Zenoh peer that connects to the server's loopback port only."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def _interrupted(server: subprocess.Popen, subscriber) -> tuple[str, str]:
    """Ctrl-C to the server; its output once it has ended."""
    server.send_signal(signal.SIGINT)
    out, err = server.communicate(timeout=20.0)
    subscriber.undeclare()
    return out, err


def _closed(session, server: subprocess.Popen) -> None:
    """The test's session closed and the server gone, whatever happened."""
    if session is not None:
        session.close()
    if server.poll() is None:
        server.kill()
        server.communicate()


def _wait(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def test_serve_publishes_the_offline_poses_and_counts_bad_input(tmp_path):
    simulated = office()
    save_led_map(simulated.led_map, tmp_path / "office.leds.yaml")
    save_receiver(simulated.receiver, tmp_path / "office.receiver.yaml")
    bag = write_bag(tmp_path / "office", simulated.log, storage="mcap")
    assert qada("track", bag, "--leds", tmp_path / "office.leds.yaml", "--receiver",
                tmp_path / "office.receiver.yaml", "--mode", "isam2", "-o",
                tmp_path / "offline.tum") == 0
    offline = read_tum(tmp_path / "offline.tum")
    covariances = np.array(read_covariances(tmp_path / "offline.cov.csv"))

    port = _free_port()
    server = _serve(tmp_path, port)
    received: list[bytes] = []
    lock = threading.Lock()

    def on_pose(sample) -> None:
        with lock:
            received.append(sample.payload.to_bytes())

    config = _peer_config(port)
    session = None
    try:
        _wait(lambda: _listening(port) or server.poll() is not None, 20.0, "the server")
        assert server.poll() is None, server.communicate()
        session = zenoh.open(config)
        subscriber = session.declare_subscriber("bot1/qada/pose", on_pose)
        publisher = session.declare_publisher(
            "bot1/qada/rss", congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE)
        _wait(lambda: publisher.matching_status, 20.0, "the server's RSS subscriber")
        payloads = _rss_payloads()
        for index, payload in enumerate(payloads):
            publisher.put(payload)
            if index == 10:
                publisher.put(b"\x00\x01\x00\x00 not a QuadRssArray")  # malformed
                publisher.put(payloads[10])  # a duplicate
                publisher.put(payloads[5])  # out of order beyond the window (0)
        _wait(lambda: len(received) >= offline.stamps_ns.size, 20.0, "the poses")
        out, err = _interrupted(server, subscriber)
    finally:
        _closed(session, server)
    assert server.returncode == 0, err
    assert "Traceback" not in err
    summary = json.loads(out)
    assert summary["undecodable"] == 1 and summary["skipped"] == {
        "duplicate_stamp": 1, "non_monotonic_stamp": 1}
    assert summary["messages"] == len(payloads) + 2
    assert summary["published"] == len(received) == offline.stamps_ns.size
    assert summary["ended"] == "stopped by SIGINT"

    store = typestore(2)
    poses = [store.deserialize_cdr(raw, POSE_COVARIANCE_TYPE) for raw in received]
    stamps = [int(p.header.stamp.sec) * 1_000_000_000 + int(p.header.stamp.nanosec)
              for p in poses]
    assert stamps == offline.stamps_ns.tolist()
    assert all(p.header.frame_id == "world" for p in poses)
    position = np.array([[p.pose.pose.position.x, p.pose.pose.position.y,
                          p.pose.pose.position.z] for p in poses])
    assert np.abs(position - offline.world_t_rx).max() <= SAME
    rotation = Rotation.from_quat([[p.pose.pose.orientation.x, p.pose.pose.orientation.y,
                                    p.pose.pose.orientation.z, p.pose.pose.orientation.w]
                                   for p in poses])
    angles = (rotation.inv() * Rotation.from_matrix(offline.world_R_rx)).magnitude()
    assert angles.max() <= 2 * SAME
    expected = np.array([ros_covariance(R, c.reshape(6, 6)) for R, c in
                         zip(rotation.as_matrix(), covariances, strict=True)])
    got = np.array([p.pose.covariance for p in poses])
    assert np.allclose(got, expected, rtol=1e-6, atol=1e-15)


def _listening(port: int) -> bool:
    """Whether something accepts connections on the loopback port."""
    with socket.socket() as probe:
        probe.settimeout(0.2)
        return probe.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.parametrize("mode", ["ekf", "fixed-lag"])
def test_serve_with_the_imu_publishes_the_offline_inertial_poses(tmp_path, mode):
    """RSS and IMU published on their keys in time order (the IMU at 200 Hz, a malformed IMU
    payload among them): the poses of ``qada track --imu`` on the same log (the fixed-lag
    smoother's warm-up window published at its end)."""
    from importlib.resources import files

    from qada_gtsam.benchmarks.inertial import sample_imu
    from qada_gtsam.inertial.ekf import IMU_MESSAGE, time_ordered
    from qada_gtsam.tools.bags.live_writer import imu_payload

    simulated = office_circle_log(np.random.default_rng(11), duration_s=3.0, imu=sample_imu())
    imu_file = files("qada_gtsam.datasets") / "imu" / "mems_200hz.yaml"
    save_led_map(simulated.led_map, tmp_path / "office.leds.yaml")
    save_receiver(simulated.receiver, tmp_path / "office.receiver.yaml")
    bag = write_bag(tmp_path / "office", simulated.log, storage="mcap")
    assert qada("track", bag, "--leds", tmp_path / "office.leds.yaml", "--receiver",
                tmp_path / "office.receiver.yaml", "--mode", mode, "--imu", imu_file, "-o",
                tmp_path / "offline.tum") == 0
    offline = read_tum(tmp_path / "offline.tum")
    port = _free_port()
    server = _serve(tmp_path, port, "--mode", mode, "--imu", str(imu_file))
    received: list[bytes] = []
    config = _peer_config(port)
    session = None
    imu = simulated.log.imu
    try:
        _wait(lambda: _listening(port) or server.poll() is not None, 20.0, "the server")
        assert server.poll() is None, server.communicate()
        session = zenoh.open(config)
        subscriber = session.declare_subscriber("bot1/qada/pose",
                                                lambda sample: received.append(
                                                    sample.payload.to_bytes()))
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK,
                    "reliability": zenoh.Reliability.RELIABLE}
        rss_out = session.declare_publisher("bot1/qada/rss", **reliable)
        imu_out = session.declare_publisher("bot1/imu", **reliable)
        _wait(lambda: rss_out.matching_status.matching and imu_out.matching_status.matching,
              20.0, "the server's subscribers")
        payloads = [_rss_payload(epoch) for epoch in simulated.log.epochs]
        stamps = np.array([epoch.stamp_ns for epoch in simulated.log.epochs])
        for kind, row in time_ordered(stamps, np.asarray(imu.stamps_ns)):
            if kind == IMU_MESSAGE:
                imu_out.put(imu_payload(int(imu.stamps_ns[row]), imu.angular_velocity[row],
                                        imu.linear_acceleration[row]))
                if row == 40:
                    imu_out.put(b"\x00\x01\x00\x00 not an Imu")
            else:
                rss_out.put(payloads[row])
            time.sleep(0.0005)  # the two keys' samples arrive in the order they were sent
        _wait(lambda: len(received) >= offline.stamps_ns.size, 30.0, "the poses")
        out, err = _interrupted(server, subscriber)
    finally:
        _closed(session, server)
    assert server.returncode == 0, err
    summary = json.loads(out)
    assert summary["undecodable"] == 1 and summary["published"] == offline.stamps_ns.size
    poses = [typestore(2).deserialize_cdr(raw, POSE_COVARIANCE_TYPE) for raw in received]
    assert [int(p.header.stamp.sec) * 1_000_000_000 + int(p.header.stamp.nanosec)
            for p in poses] == offline.stamps_ns.tolist()
    position = np.array([[p.pose.pose.position.x, p.pose.pose.position.y,
                          p.pose.pose.position.z] for p in poses])
    assert np.abs(position - offline.world_t_rx).max() <= SAME


def test_serve_refuses_the_imu_and_bad_names_in_one_line(tmp_path, capsys):
    simulated = office()
    save_led_map(simulated.led_map, tmp_path / "office.leds.yaml")
    save_receiver(simulated.receiver, tmp_path / "office.receiver.yaml")
    base = ("serve", "--leds", tmp_path / "office.leds.yaml", "--receiver",
            tmp_path / "office.receiver.yaml", "--no-scouting")
    cases = [(("--imu", tmp_path / "office.leds.yaml", "--robust", "huber"),
              "qada serve --imu runs the inertial trackers"),
             (("--namespace", "bot1"), "absolute ROS 2 name"),
             (("--mode", "smooth"), "--mode must be one of"),
             (("--listen", "bogus"), "Zenoh configuration refused")]
    for extra, message in cases:
        assert qada(*base, *extra) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_sigterm_ends_an_idle_serve_with_its_summary(tmp_path):
    """No data at all: SIGTERM still ends the run with exit 0 and the one-line summary."""
    simulated = office()
    save_led_map(simulated.led_map, tmp_path / "office.leds.yaml")
    save_receiver(simulated.receiver, tmp_path / "office.receiver.yaml")
    port = _free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "qada_gtsam.tools.cli", "serve", "--leds",
         str(tmp_path / "office.leds.yaml"), "--receiver", str(tmp_path / "office.receiver.yaml"),
         "--mode", "ekf", "--listen", f"tcp/127.0.0.1:{port}", "--no-scouting"],
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        _wait(lambda: _listening(port) or server.poll() is not None, 20.0, "the server")
        server.send_signal(signal.SIGTERM)
        out, err = server.communicate(timeout=20.0)
    finally:
        if server.poll() is None:
            server.kill()
            server.communicate()
    assert server.returncode == 0, err
    assert "Traceback" not in err and "serving ekf" in err and "no RSS message received" in err
    assert out.startswith("ekf serve: stopped by SIGTERM") and "0 poses published" in out
