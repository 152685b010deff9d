"""Direct decoding of the three message types the reader needs from ROS 2 bags (little-endian
CDR), without building a message object per sample: an hour at 50 Hz is 180 000 RSS messages and
as many poses, and rosbags' generic deserializer spent 19 us on each.

Each function returns ``None`` for anything but well-formed little-endian CDR of its type (other
encodings, a length that runs past the buffer, trailing bytes), and the reader then falls back to
rosbags' deserializer, which decodes or rejects it as before (so that every skip count is
unchanged). Tested against rosbags on every message of simulated bags.
"""

from __future__ import annotations

import struct

import numpy as np
from numpy.typing import NDArray

_LITTLE_ENDIAN_CDR = (b"\x00\x01", b"\x00\x03")  # CDR_LE and PL_CDR_LE (plain data either way)
_HEADER_SIZE = 4  # the encapsulation header; alignment counts from its end
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


def _body(raw: memoryview | bytes) -> memoryview | None:
    view = memoryview(raw)
    if len(view) < _HEADER_SIZE + 12 or bytes(view[:2]) not in _LITTLE_ENDIAN_CDR:
        return None
    return view[_HEADER_SIZE:]


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) // size * size


def _after_header(body: memoryview) -> tuple[int, int] | None:
    """Stamp (ns) and the offset after ``std_msgs/Header``."""
    sec, nanosec = _STAMP.unpack_from(body, 0)
    (length,) = _U32.unpack_from(body, 8)
    end = 12 + length
    if length < 1 or end > len(body):
        return None
    return sec * 1_000_000_000 + nanosec, end


def _array(body: memoryview, offset: int, dtype: str, item: int
           ) -> tuple[NDArray, int] | None:
    offset = _align(offset, 4)
    if offset + 4 > len(body):
        return None
    (count,) = _U32.unpack_from(body, offset)
    start = _align(offset + 4, item) if count else offset + 4
    end = start + count * item
    if end > len(body):
        return None
    return np.frombuffer(body, dtype=dtype, count=count, offset=start), end


def _fixed_doubles(body: memoryview, offset: int, count: int) -> tuple[NDArray, int] | None:
    start = _align(offset, 8)
    end = start + 8 * count
    if end > len(body):
        return None
    return np.frombuffer(body, dtype="<f8", count=count, offset=start), end


def _done(body: memoryview, end: int) -> bool:
    """Only CDR padding may follow the last field."""
    return len(body) - end < 8


def quad_rss_array(raw: memoryview | bytes) -> tuple[int, NDArray[np.int64], NDArray[np.float64]] | None:
    """``qada_msgs/QuadRssArray``: stamp (ns), LED ids and the flat RSS values."""
    body = _body(raw)
    if body is None or (header := _after_header(body)) is None:
        return None
    stamp, offset = header
    if (ids := _array(body, offset, "<u4", 4)) is None:
        return None
    if (rss := _array(body, ids[1], "<f8", 8)) is None or not _done(body, rss[1]):
        return None
    return stamp, ids[0].astype(np.int64), rss[0].astype(np.float64)


def pose_stamped(raw: memoryview | bytes) -> tuple[int, NDArray[np.float64]] | None:
    """``geometry_msgs/PoseStamped``: stamp (ns) and ``[x y z qx qy qz qw]``."""
    body = _body(raw)
    if body is None or (header := _after_header(body)) is None:
        return None
    stamp, offset = header
    if (pose := _fixed_doubles(body, offset, 7)) is None or not _done(body, pose[1]):
        return None
    return stamp, pose[0].copy()


def imu(raw: memoryview | bytes) -> tuple[int, NDArray[np.float64], NDArray[np.float64]] | None:
    """``sensor_msgs/Imu``: stamp (ns), angular velocity and linear acceleration."""
    body = _body(raw)
    if body is None or (header := _after_header(body)) is None:
        return None
    stamp, offset = header
    # orientation (4), its covariance (9), angular velocity (3), its covariance (9),
    # linear acceleration (3), its covariance (9)
    if (values := _fixed_doubles(body, offset, 37)) is None or not _done(body, values[1]):
        return None
    return stamp, values[0][13:16].copy(), values[0][25:28].copy()
