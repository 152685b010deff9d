"""How well a calibration's data determine the receiver's parameters: each one's std against its
scale, their correlations, and for a moving log the trade of ``h`` with the distance to the LEDs
(README, "What a moving-log calibration leaves undetermined"). Used by the bench calibration
(:mod:`~qada_gtsam.calibration.bench`) and the smoother's free intrinsics
(:mod:`~qada_gtsam.smoothing.trajectory`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.intrinsics import PARAMETER_NAMES, PARAMETERS_BY_NAME, Intrinsics

#: Relative standard deviation above which a parameter is reported as poorly observable
#: (relative to the scales of :func:`parameter_scales`).
POORLY_OBSERVABLE_RELATIVE_STD = 0.05


@dataclass(frozen=True)
class Observability:
    """How well the data determine the estimated parameters.

    Attributes
    ----------
    std : ndarray, shape (E,)
        Marginal standard deviations of the estimated parameters (``names``), in their units.
    correlation : ndarray, shape (E, E)
        Their correlation matrix.
    condition_number : float
        Of their marginal information after scaling each by :func:`parameter_scales`.
    poorly_observable : list of str
        Names whose relative std exceeds ``POORLY_OBSERVABLE_RELATIVE_STD``.
    names : list of str
        The estimated parameters, in order (default: ``um, vm, h``).
    height_distance : float, optional
        From a moving log (:func:`height_distance_trade`): how the poses trade with ``h``, as
        the relative change of the receiver's distance to its LEDs per relative change of
        ``h`` (median over the epochs). Near 1 the data fix only ``h`` over that distance: a 1%
        error in ``h`` moves every pose by about 1% of its distance to the LEDs.
    distance_m : float, optional
        The median distance from the receiver to the centroid of its LEDs, m (with
        ``height_distance``).
    scales : ndarray, shape (E,), optional
        The parameters' diagnostic scales (:func:`parameter_scales`).
    """

    std: NDArray[np.float64]
    correlation: NDArray[np.float64]
    condition_number: float
    poorly_observable: list[str] = field(default_factory=list)
    names: list[str] = field(default_factory=lambda: list(PARAMETER_NAMES[:3]))
    height_distance: float | None = None
    distance_m: float | None = None
    scales: NDArray[np.float64] | None = None

    @property
    def weak_direction(self) -> str | None:
        """``"h with the distance to the LEDs"`` when ``h`` is the least determined parameter
        (largest std against its scale, :func:`parameter_scales`) and the poses trade with it
        as a scale of their distance (``height_distance`` within
        :data:`HEIGHT_DISTANCE_BAND`); else ``None``."""
        if self.height_distance is None or "h" not in self.names:
            return None
        relative = self.relative_std
        if relative is None or int(np.argmax(relative)) != self.names.index("h"):
            return None
        low, high = HEIGHT_DISTANCE_BAND
        return "h with the distance to the LEDs" if low <= self.height_distance <= high else None

    @property
    def relative_std(self) -> NDArray[np.float64] | None:
        """``std`` over each parameter's diagnostic scale (None without the scales)."""
        return None if self.scales is None else self.std / self.scales

    def warning(self) -> str | None:
        """One line for the user when a parameter is poorly observable (None otherwise); it
        names the weak direction when :attr:`weak_direction` is the distance's."""
        if not self.poorly_observable:
            return None
        line = (f"poorly observable: {', '.join(self.poorly_observable)} (the log lacks "
                "orientation change); do not rely on these values")
        if self.weak_direction is None:
            return line
        index = self.names.index("h")
        scale = self.scales[index] if self.scales is not None else float("nan")
        percent = 100.0 * self.std[index] / scale if self.scales is not None else float("nan")
        return (f"{line}. The weak direction is h with the distance to the LEDs: the poses "
                f"scale with h ({self.height_distance:.2f}% of their distance per 1% of h), so "
                f"h's std of {percent:.2g}% is about {percent * (self.distance_m or 0) * 10:.3g} "
                "mm of distance; a bench log of known geometry or an IMU's metric scale "
                "resolves it (README, 'What a moving-log calibration leaves undetermined')")

    def to_dict(self) -> dict:
        return {"names": list(self.names), "std": self.std.tolist(),
                "std_m": self.std[:3].tolist(), "correlation": self.correlation.tolist(),
                "condition_number": self.condition_number,
                "poorly_observable": list(self.poorly_observable),
                "height_distance": self.height_distance, "distance_m": self.distance_m,
                "weak_direction": self.weak_direction}


def parameter_scales(names: Sequence[str], intrinsics: Intrinsics,
                     aperture_radius: float) -> NDArray[np.float64]:
    """Scale of each named parameter for the observability diagnostic (the set's
    :meth:`~qada_gtsam.intrinsics.ReceiverParameter.diagnostic_scale`)."""
    return np.array([PARAMETERS_BY_NAME[name].diagnostic_scale(aperture_radius, intrinsics.h)
                     for name in names])


def observability_of(covariance: NDArray[np.float64], intrinsics: Intrinsics,
                     aperture_radius: float, names: Sequence[str] | None = None, *,
                     height_distance: tuple[float, float] | None = None) -> Observability:
    """The diagnostic of the estimated parameters ``names`` (default ``um, vm, h``) with
    covariance (E, E) in their units (see :class:`Observability`); ``height_distance`` the
    ratio and distance of :func:`height_distance_trade` (a moving log's).

    A non-finite covariance (an elimination that found the system indeterminate) flags every
    parameter as poorly observable.
    """
    names = list(PARAMETER_NAMES[:3] if names is None else names)
    size = len(names)
    ratio, distance = (None, None) if height_distance is None else height_distance
    if not np.all(np.isfinite(covariance)):
        return Observability(np.full(size, np.inf), np.eye(size), float("inf"), names, names,
                             ratio, distance)
    std = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = covariance / np.outer(std, std)
    scale = parameter_scales(names, intrinsics, aperture_radius)
    scaled = covariance / np.outer(scale, scale)
    eigenvalues = np.linalg.eigvalsh(scaled)
    condition = float(eigenvalues[-1] / max(eigenvalues[0], 1e-300))
    relative = std / scale
    poor = [name for name, value in zip(names, relative, strict=True)
            if not value <= POORLY_OBSERVABLE_RELATIVE_STD]
    return Observability(std, np.nan_to_num(correlation), condition, poor, names, ratio,
                         distance, scale)


#: The range of :attr:`Observability.height_distance` in which ``h`` trades with the distance
#: to the LEDs (a pinhole seen head-on: exactly 1).
HEIGHT_DISTANCE_BAND = (0.5, 2.0)


def height_distance_trade(epochs: Sequence[EpochObservation], poses: Sequence[gtsam.Pose3],
                          d_pose_d_h: NDArray[np.float64], h: float
                          ) -> tuple[float, float] | None:
    """How a moving log's poses trade with ``h``.

    ``d_pose_d_h`` (K, 6) is how the poses move when ``h`` is held at another value (tangent
    ``[omega, v]`` per metre: the column of ``S = -H_xx^-1 H_x,theta`` for ``h``). For each
    epoch with LEDs, the change of the receiver's distance to their centroid relative to that
    distance, per relative change of ``h``: ``(u . R dv) h / d`` with ``u`` the unit vector
    from the centroid to the receiver. A pinhole looking straight at a plane of LEDs sees only
    ``h / d``, and gives exactly 1.

    Returns
    -------
    (ratio, distance_m) : tuple of float, or None
        The medians over the epochs (None without an epoch with LEDs).
    """
    ratios, distances = [], []
    for epoch, pose, derivative in zip(epochs, poses, d_pose_d_h, strict=True):
        if len(epoch) == 0 or not np.all(np.isfinite(derivative)):
            continue
        offset = np.asarray(pose.translation()) - epoch.led_positions.mean(axis=0)
        distance = float(np.linalg.norm(offset))
        moved = pose.rotation().matrix() @ derivative[3:]
        ratios.append(float(offset @ moved) / distance * h / distance)
        distances.append(distance)
    if not ratios:
        return None
    return float(np.median(ratios)), float(np.median(distances))
