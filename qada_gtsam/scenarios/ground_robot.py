"""A ground robot's path through the office: a figure eight at one height over a level floor.

The receiver rides on the robot pointing up (its z axis the boresight, ``DESIGN.md``), its x axis
along the direction of travel, at ``height_m`` over the floor. The path is a figure eight about
``centre_m``: ``x = cx + a sin(phi)``, ``y = cy + b sin(2 phi)`` with ``phi`` advancing at a
constant rate chosen so that the mean speed is ``speed_m_s`` (the speed varies along the lobes, by
about 1.4 x); the heading follows the tangent, which never vanishes. The floor's unevenness tilts
the receiver by a small roll and pitch, ``tilt_deg * sin(2 pi f t + phase)`` with f = 0.31 and
0.23 Hz: its tilt stays under ``sqrt(2) * tilt_deg``. The height is exact: a level floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.scenarios.orientation import rot_x, rot_y, rot_z
from qada_gtsam.scenarios.trajectory import Trajectory

#: Roll and pitch frequencies of the floor's unevenness, Hz (incommensurate).
_TILT_HZ = (0.31, 0.23)
#: Samples of one lap for its length (the mean speed's normalization).
_LENGTH_SAMPLES = 4096


@dataclass(frozen=True)
class GroundRobotPath:
    """The path of the module docstring as a function of time (m, s, degrees, rad)."""

    speed_m_s: float = 0.5
    height_m: float = 0.30
    centre_m: tuple[float, float] = (2.5, 2.5)
    half_length_m: float = 1.8
    half_width_m: float = 0.9
    tilt_deg: float = 1.4
    phases: tuple[float, float] = (0.0, 0.0)
    lap_phase_rad: float = 0.0

    def lap_s(self) -> float:
        """The time of one lap, s."""
        phi = np.linspace(0.0, 2 * np.pi, _LENGTH_SAMPLES, endpoint=False)
        speed_per_phi = np.hypot(self.half_length_m * np.cos(phi),
                                 2 * self.half_width_m * np.cos(2 * phi))
        return float(np.mean(speed_per_phi) * 2 * np.pi / self.speed_m_s)

    def poses(self, seconds: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``world_R_rx`` (K, 3, 3) and ``world_t_rx`` (K, 3), m, at ``seconds`` (K,)."""
        seconds = np.asarray(seconds, dtype=np.float64)
        phi = 2 * np.pi * seconds / self.lap_s() + self.lap_phase_rad
        a, b = self.half_length_m, self.half_width_m
        world_t_rx = np.column_stack([self.centre_m[0] + a * np.sin(phi),
                                      self.centre_m[1] + b * np.sin(2 * phi),
                                      np.full(phi.shape, self.height_m)])
        heading = np.arctan2(2 * b * np.cos(2 * phi), a * np.cos(phi))
        amplitude = np.radians(self.tilt_deg)
        roll = amplitude * np.sin(2 * np.pi * _TILT_HZ[0] * seconds + self.phases[0])
        pitch = amplitude * np.sin(2 * np.pi * _TILT_HZ[1] * seconds + self.phases[1])
        return rot_z(heading) @ rot_x(roll) @ rot_y(pitch), world_t_rx


def ground_robot(*, speed_m_s: float = 0.5, rate_hz: float = 50.0, duration_s: float = 60.0,
                 height_m: float = 0.30, tilt_deg: float = 1.4,
                 rng: np.random.Generator | None = None,
                 lap_phase_rad: float = 0.0) -> tuple[Trajectory, GroundRobotPath]:
    """The path sampled at ``rate_hz`` for ``duration_s``, and the path; the tilt's phases are
    drawn from ``rng`` (none: zero)."""
    if not (speed_m_s > 0 and rate_hz > 0 and duration_s > 0):
        raise ValueError("speed, rate and duration must be positive")
    count = int(np.floor(duration_s * rate_hz)) + 1
    seconds = np.arange(count) / rate_hz
    phases = (0.0, 0.0) if rng is None else tuple(float(p) for p in rng.uniform(0.0, 2 * np.pi, 2))
    path = GroundRobotPath(speed_m_s, height_m, tilt_deg=tilt_deg, phases=phases,
                           lap_phase_rad=lap_phase_rad)
    world_R_rx, world_t_rx = path.poses(seconds)
    stamps = np.round(seconds * 1e9).astype(np.int64)
    return Trajectory(stamps, world_R_rx, world_t_rx), path
