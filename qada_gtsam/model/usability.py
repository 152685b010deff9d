"""Which observations the model may use (DESIGN section 2), with the reason per LED.

Geometric rules (from a known or predicted pose): the LED is in front (z > 0) and inside the field of
view, all four quadrants are lit (``|s_x| < l`` and ``|s_y| < l``) and the disc lies on the QPD
(``|s| + l <= r_qpd``). RSS rules (from a log): every quadrant RSS is positive and above the receiver's
absolute threshold when it states one, and the LED's RSS sum is at least ``min_relative_rss`` of
the epoch's strongest LED.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.model.channel import ChannelGeometry

#: With a known noise level, a quadrant below this many noise std is taken as dark (a dark one
#: passes with probability 0.13%).
DARK_QUADRANT_NOISE_STDS = 3.0


class Usability(IntEnum):
    """Reason code per observation; 0 means usable, the first failed rule wins."""

    USABLE = 0
    BEHIND = 1
    OUTSIDE_FOV = 2
    QUADRANT_UNLIT = 3
    OFF_QPD = 4
    DARK_QUADRANT = 5
    BELOW_THRESHOLD = 6
    WEAK_RELATIVE = 7


def geometric_usability(geometry: ChannelGeometry, receiver: ReceiverSpec) -> NDArray[np.int8]:
    """Reason codes (:class:`Usability`) from the link geometry, shape (..., N)."""
    reasons = np.full(geometry.distance.shape, Usability.USABLE, dtype=np.int8)
    spots = np.nan_to_num(geometry.spots, nan=np.inf)
    radius = receiver.aperture_radius
    rules = [
        (Usability.OFF_QPD, np.linalg.norm(spots, axis=-1) + radius > receiver.qpd_radius),
        (Usability.QUADRANT_UNLIT, np.any(np.abs(spots) >= radius, axis=-1)),
        (Usability.OUTSIDE_FOV, (geometry.cos_incidence <= np.cos(receiver.fov_half_angle))
         | (geometry.cos_emission <= 0.0)),
        (Usability.BEHIND, geometry.p_rx[..., 2] <= 0.0),
    ]
    for reason, failed in rules:  # lowest priority first: later rules overwrite
        reasons[failed] = reason
    return reasons


def rss_usability(rss: NDArray[np.float64], receiver: ReceiverSpec,
                  bounds: NDArray[np.int64] | None = None) -> NDArray[np.int8]:
    """Reason codes (:class:`Usability`) from measured RSS of shape (..., N, 4), shape (..., N).

    The relative-strength rule compares each LED with the strongest of its epoch: the last axis
    but one, or, for the rows of many epochs stacked in ``rss`` of shape (R, 4), the segments
    ``rss[bounds[e]:bounds[e + 1]]`` (``bounds`` of shape (E + 1,), non-decreasing, from 0 to R).
    Non-finite quadruples are reported as ``DARK_QUADRANT`` too; the bag importer counts them
    separately before they get here.
    """
    rss = np.asarray(rss, dtype=np.float64)
    reasons = np.full(rss.shape[:-1], Usability.USABLE, dtype=np.int8)
    finite = np.all(np.isfinite(rss), axis=-1)
    clean = np.where(finite[..., None], rss, 0.0)
    sums = clean.sum(axis=-1)
    if bounds is None:
        strongest = np.max(np.where(finite, sums, 0.0), axis=-1, keepdims=True, initial=0.0)
    else:
        strongest = np.repeat(segment_max(np.where(finite, sums, 0.0), bounds), np.diff(bounds))
    reasons[sums < receiver.min_relative_rss * strongest] = Usability.WEAK_RELATIVE
    if receiver.rss_threshold is not None:
        reasons[np.any(clean < receiver.rss_threshold, axis=-1)] = Usability.BELOW_THRESHOLD
    reasons[np.any(clean <= 0.0, axis=-1) | ~finite] = Usability.DARK_QUADRANT
    return reasons


def segment_max(values: NDArray[np.float64], bounds: NDArray[np.int64]) -> NDArray[np.float64]:
    """Largest of ``values[bounds[e]:bounds[e + 1]]`` and 0 for every segment ``e``, shape (E,)."""
    bounds = np.asarray(bounds, dtype=np.int64)
    out = np.zeros(bounds.size - 1)
    filled = bounds[1:] > bounds[:-1]
    if filled.any():
        out[filled] = np.maximum(np.maximum.reduceat(values, bounds[:-1][filled]), 0.0)
    return out


def combine(*reason_arrays: NDArray[np.int8]) -> NDArray[np.int8]:
    """Merge reason arrays: the first array's reason wins where several rules fail."""
    merged = np.array(reason_arrays[-1], dtype=np.int8, copy=True)
    for reasons in reversed(reason_arrays[:-1]):
        merged = np.where(reasons != Usability.USABLE, reasons, merged).astype(np.int8)
    return merged


def count_reasons(reasons: NDArray[np.int8]) -> dict[str, int]:
    """Number of observations per reason, by lower-case reason name (zero counts omitted)."""
    values, counts = np.unique(np.asarray(reasons), return_counts=True)
    return {Usability(int(v)).name.lower(): int(c) for v, c in zip(values, counts, strict=True)}
