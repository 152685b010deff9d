"""Timed trajectories of a moving receiver: the paper's office circle travelled at constant speed
with a smooth orientation wobble (issue 6)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.scenarios.orientation import rot_x, rot_y, rot_z

#: Wobble frequencies (Hz) of roll and pitch: slow head-like motion, incommensurate.
_WOBBLE_HZ = (0.23, 0.17)


@dataclass(frozen=True)
class Trajectory:
    """Poses of a receiver at increasing timestamps.

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (K,)
        Sample times, integer nanoseconds.
    world_R_rx : ndarray, shape (K, 3, 3)
    world_t_rx : ndarray, shape (K, 3)
        True poses, m.
    """

    stamps_ns: NDArray[np.int64]
    world_R_rx: NDArray[np.float64]
    world_t_rx: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.stamps_ns.size)


@dataclass(frozen=True)
class OfficeCircle:
    """The office circle as a function of time (:func:`office_circle_trajectory` samples it; the
    IMU simulator differentiates it). ``phases`` are the wobble's (rad); ``lap_phase_rad`` is
    where on the circle the path starts (0: at +x of the centre)."""

    speed_m_s: float = 0.5
    wobble_deg: float = 10.0
    centre_m: tuple[float, float, float] = (2.5, 2.5, 1.2)
    radius_m: float = 1.5
    z_amplitude_m: float = 0.2
    z_periods: int = 3
    phases: tuple[float, float] = (0.0, 0.0)
    lap_phase_rad: float = 0.0

    def poses(self, seconds: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``world_R_rx`` (K, 3, 3) and ``world_t_rx`` (K, 3), m, at ``seconds`` (K,)."""
        seconds = np.asarray(seconds, dtype=np.float64)
        angle = self.speed_m_s * seconds / self.radius_m + self.lap_phase_rad
        centre = np.asarray(self.centre_m, dtype=np.float64)
        world_t_rx = np.column_stack([centre[0] + self.radius_m * np.cos(angle),
                                      centre[1] + self.radius_m * np.sin(angle),
                                      centre[2] + self.z_amplitude_m * np.sin(self.z_periods * angle)])
        amplitude = np.radians(self.wobble_deg)
        roll = amplitude * np.sin(2 * np.pi * _WOBBLE_HZ[0] * seconds + self.phases[0])
        pitch = amplitude * np.sin(2 * np.pi * _WOBBLE_HZ[1] * seconds + self.phases[1])
        heading = rot_z(angle + np.pi / 2)
        return heading @ rot_x(roll) @ rot_y(pitch), world_t_rx


def office_circle_trajectory(*, speed_m_s: float = 0.5, rate_hz: float = 50.0,
                             duration_s: float = 60.0, wobble_deg: float = 10.0,
                             centre_m: tuple[float, float, float] = (2.5, 2.5, 1.2),
                             radius_m: float = 1.5, z_amplitude_m: float = 0.2,
                             z_periods: int = 3, rng: np.random.Generator | None = None
                             ) -> Trajectory:
    """The circle of Fig. 6 travelled at ``speed_m_s``, sampled at ``rate_hz`` for ``duration_s``.

    The receiver points up with its x axis along the direction of travel; roll and pitch wobble as
    ``wobble_deg * sin(2 pi f t + phase)`` with f = 0.23 and 0.17 Hz and random phases (``rng``).
    The height follows the paper's sinusoid, ``z_periods`` periods per lap.
    """
    trajectory, _ = office_circle(speed_m_s=speed_m_s, rate_hz=rate_hz, duration_s=duration_s,
                                  wobble_deg=wobble_deg, centre_m=centre_m, radius_m=radius_m,
                                  z_amplitude_m=z_amplitude_m, z_periods=z_periods, rng=rng)
    return trajectory


def office_circle(*, speed_m_s: float = 0.5, rate_hz: float = 50.0, duration_s: float = 60.0,
                  wobble_deg: float = 10.0,
                  centre_m: tuple[float, float, float] = (2.5, 2.5, 1.2), radius_m: float = 1.5,
                  z_amplitude_m: float = 0.2, z_periods: int = 3,
                  rng: np.random.Generator | None = None,
                  lap_phase_rad: float = 0.0) -> tuple[Trajectory, OfficeCircle]:
    """:func:`office_circle_trajectory` and the continuous circle it samples, starting at
    ``lap_phase_rad`` on the circle."""
    if not (speed_m_s > 0 and rate_hz > 0 and duration_s > 0):
        raise ValueError("speed, rate and duration must be positive")
    count = int(np.floor(duration_s * rate_hz)) + 1
    seconds = np.arange(count) / rate_hz
    phases = (0.0, 0.0) if rng is None else tuple(float(p) for p in rng.uniform(0.0, 2 * np.pi, 2))
    circle = OfficeCircle(speed_m_s, wobble_deg, centre_m, radius_m, z_amplitude_m, z_periods,
                          phases, lap_phase_rad)
    world_R_rx, world_t_rx = circle.poses(seconds)
    stamps = np.round(seconds * 1e9).astype(np.int64)
    return Trajectory(stamps, world_R_rx, world_t_rx), circle
