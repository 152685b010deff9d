"""``qada track --follow --foxglove [HOST:]PORT``: the run in Foxglove as it happens.

A Foxglove WebSocket server (the ``foxglove-sdk`` package, protocol ``foxglove.websocket.v1``)
started before the first message is read; each estimate of the streaming tracker
(:class:`~qada_gtsam.online.streaming.StreamEstimate`) is published at once, stamped with its
epoch (log time = the epoch's stamp, ns). The topics, all in the LED map's frame (``world``):

``/qada/pose`` (``foxglove.PoseInFrame``)
    ``world_T_rx`` of every epoch with a pose: position (m) and orientation (quaternion), the
    values of the TUM line written for the same epoch.
``/qada/path`` (``foxglove.PosesInFrame``)
    The last :data:`PATH_POSES` poses (a bounded window: 10 s at 50 Hz), after every
    :data:`PATH_EVERY`-th pose.
``/qada/uncertainty`` (``foxglove.SceneUpdate``)
    The position's 3-sigma ellipsoid at the pose (world frame; from the covariance's ``v``
    block, ``R C_vv R^T``).
``/qada/covariance`` (JSON)
    The covariance as GTSAM gives it (6x6 row-major over the tangent ``[omega, v]`` in the
    receiver frame, rad and m) and as ROS's ``[x y z rx ry rz]`` in the world frame
    (:func:`~qada_gtsam.tools.bags.pose_bag.ros_covariance`), with the position's std (m)
    and the rotation's std (deg) per world axis.
``/qada/status`` (JSON)
    Every epoch, with a pose or not: its index, the flags (start waited, diverged, restarted),
    LEDs excluded by the innovation gate, dark-rule drops, the update's latency (ms) and the
    velocity (m/s, world).
``/qada/leds`` (``foxglove.SceneUpdate``)
    The LED map: a sphere and a label per LED; published at the start and again to every
    client that subscribes to it.
``/qada/residuals`` (JSON)
    Every epoch with a pose: each LED's id, its whitened residual ``W (t - mu)`` at the pose
    (2 values, unitless, post-fit,
    :attr:`~qada_gtsam.online.stream_results.StreamEstimate.whitened_residuals`) and its squared
    norm beside the chi-square(2) 99% quantile (an LED above it is flagged): a plot of
    ``.squared[:]`` or ``.flagged`` shows a reflection or a faulty LED as it happens.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

#: Host a ``--foxglove PORT`` binds to (loopback: the live view is not exposed unless asked).
DEFAULT_HOST = "127.0.0.1"
#: Poses kept for ``/qada/path`` (the newest; 10 s at 50 Hz).
PATH_POSES = 500
#: ``/qada/path`` goes out with every this many poses (the 1st, the 6th, ...; 10 Hz at 50 Hz):
#: a path of 500 poses costs about 1 ms to build and send.
PATH_EVERY = 5
#: Diameter of an LED's sphere in the scene, m.
LED_SPHERE_M = 0.05
#: The ellipsoid's half-axes, in standard deviations.
ELLIPSOID_SIGMAS = 3.0
#: Topic -> schema name (JSON for the channels without one).
TOPICS = {"/qada/pose": "foxglove.PoseInFrame", "/qada/path": "foxglove.PosesInFrame",
          "/qada/uncertainty": "foxglove.SceneUpdate", "/qada/covariance": "json",
          "/qada/status": "json", "/qada/leds": "foxglove.SceneUpdate",
          "/qada/residuals": "json"}
#: The chi-square(2) 99% quantile, above which ``/qada/residuals`` flags an LED.
RESIDUAL_FLAG = 9.2103


@dataclass(frozen=True)
class Address:
    """Where the server listens.

    Attributes
    ----------
    host : str
        An interface address or host name (default :data:`DEFAULT_HOST`).
    port : int
        0-65535 (0: a free port chosen by the system, printed at the start).
    """

    host: str
    port: int

    def url(self, port: int | None = None) -> str:
        """The connection URL, ``ws://HOST:PORT`` (``port``: the one bound)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port if port is None else port}"


def parse_address(text: str) -> Address:
    """``[HOST:]PORT`` (IPv6 hosts in brackets, ``[::1]:8765``) as an :class:`Address`.

    Raises
    ------
    ValueError
        When the port is not an integer in 0-65535 or the host is empty.
    """
    host, colon, port = text.strip().rpartition(":")
    if not colon:
        host = DEFAULT_HOST
    host = host.removeprefix("[").removesuffix("]")
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"--foxglove takes [HOST:]PORT (e.g. 8765 or 0.0.0.0:8765, port "
                         f"0-65535), not {text!r}")
    return Address(host, int(port))


def _quaternion(world_R_rx: NDArray[np.float64]) -> NDArray[np.float64]:
    """``[x, y, z, w]``, as the TUM writer computes it."""
    return Rotation.from_matrix(np.asarray(world_R_rx, dtype=float)[None]).as_quat()[0]


class LiveView:
    """The Foxglove server and its channels (module docstring).

    Parameters
    ----------
    address : Address
    led_ids : ndarray of int, shape (N,)
    led_positions : ndarray, shape (N, 3)
        LED positions in the map's frame, m.
    frame : str
        The map's frame (the frame of every message).
    name : str
        The server's name shown by Foxglove.

    Raises
    ------
    ValueError
        When the server cannot listen there (the port in use, an address not of this machine).
    """

    def __init__(self, address: Address, led_ids: NDArray[np.int64],
                 led_positions: NDArray[np.float64], *, frame: str = "world",
                 name: str = "qada track --follow") -> None:
        import foxglove
        from foxglove import Channel, Context
        from foxglove.channels import PoseInFrameChannel, PosesInFrameChannel, SceneUpdateChannel
        from foxglove.websocket import ServerListener

        self.frame = frame
        self._leds = (np.asarray(led_ids, dtype=np.int64),
                      np.asarray(led_positions, dtype=float).reshape(-1, 3))
        self._path: deque = deque(maxlen=PATH_POSES)  # foxglove Poses, built once each
        self.published = 0
        # a context of its own: the channels reach this server only
        self._context = context = Context()
        self._pose = PoseInFrameChannel("/qada/pose", context=context)
        self._path_channel = PosesInFrameChannel("/qada/path", context=context)
        self._uncertainty = SceneUpdateChannel("/qada/uncertainty", context=context)
        self._covariance = Channel("/qada/covariance", message_encoding="json", context=context)
        self._status = Channel("/qada/status", message_encoding="json", context=context)
        self._led_channel = SceneUpdateChannel("/qada/leds", context=context)
        self._residuals = Channel("/qada/residuals", message_encoding="json", context=context)
        view = self

        class _Listener(ServerListener):  # the LED map again for each new subscriber
            def on_subscribe(self, client, channel) -> None:
                if channel.topic == "/qada/leds":
                    view._publish_leds(sink_id=None)

        try:
            self._server = foxglove.start_server(name=name, host=address.host,
                                                 port=address.port, context=context,
                                                 server_listener=_Listener())
        except Exception as error:  # the SDK raises its own error types (e.g. address in use)
            raise ValueError(f"--foxglove cannot listen on {address.url()}: "
                             f"{str(error).splitlines()[0] if str(error) else type(error).__name__}"
                             ) from None
        self.url = address.url(self._server.port)
        self._publish_leds(sink_id=None)

    @property
    def port(self) -> int:
        """The port listened on (the one chosen when 0 was given)."""
        return self._server.port

    def _publish_leds(self, sink_id: int | None) -> None:
        """The LED map as one scene entity: a sphere and a label per LED."""
        from foxglove.messages import (
            Color,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            SpherePrimitive,
            TextPrimitive,
            Vector3,
        )

        ids, positions = self._leds
        identity = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        spheres, texts = [], []
        for led, position in zip(ids, positions, strict=True):
            pose = Pose(position=Vector3(x=float(position[0]), y=float(position[1]),
                                         z=float(position[2])), orientation=identity)
            spheres.append(SpherePrimitive(pose=pose, size=Vector3(
                x=LED_SPHERE_M, y=LED_SPHERE_M, z=LED_SPHERE_M), color=Color(
                r=1.0, g=0.85, b=0.2, a=1.0)))
            texts.append(TextPrimitive(pose=pose, billboard=True, font_size=14.0,
                                       scale_invariant=True, text=f"LED {int(led)}",
                                       color=Color(r=1.0, g=1.0, b=1.0, a=1.0)))
        self._led_channel.log(SceneUpdate(entities=[SceneEntity(
            frame_id=self.frame, id="leds", spheres=spheres, texts=texts)]), sink_id=sink_id)

    def publish(self, estimate) -> None:
        """One estimate on its topics (module docstring).

        Parameters
        ----------
        estimate : StreamEstimate
            ``world_T_rx`` (``None``: only ``/qada/status``), its covariance over ``[omega, v]``
            (rad, m; may be ``None``), stamped ``stamp_ns`` (ns).
        """
        from foxglove.messages import PoseInFrame, PosesInFrame, Timestamp

        stamp = int(estimate.stamp_ns)
        timestamp = Timestamp(stamp // 1_000_000_000, stamp % 1_000_000_000)
        self._status.log(_status(estimate), log_time=stamp)
        pose = estimate.world_T_rx
        if pose is None:
            return
        rotation, translation = pose.rotation().matrix(), np.asarray(pose.translation(), float)
        quaternion = _quaternion(rotation)
        message = _pose(translation, quaternion)
        self._pose.log(PoseInFrame(timestamp=timestamp, frame_id=self.frame, pose=message),
                       log_time=stamp)
        self._path.append(message)
        if estimate.whitened_residuals is not None and self._residuals.has_sinks():
            self._residuals.log(_residuals(estimate), log_time=stamp)
        if self.published % PATH_EVERY == 0 and self._path_channel.has_sinks():
            self._path_channel.log(PosesInFrame(timestamp=timestamp, frame_id=self.frame,
                                                poses=list(self._path)), log_time=stamp)
        covariance = estimate.covariance
        if covariance is not None and np.all(np.isfinite(covariance)) and (
                self._covariance.has_sinks() or self._uncertainty.has_sinks()):
            self._covariance.log(_covariance(stamp, rotation, np.asarray(covariance)),
                                 log_time=stamp)
            self._uncertainty.log(self._ellipsoid(timestamp, rotation, translation,
                                                  np.asarray(covariance)), log_time=stamp)
        self.published += 1

    def _ellipsoid(self, timestamp, rotation: NDArray[np.float64],
                   translation: NDArray[np.float64], covariance: NDArray[np.float64]):
        """The 3-sigma position ellipsoid as a scene update (world frame)."""
        from foxglove.messages import Color, SceneEntity, SceneUpdate, SpherePrimitive, Vector3

        world = rotation @ covariance[3:, 3:] @ rotation.T
        values, vectors = np.linalg.eigh(0.5 * (world + world.T))
        if np.linalg.det(vectors) < 0:
            vectors[:, 0] = -vectors[:, 0]
        axes = 2.0 * ELLIPSOID_SIGMAS * np.sqrt(np.clip(values, 0.0, None))  # diameters, m
        return SceneUpdate(entities=[SceneEntity(
            timestamp=timestamp, frame_id=self.frame, id="position-3sigma", spheres=[
                SpherePrimitive(pose=_pose(translation, _quaternion(vectors)),
                                size=Vector3(x=float(axes[0]), y=float(axes[1]),
                                             z=float(axes[2])),
                                color=Color(r=0.2, g=0.6, b=1.0, a=0.35))])])

    def close(self) -> None:
        """Stop the server (clients see the connection close)."""
        self._server.stop()


def _pose(position: NDArray[np.float64], quaternion: NDArray[np.float64]):
    """A ``foxglove.Pose`` from a position (m) and ``[x, y, z, w]``."""
    from foxglove.messages import Pose, Quaternion, Vector3

    return Pose(position=Vector3(x=float(position[0]), y=float(position[1]),
                                 z=float(position[2])),
                orientation=Quaternion(x=float(quaternion[0]), y=float(quaternion[1]),
                                       z=float(quaternion[2]), w=float(quaternion[3])))


def _status(estimate) -> dict:
    """``/qada/status``'s message for one estimate."""
    latency = estimate.latency_s
    velocity = estimate.velocity
    return {"stamp_ns": int(estimate.stamp_ns), "index": int(estimate.index),
            "pose": estimate.world_T_rx is not None,
            "start_waited": bool(estimate.start_waited), "diverged": bool(estimate.diverged),
            "restarted": bool(estimate.restarted), "leds_excluded": int(estimate.leds_excluded),
            "dark_rule_dropped": int(estimate.dark_rule_dropped),
            "latency_ms": None if not math.isfinite(latency) else latency * 1e3,
            "velocity_mps": None if velocity is None else [float(v) for v in velocity]}


def _residuals(estimate) -> dict:
    """``/qada/residuals``'s message for one estimate (module docstring)."""
    whitened = np.asarray(estimate.whitened_residuals, dtype=float)
    squared = np.sum(whitened**2, axis=1)
    finite = np.isfinite(squared)
    return {"stamp_ns": int(estimate.stamp_ns),
            "led_ids": [int(led) for led in estimate.led_ids],
            "whitened": [[float(a), float(b)] if ok else None
                         for (a, b), ok in zip(whitened, finite, strict=True)],
            "squared": [float(value) if ok else None
                        for value, ok in zip(squared, finite, strict=True)],
            "flag_above": RESIDUAL_FLAG,
            "flagged": [int(led) for led, value, ok in zip(estimate.led_ids, squared, finite,
                                                            strict=True)
                        if ok and value > RESIDUAL_FLAG]}


def _covariance(stamp_ns: int, rotation: NDArray[np.float64],
                covariance: NDArray[np.float64]) -> dict:
    """``/qada/covariance``'s message (module docstring)."""
    from qada_gtsam.tools.bags.pose_bag import ros_covariance

    ros = ros_covariance(rotation, covariance)
    diagonal = np.clip(np.diag(ros.reshape(6, 6)), 0.0, None)
    return {"stamp_ns": stamp_ns,
            "gtsam_tangent": "[omega, v], receiver frame, rad and m; 6x6 row-major",
            "gtsam": [float(value) for value in covariance.ravel()],
            "ros_order": "[x y z rx ry rz], world frame, m and rad; 6x6 row-major",
            "ros": [float(value) for value in ros],
            "position_std_m": [float(value) for value in np.sqrt(diagonal[:3])],
            "rotation_std_deg": [float(value) for value in np.degrees(np.sqrt(diagonal[3:]))]}

