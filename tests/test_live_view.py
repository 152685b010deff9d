"""``qada track --follow --foxglove`` (issue 26, item 3): a real WebSocket client on loopback
speaks ``foxglove.websocket.v1`` (named ``foxglove.sdk.v1`` by foxglove-sdk) to the live view
(server info, advertise, subscribe, binary message data) and receives one ``/qada/pose`` per
pose, decoded from protobuf by hand, equal to the TUM file of the same run; bad options are one
line and exit 2."""

from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from qada_gtsam.config import save_led_map, save_receiver
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.tools.bags.live_writer import write_live
from qada_gtsam.tools.live_view import PATH_EVERY, PATH_POSES, parse_address
from qada_gtsam.tools.trajectory_files import read_covariances, read_tum
from tests.helpers import qada

websockets = pytest.importorskip("websockets.sync.client")
from websockets.exceptions import ConnectionClosed  # noqa: E402

#: The protocol the issue names, and the name foxglove-sdk 0.30 answers to: the same protocol
#: renamed (its server refuses a client offering only the old name, HTTP 400; Foxglove's stance,
#: github.com/orgs/foxglove/discussions/1131). The client offers both, as Foxglove's app does.
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


@pytest.fixture(scope="module")
def office():
    return office_circle_log(np.random.default_rng(11), duration_s=3.0)


@pytest.fixture
def files(tmp_path, office):
    save_led_map(office.led_map, tmp_path / "office.leds.yaml")
    save_receiver(office.receiver, tmp_path / "office.receiver.yaml")
    return tmp_path


def _fields(data: bytes) -> dict[int, list]:
    """A protobuf message's fields by number: doubles (wire type 1) as floats, varints as
    ints, length-delimited as bytes (enough for PoseInFrame and its parts)."""
    fields: dict[int, list] = {}
    position = 0
    while position < len(data):
        key, position = _varint(data, position)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, position = _varint(data, position)
        elif wire == 1:
            value, position = struct.unpack_from("<d", data, position)[0], position + 8
        elif wire == 2:
            size, position = _varint(data, position)
            value, position = data[position:position + size], position + size
        elif wire == 5:
            value, position = struct.unpack_from("<f", data, position)[0], position + 4
        else:
            raise AssertionError(f"wire type {wire}")
        fields.setdefault(number, []).append(value)
    return fields


def _varint(data: bytes, position: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[position]
        position += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return value, position


def _pose_in_frame(payload: bytes) -> tuple[int, str, np.ndarray]:
    """``foxglove.PoseInFrame``: stamp (ns), frame, ``[x y z qx qy qz qw]`` (proto3 leaves out
    zeros: absent fields are 0)."""
    message = _fields(payload)
    stamp = _fields(message.get(1, [b""])[0])
    pose = _fields(message.get(3, [b""])[0])
    position = _fields(pose.get(1, [b""])[0])
    orientation = _fields(pose.get(2, [b""])[0])
    values = [position.get(i, [0.0])[0] for i in (1, 2, 3)]
    values += [orientation.get(i, [0.0])[0] for i in (1, 2, 3, 4)]
    ns = stamp.get(1, [0])[0] * 1_000_000_000 + stamp.get(2, [0])[0]
    return ns, message.get(2, [b""])[0].decode(), np.array(values)


def _follower(files: Path, recording: Path, address: str) -> subprocess.Popen:
    environment = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "qada_gtsam.tools.cli", "track", str(recording), "--leds",
         str(files / "office.leds.yaml"), "--receiver", str(files / "office.receiver.yaml"),
         "--mode", "ekf", "-o", str(files / "live.tum"), "--follow", "--idle-timeout", "3",
         "--foxglove", address],
        env=environment, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _url(process: subprocess.Popen, timeout_s: float = 20.0) -> str:
    """The ``ws://`` URL the follower prints at its start."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = process.stderr.readline()
        if "ws://" in line:
            return line.split("ws://")[1].split()[0].rstrip(",)")
        if not line and process.poll() is not None:
            break
    process.kill()
    raise AssertionError(f"no URL from the follower: {process.communicate()}")


def test_a_websocket_client_receives_the_tum_poses(files, office):
    """The follower on port 0 (the port it printed); the client subscribes to the pose, the
    covariance, the status and the LED map, receives the map (the subscription is in force),
    then the recording is written at 8x: one pose message per TUM line, equal to it."""
    recording = files / "live.mcap"
    process = _follower(files, recording, "127.0.0.1:0")
    writer = None
    try:
        url = "ws://" + _url(process)
        with websockets.connect(url, subprotocols=SUBPROTOCOLS, open_timeout=10,
                                max_size=None) as client:
            assert client.subprotocol == "foxglove.sdk.v1"
            info = json.loads(client.recv(timeout=10))
            assert info["op"] == "serverInfo"
            channels: dict[str, dict] = {}
            while len(channels) < 7:
                message = json.loads(client.recv(timeout=10))
                if message["op"] == "advertise":
                    channels.update({c["topic"]: c for c in message["channels"]})
            assert channels["/qada/pose"]["schemaName"] == "foxglove.PoseInFrame"
            assert channels["/qada/leds"]["schemaName"] == "foxglove.SceneUpdate"
            assert channels["/qada/covariance"]["encoding"] == "json"
            topics = ["/qada/pose", "/qada/covariance", "/qada/status", "/qada/leds",
                      "/qada/path", "/qada/residuals"]
            client.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": index, "channelId": channels[topic]["id"]}
                for index, topic in enumerate(topics)]}))
            received: dict[str, list[tuple[int, bytes]]] = {topic: [] for topic in topics}

            def receive(frame) -> None:
                if isinstance(frame, bytes) and frame[0] == 0x01:
                    subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                    received[topics[subscription]].append((log_time, frame[13:]))

            while not received["/qada/leds"]:
                receive(client.recv(timeout=10))
            writer = threading.Thread(target=write_live, args=(recording, office.log),
                                      kwargs={"speed": 8.0})
            writer.start()
            try:
                while True:
                    receive(client.recv(timeout=15))
            except ConnectionClosed:
                pass
    finally:
        if writer is not None:
            writer.join()
        _, err = process.communicate(timeout=30)
    assert process.returncode == 0, err
    tum = read_tum(files / "live.tum")
    poses = [_pose_in_frame(payload) for _, payload in received["/qada/pose"]]
    assert [stamp for stamp, _, _ in poses] == tum.stamps_ns.tolist()
    assert [log_time for log_time, _ in received["/qada/pose"]] == tum.stamps_ns.tolist()
    assert {frame for _, frame, _ in poses} == {"world"}
    values = np.array([value for _, _, value in poses])
    tum_lines = np.loadtxt(files / "live.tum", ndmin=2)[:, 1:]
    assert np.abs(values - tum_lines).max() <= 5e-10  # the TUM's 9 decimals
    assert np.allclose(values[:, :3], tum.world_t_rx, rtol=0, atol=5e-10)
    covariances = [json.loads(payload) for _, payload in received["/qada/covariance"]]
    sidecar = read_covariances(files / "live.cov.csv")
    assert len(covariances) == len(sidecar) == len(poses)
    for message, expected in zip(covariances, sidecar, strict=True):
        assert np.allclose(np.reshape(message["gtsam"], (6, 6)), expected, rtol=1e-8, atol=0)
    status = [json.loads(payload) for _, payload in received["/qada/status"]]
    assert [s["index"] for s in status] == list(range(len(status)))
    assert sum(s["pose"] for s in status) == len(poses)
    assert len(status) == len(office.log.epochs)  # every epoch, a pose or not
    assert len(poses) > 100
    paths = [_fields(payload).get(3, []) for _, payload in received["/qada/path"]]
    sent = range(0, len(poses), PATH_EVERY)
    assert [len(path) for path in paths] == [min(n + 1, PATH_POSES) for n in sent]
    assert _pose_in_frame(b"\x1a" + bytes([len(paths[-1][-1])]) + paths[-1][-1])[2] == (
        pytest.approx(values[sent[-1]], abs=0))  # the newest pose last
    residuals = [json.loads(payload) for _, payload in received["/qada/residuals"]]
    assert [message["stamp_ns"] for message in residuals] == tum.stamps_ns.tolist()
    squared = np.array([value for message in residuals for value in message["squared"]
                        if value is not None])
    # post-fit residuals: below chi-square(2)'s mean of 2 (the pose is fitted to them), and
    # near it (the model explains the simulated LEDs)
    assert 0.8 < squared.mean() < 2.0
    assert all(len(m["led_ids"]) == len(m["whitened"]) for m in residuals)
    leds = _fields(received["/qada/leds"][0][1])[2]  # SceneUpdate.entities
    assert len(_fields(leds[0])[9]) == len(office.led_map.ids)  # SceneEntity.spheres


def test_the_address(monkeypatch):
    assert parse_address("8765") == parse_address("127.0.0.1:8765")
    assert parse_address("0.0.0.0:0").port == 0
    assert parse_address("[::1]:9000").host == "::1"
    assert parse_address("[::1]:9000").url() == "ws://[::1]:9000"


@pytest.mark.parametrize("case", ["no-follow", "bad-address", "port-in-use"])
def test_bad_input_is_one_line_and_exit_2(files, office, capsys, case):
    recording = write_live(files / "rec.mcap", office.log, speed=None)
    extra = ["--foxglove", "localhost:http"] if case == "bad-address" else []
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        if case in ("no-follow", "port-in-use"):
            extra = ["--foxglove", f"127.0.0.1:{busy.getsockname()[1]}"]
        if case != "no-follow":
            extra += ["--follow", "--idle-timeout", "0.5"]
        code = qada("track", recording, "--leds", files / "office.leds.yaml", "--receiver",
                    files / "office.receiver.yaml", "--mode", "ekf", "-o", files / "x.tum",
                    *extra)
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "--foxglove" in lines[0]
    assert not (files / "x.tum").exists()
