"""Poses as ``geometry_msgs/PoseWithCovarianceStamped`` on ``/qada/pose`` in an mcap written one
message at a time (``qada track --follow --out-bag POSES.mcap``), readable while it is written.

The file is an mcap of the ROS 2 profile without chunks or summary: the header, the schema and
the channel, then one message record per pose. After every pose the data end record, a footer
(no summary) and the closing magic follow the last message, so that between two poses the file
is a complete mcap that rosbags and the ``mcap`` library open (both scan a file without a
summary). The next pose is written over that end, with a new end after it, in one write call:
the file grows by one message per pose, at a constant cost. After ``kill -9`` between two writes
the file is complete; a kill inside the write (a few hundred bytes) leaves the last message cut,
and readers that scan records (the ``mcap`` library's, ``qada track``'s) read every message
before it, while rosbags refuses the file without its closing magic.

The covariance is converted from GTSAM's tangent ``[omega, v]`` at the estimate (right
perturbation, ``T Exp(xi)``: rotation and translation in the receiver frame) to ROS's order
``[x y z rx ry rz]`` in the world frame: the position error is ``R v`` and the rotation error
``R omega`` (rotation vector about the world axes), so ``C_ros = J C J^T`` with
``J = [[0, R], [R, 0]]`` (:func:`ros_covariance`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, DataEnd, Footer, Header, Message, Schema
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from qada_gtsam.tools.bags.salvage import MCAP_MAGIC
from qada_gtsam.tools.bags.topics import typestore
from qada_gtsam.tools.bags.writer import WORLD_FRAME

POSE_COVARIANCE_TYPE = "geometry_msgs/msg/PoseWithCovarianceStamped"
#: The default topic of the poses (DESIGN section 4).
POSE_TOPIC = "/qada/pose"


def ros_covariance(world_R_rx: NDArray[np.float64],
                   covariance: NDArray[np.float64] | None) -> NDArray[np.float64]:
    """GTSAM's 6x6 covariance in ``[omega, v]`` as ROS's, ``[x y z rx ry rz]`` in the world
    frame (module docstring), row-major (36,); ``-1`` in the first entry when unknown (the ROS
    convention for a covariance not given)."""
    if covariance is None or not np.all(np.isfinite(covariance)):
        out = np.zeros(36)
        out[0] = -1.0
        return out
    jacobian = np.zeros((6, 6))
    jacobian[:3, 3:] = world_R_rx
    jacobian[3:, :3] = world_R_rx
    return (jacobian @ np.asarray(covariance) @ jacobian.T).ravel()


def pose_cdr(stamp_ns: int, world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
             covariance: NDArray[np.float64] | None = None) -> bytes:
    """One pose as the CDR bytes (with their 4-byte encapsulation header) of a
    ``geometry_msgs/PoseWithCovarianceStamped``, frame ``world``, stamped ``stamp_ns``, by
    rosbags' serializer: rotation (3, 3), translation (3,) m, covariance (6, 6) in
    ``[omega, v]`` or ``None`` (:func:`ros_covariance`)."""
    store = typestore(2)
    types = store.types
    quaternion = Rotation.from_matrix(np.asarray(world_R_rx)[None]).as_quat()[0]
    stamp = types["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000),
                                                 nanosec=int(stamp_ns % 1_000_000_000))
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](*map(float, world_t_rx)),
        orientation=types["geometry_msgs/msg/Quaternion"](*map(float, quaternion)))
    message = types[POSE_COVARIANCE_TYPE](
        header=types["std_msgs/msg/Header"](stamp=stamp, frame_id=WORLD_FRAME),
        pose=types["geometry_msgs/msg/PoseWithCovariance"](
            pose=pose, covariance=ros_covariance(np.asarray(world_R_rx), covariance)))
    return bytes(store.serialize_cdr(message, POSE_COVARIANCE_TYPE))


class PoseBag:
    """The live pose mcap (module docstring).

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` to write.
    overwrite : bool
        Replace an existing file (else ``FileExistsError``).
    topic : str
    """

    def __init__(self, path: str | Path, *, overwrite: bool = False,
                 topic: str = POSE_TOPIC) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists; choose another output or pass --force")
        text, _ = typestore(2).generate_msgdef(POSE_COVARIANCE_TYPE, ros_version=2)
        builder = RecordBuilder()
        Header(profile="ros2", library="qada-gtsam").write(builder)
        Schema(id=1, name=POSE_COVARIANCE_TYPE, encoding="ros2msg",
               data=text.encode()).write(builder)
        Channel(id=1, topic=topic, message_encoding="cdr", schema_id=1,
                metadata={"offered_qos_profiles": ""}).write(builder)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._end = 0  # where the next message goes (the data end record's offset)
        self._put(MCAP_MAGIC + builder.end())
        self.poses = 0

    def _put(self, data: bytes) -> None:
        """``data`` at the end of the data section, then the file's end after it, one write."""
        builder = RecordBuilder()
        DataEnd(0).write(builder)
        Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
        os.pwrite(self._fd, data + builder.end() + MCAP_MAGIC, self._end)
        self._end += len(data)

    def write(self, stamp_ns: int, world_R_rx: NDArray[np.float64],
              world_t_rx: NDArray[np.float64],
              covariance: NDArray[np.float64] | None = None) -> None:
        """One pose: rotation (3, 3), translation (3,) m, covariance (6, 6) in ``[omega, v]``
        (or ``None``), stamped ``stamp_ns`` (also the message's log time)."""
        builder = RecordBuilder()
        Message(channel_id=1, log_time=int(stamp_ns), publish_time=int(stamp_ns),
                sequence=self.poses, data=pose_cdr(stamp_ns, world_R_rx, world_t_rx,
                                                   covariance)).write(builder)
        self._put(builder.end())
        self.poses += 1

    def close(self) -> None:
        """Close the file (complete as it is)."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
