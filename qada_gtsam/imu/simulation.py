"""A consistent IMU stream for a simulated trajectory (``qada simulate --imu``).

The trajectory is a function of time (``poses(seconds) -> (world_R_rx, world_t_rx)``, e.g.
:class:`~qada_gtsam.scenarios.trajectory.OfficeCircle`). The IMU rides on the receiver at
``rx_T_imu``: its orientation ``world_R_imu = world_R_rx rx_R_imu`` and position
``world_t_rx + world_R_rx rx_t_imu`` (the lever arm). It samples at ``update_rate`` on its own
clock, ``t_rx = t_imu + time_offset``, and measures in its own frame

- the angular rate ``omega = Log(R(t)^T R(t + h)) / h`` (central, ``h`` = 1e-4 s), and
- the specific force ``f = world_R_imu^T (a - g)`` with ``a`` the second difference of its
  position (``h`` = 1e-3 s) and ``g = [0, 0, -gravity]``,

plus biases (initial draws of ``gyroscope_bias_std`` / ``accelerometer_bias_std``, then random
walks at the file's densities) and white noise at the file's densities (``sigma / sqrt(dt)`` per
sample).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.model import so3
from qada_gtsam.rss_log import ImuTrack

PoseFunction = Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]]

_RATE_STEP_S = 1e-4
_ACCELERATION_STEP_S = 1e-3


@dataclass(frozen=True)
class SimulatedImu:
    """The stream and its truth: ``biases`` (K, 6) ``[gyroscope, accelerometer]`` at each sample
    (rad/s, m/s^2), and the noise-free ``angular_velocity`` and ``specific_force`` (K, 3)."""

    track: ImuTrack
    biases: NDArray[np.float64]
    angular_velocity: NDArray[np.float64]
    specific_force: NDArray[np.float64]


def imu_poses(poses: PoseFunction, spec: ImuSpec, rx_seconds: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``world_R_imu`` (K, 3, 3) and the IMU's world position (K, 3) at receiver-clock times."""
    world_R_rx, world_t_rx = poses(rx_seconds)
    return (world_R_rx @ spec.rx_R_imu,
            world_t_rx + np.einsum("kij,j->ki", world_R_rx, spec.rx_t_imu))


def true_imu_measurements(poses: PoseFunction, spec: ImuSpec, rx_seconds: NDArray[np.float64]
                          ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Noise-free angular rate (K, 3), rad/s, and specific force (K, 3), m/s^2, in the IMU frame
    (module docstring)."""
    h = _RATE_STEP_S
    before, _ = imu_poses(poses, spec, rx_seconds - h)
    after, _ = imu_poses(poses, spec, rx_seconds + h)
    rotation, _ = imu_poses(poses, spec, rx_seconds)
    rate = (so3.log(np.swapaxes(rotation, 1, 2) @ after)
            - so3.log(np.swapaxes(rotation, 1, 2) @ before)) / (2 * h)
    h = _ACCELERATION_STEP_S
    _, earlier = imu_poses(poses, spec, rx_seconds - h)
    _, now = imu_poses(poses, spec, rx_seconds)
    _, later = imu_poses(poses, spec, rx_seconds + h)
    acceleration = (later - 2 * now + earlier) / h**2
    gravity = np.array([0.0, 0.0, -spec.gravity])
    force = np.einsum("kji,kj->ki", rotation, acceleration - gravity)
    return rate, force


def simulate_imu(poses: PoseFunction, spec: ImuSpec, start_ns: int, duration_s: float,
                 rng: np.random.Generator, *, noise: bool = True) -> SimulatedImu:
    """The IMU stream over the trajectory's ``[0, duration_s]`` (module docstring): the
    trajectory's time 0 is ``start_ns`` on the receiver's clock; the IMU samples at
    ``start_ns + k / rate`` on its own clock (``k`` from a little before 0, so that the time
    offset leaves no epoch uncovered), which is ``k / rate + time_offset`` on the trajectory's.
    ``noise=False`` gives exact measurements with zero biases."""
    dt = 1.0 / spec.update_rate
    margin = int(np.ceil((abs(spec.time_offset) + dt) * spec.update_rate))
    count = int(np.floor(duration_s * spec.update_rate)) + 1 + 2 * margin
    imu_seconds = (np.arange(count) - margin) * dt
    rate, force = true_imu_measurements(poses, spec, imu_seconds + spec.time_offset)
    biases = np.zeros((count, 6))
    measured_rate, measured_force = rate.copy(), force.copy()
    if noise:
        initial = np.concatenate([rng.normal(0.0, spec.gyroscope_bias_std, 3),
                                  rng.normal(0.0, spec.accelerometer_bias_std, 3)])
        walk_std = np.sqrt(dt) * np.repeat([spec.gyroscope_random_walk,
                                            spec.accelerometer_random_walk], 3)
        steps = rng.normal(0.0, 1.0, (count, 6)) * walk_std
        steps[0] = 0.0
        biases = initial + np.cumsum(steps, axis=0)
        white = rng.normal(0.0, 1.0, (count, 6)) * np.repeat(
            [spec.gyroscope_noise_density, spec.accelerometer_noise_density], 3) / np.sqrt(dt)
        measured_rate = rate + biases[:, :3] + white[:, :3]
        measured_force = force + biases[:, 3:] + white[:, 3:]
    stamps = start_ns + np.round(imu_seconds * 1e9).astype(np.int64)
    return SimulatedImu(ImuTrack(stamps, measured_rate, measured_force), biases, rate, force)
