"""The Zenoh side of ``qada serve``: ROS 2 topic names as the key expressions of
``zenoh-bridge-ros2dds``, the RSS payloads decoded and the poses encoded as CDR, one session.

``zenoh-bridge-ros2dds`` (eclipse-zenoh/zenoh-plugin-ros2dds, ``ros2_utils.rs``:
``ros2_name_to_key_expr``) routes a ROS 2 topic to the key expression of its full name without
the leading ``/``, prefixed with the bridge's ``namespace`` (also without its ``/``) when one is
configured: ``/qada/rss`` is ``qada/rss``, under ``namespace: "/bot1"`` it is
``bot1/qada/rss`` (:func:`key_expression`). A payload is the message's serialized CDR as DDS
carries it, the 4-byte encapsulation header first (``00 01 00 00``, little-endian CDR): the
bridge hands DDS samples to Zenoh as they are and writes Zenoh payloads into DDS as they are.

RSS payloads are ``qada_msgs/QuadRssArray`` (DESIGN section 4), decoded with the bag reader's
code (:func:`~qada_gtsam.tools.bags.cdr.quad_rss_array`, else rosbags' deserializer: big-endian
CDR); poses are ``geometry_msgs/PoseWithCovarianceStamped``
(:func:`~qada_gtsam.tools.bags.pose_bag.pose_cdr`, rosbags' serializer). Samples arrive on
Zenoh's threads and wait in a bounded queue (:data:`QUEUE_SIZE`) for the tracking loop; a sample
that finds it full is dropped and counted.
"""

from __future__ import annotations

import json
import queue
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.tools.bags import cdr
from qada_gtsam.tools.bags.pose_bag import pose_cdr
from qada_gtsam.tools.bags.topics import RSS_ARRAY_TYPE, typestore

#: Samples held for the tracking loop (200 s at 50 Hz); more are dropped and counted.
QUEUE_SIZE = 10_000


def key_expression(topic: str, namespace: str = "/") -> str:
    """The key expression under which ``zenoh-bridge-ros2dds`` (its ``namespace``) routes the
    ROS 2 ``topic`` (module docstring).

    Raises
    ------
    ValueError
        For a topic or namespace that is not an absolute ROS 2 name (``/`` first, no empty or
        wildcard part).
    """
    for label, name in (("topic", topic), ("namespace", namespace)):
        if not name.startswith("/") or "//" in name or any(c in name for c in "*$?#"):
            raise ValueError(f"the {label} must be an absolute ROS 2 name such as /qada/pose "
                             f"(a '/' first, no empty part or wildcard), got {name!r}")
    if topic == "/":
        raise ValueError("the topic must name a topic, got '/'")
    parts = [namespace.strip("/"), topic.strip("/")]
    return "/".join(part for part in parts if part)


@dataclass(frozen=True)
class RssMessage:
    """One decoded ``QuadRssArray``: header stamp (ns), LED ids, flat RSS values (4 per LED,
    as the message holds them: a wrong size is the streaming tracker's to count)."""

    stamp_ns: int
    led_ids: NDArray[np.int64]
    rss: NDArray[np.float64]


def decode_rss(payload: bytes) -> RssMessage | None:
    """A ``QuadRssArray`` from its CDR payload, or ``None`` when it is none (module
    docstring)."""
    parsed = cdr.quad_rss_array(payload)
    if parsed is not None:
        return RssMessage(*parsed)
    try:
        message = typestore(2).deserialize_cdr(payload, RSS_ARRAY_TYPE)
        stamp = int(message.header.stamp.sec) * 1_000_000_000 + int(message.header.stamp.nanosec)
        return RssMessage(stamp, np.asarray(message.led_ids, dtype=np.int64),
                          np.asarray(message.rss, dtype=np.float64))
    except Exception:  # rosbags raises many types on garbage: the caller counts it
        return None


@dataclass(frozen=True)
class ZenohSettings:
    """Where the session connects and listens.

    Attributes
    ----------
    connect, listen : tuple of str
        Zenoh endpoints (``tcp/HOST:PORT``) to connect to (a ``zenoh-bridge-ros2dds``, a router)
        and to listen on.
    scouting : bool
        Multicast scouting (Zenoh's default discovery); off for a fixed set of endpoints.
    config : Path, optional
        A Zenoh JSON5 configuration file, read first; the options above go over it.
    mode : str
        ``peer`` or ``client``.
    """

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    scouting: bool = True
    config: Path | None = None
    mode: str = "peer"


def _zenoh_error(error: BaseException) -> str:
    """A Zenoh error's first line, without the Rust source locations it cites."""
    return re.sub(r" at /\S+?\.rs:\d+(:\d+)?\.?", "", str(error).splitlines()[0])


def zenoh_config(settings: ZenohSettings):
    """The :class:`zenoh.Config` of ``settings``.

    Raises
    ------
    ValueError
        For a configuration Zenoh refuses (an endpoint, a file), in one line.
    """
    import zenoh

    if settings.mode not in ("peer", "client"):
        raise ValueError(f"--zenoh-mode must be peer or client, got {settings.mode!r}")
    try:
        config = (zenoh.Config.from_file(str(settings.config)) if settings.config is not None
                  else zenoh.Config())
        config.insert_json5("mode", json.dumps(settings.mode))
        if settings.connect:
            config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
        if settings.listen:
            config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        if not settings.scouting:
            config.insert_json5("scouting/multicast/enabled", "false")
    except zenoh.ZError as error:
        raise ValueError(f"Zenoh configuration refused: {_zenoh_error(error)}") from None
    return config


#: The kinds of payload :meth:`ZenohLink.receive` returns.
RSS, IMU = "rss", "imu"


class ZenohLink:
    """One Zenoh session: the RSS (and IMU) subscribers feeding one bounded queue in the order
    the samples arrive, the pose publisher.

    Parameters
    ----------
    settings : ZenohSettings
    rss_key, pose_key : str
        Key expressions (:func:`key_expression`).
    imu_key : str, optional
        The ``sensor_msgs/Imu`` key expression, subscribed as well.

    Raises
    ------
    ValueError
        When the session cannot be opened (an endpoint that cannot be listened on or reached).
    """

    def __init__(self, settings: ZenohSettings, rss_key: str, pose_key: str,
                 imu_key: str | None = None) -> None:
        import zenoh

        self.rss_key, self.pose_key, self.imu_key = rss_key, pose_key, imu_key
        self.dropped = 0  # samples that found the queue full
        self.published = 0
        self._queue: queue.Queue[tuple[str, bytes]] = queue.Queue(QUEUE_SIZE)
        try:
            self._session = zenoh.open(zenoh_config(settings))
        except zenoh.ZError as error:
            raise ValueError(f"cannot open the Zenoh session: {_zenoh_error(error)}"
                             ) from None
        self._publisher = self._session.declare_publisher(
            pose_key, encoding=zenoh.Encoding.APPLICATION_CDR,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE)
        self._subscribers = [self._session.declare_subscriber(
            rss_key, lambda sample: self._received(RSS, sample))]
        if imu_key is not None:
            self._subscribers.append(self._session.declare_subscriber(
                imu_key, lambda sample: self._received(IMU, sample)))

    def _received(self, kind: str, sample) -> None:
        """Zenoh's callback (its thread): the payload into the queue."""
        try:
            self._queue.put_nowait((kind, sample.payload.to_bytes()))
        except queue.Full:
            self.dropped += 1

    def receive(self, timeout_s: float) -> tuple[str, bytes] | None:
        """The next payload with its kind (:data:`RSS` or :data:`IMU`), or ``None`` after
        ``timeout_s`` without one."""
        try:
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def pending(self) -> list[tuple[str, bytes]]:
        """The payloads received and not yet taken (at the end of the stream)."""
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def publish(self, stamp_ns: int, world_R_rx: NDArray[np.float64],
                world_t_rx: NDArray[np.float64], covariance: NDArray[np.float64] | None) -> None:
        """One pose as ``PoseWithCovarianceStamped`` CDR on the pose key."""
        self._publisher.put(pose_cdr(stamp_ns, world_R_rx, world_t_rx, covariance))
        self.published += 1

    def stop_receiving(self) -> None:
        """No more samples (the end of the stream); the publisher stays."""
        for subscriber in self._subscribers:
            subscriber.undeclare()

    def close(self) -> None:
        """Close the session (it undeclares the rest)."""
        self._session.close()
