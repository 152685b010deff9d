"""The messages a streaming tracker takes, checked: an RSS message's stamp, LED ids and quadrant
RSS, and an IMU sample's stamp and vectors (``None`` for a malformed one, which the tracker
counts)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def is_integer(value: object) -> bool:
    """Whether ``value`` is an integer stamp that fits in int64 (not a bool)."""
    return (isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
            and -2**63 <= int(value) < 2**63)


def parsed_rss(stamp_ns: object, led_ids: object, quadrant_rss: object
            ) -> tuple[int, NDArray[np.int64], NDArray[np.float64]] | None:
    """A message's stamp, LED ids (N,) and RSS (N, 4), or ``None`` when malformed."""
    if not is_integer(stamp_ns):
        return None
    try:
        ids = np.asarray(led_ids)
        rss = np.asarray(quadrant_rss, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if ids.ndim == 0:
        ids = ids.reshape(1)
    if ids.ndim != 1 or not (np.issubdtype(ids.dtype, np.integer) or ids.size == 0):
        return None
    if rss.size != 4 * ids.size or rss.ndim not in (1, 2) or (
            rss.ndim == 2 and rss.shape[1] != 4):
        return None
    return int(stamp_ns), ids.astype(np.int64), rss.reshape(-1, 4)


def parsed_imu(stamp_ns: object, angular_velocity: object, linear_acceleration: object
                ) -> tuple[int, NDArray[np.float64], NDArray[np.float64]] | None:
    """An IMU sample's stamp and its two 3-vectors, or ``None`` when malformed (non-finite
    values are the engine's to count)."""
    if not is_integer(stamp_ns):
        return None
    try:
        rate = np.asarray(angular_velocity, dtype=np.float64).reshape(-1)
        force = np.asarray(linear_acceleration, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    if rate.size != 3 or force.size != 3:
        return None
    return int(stamp_ns), rate, force
