"""Streaming inertial error-state EKF: propagated by every IMU sample, updated by every QADA epoch.

On filterpy's ``ExtendedKalmanFilter``, as :mod:`~qada_gtsam.online.ekf`. Nominal state: the
IMU's attitude ``world_R_imu``, position ``p`` and velocity ``v`` (world, m, m/s) and its biases
``b_a`` (m/s^2) and ``b_g`` (rad/s). Error state (15): ``[theta, dp, dv, db_a, db_g]`` with
``R_true = R Exp(theta)`` (right perturbation) and the others additive.

Propagation over a step ``dt`` with ``a = f - b_a`` and ``w = omega - b_g`` (the measurements
interpolated linearly between samples, as the factor graphs integrate them):
``R <- R Exp(w dt)``, ``p <- p + v dt + (R a + g) dt^2 / 2``, ``v <- v + (R a + g) dt``, with
``g = [0, 0, -gravity]``; error dynamics ``theta' = -[w]x theta - db_g``,
``dv' = -R [a]x theta - R db_a``, ``dp' = dv``, biases random walks, discretized to first order
(``F = I + A dt``, ``Q = G Q_c G^T dt`` from the IMU file's densities).

Update: the QADA model at the receiver pose ``world_T_imu * imu_T_rx``; its Jacobian for the
receiver's right perturbation ``xi_rx`` maps to the error state by
``xi_rx = Ad(rx_T_imu) [theta; R^T dp]``. After each update the error is retracted into the
nominal state and the covariance reset as in the constant-velocity EKF.

The filter starts at the first epoch with a start pose (4 or more LEDs), at rest under the
velocity prior's std and with zero biases under the IMU file's initial-bias std.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty, schmidt_update, state_sensitivity
from qada_gtsam.assessment.dark_rule import DarkRuleGuard
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.imu.validation import validate_imu
from qada_gtsam.inertial.preintegration import INITIAL_SPEED_STD, SUBSTEPS
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model import so3
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_covariance
from qada_gtsam.online.ekf import EkfEstimate
from qada_gtsam.online.update_clock import UpdateClock
from qada_gtsam.per_epoch.estimate import tracking_start
from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.rss_log import ImuTrack

#: Initial standard deviations of the attitude and position errors: rad, m.
_INITIAL_STD = (0.05, 0.05)


@dataclass(frozen=True)
class InertialEkfEstimate(EkfEstimate):
    """:class:`~qada_gtsam.online.ekf.EkfEstimate` with the IMU biases at each epoch
    (K, 6: accelerometer, gyroscope; NaN before the start), the mean time per IMU step (us) and
    the LED observations left out as too close to the importer's dark rule at the prediction
    (:mod:`~qada_gtsam.assessment.dark_rule`)."""

    biases: NDArray[np.float64] | None = None
    us_per_imu_step: float = float("nan")
    dark_rule_dropped: int = 0


class _Filter:
    """The nominal state, filterpy's filter for the error state, and the propagation."""

    def __init__(self, spec: ImuSpec, world_R_imu, position, bias_std,
                 considered: NDArray[np.float64] | None = None) -> None:
        self.spec = spec
        self.rotation, self.position = world_R_imu, position
        self.velocity = np.zeros(3)
        self.biases = np.zeros(6)  # accelerometer, gyroscope
        extra = 0 if considered is None else considered.shape[0]
        self.dim = 15 + extra  # the considered parameters after the 15 (Schmidt)
        self.ekf = ExtendedKalmanFilter(dim_x=self.dim, dim_z=2)
        self.ekf.x = np.zeros((self.dim, 1))
        self.ekf.P = np.zeros((self.dim, self.dim))
        self.ekf.P[:15, :15] = np.diag(np.concatenate([np.full(3, _INITIAL_STD[0]**2),
                                                       np.full(3, _INITIAL_STD[1]**2),
                                                       np.full(3, INITIAL_SPEED_STD**2),
                                                       np.square(bias_std)]))
        if considered is not None:
            self.ekf.P[15:, 15:] = considered
        self.gravity = np.array([0.0, 0.0, -spec.gravity])
        self.white = np.diag(np.concatenate([np.full(3, spec.accelerometer_noise_density**2),
                                             np.full(3, spec.gyroscope_noise_density**2),
                                             np.full(3, spec.accelerometer_random_walk**2),
                                             np.full(3, spec.gyroscope_random_walk**2)]))

    def propagate(self, force: NDArray[np.float64], rate: NDArray[np.float64], dt: float) -> None:
        a = force - self.biases[:3]
        w = rate - self.biases[3:]
        R = self.rotation
        world_a = R @ a + self.gravity
        self.position = self.position + self.velocity * dt + 0.5 * world_a * dt**2
        self.velocity = self.velocity + world_a * dt
        self.rotation = R @ so3.exp(w[None] * dt)[0]
        A = np.zeros((15, 15))
        A[0:3, 0:3] = -so3.skew(w[None])[0]
        A[0:3, 12:15] = -np.eye(3)
        A[3:6, 6:9] = np.eye(3)
        A[6:9, 0:3] = -R @ so3.skew(a[None])[0]
        A[6:9, 9:12] = -R
        G = np.zeros((15, 12))
        G[6:9, 0:3] = -R
        G[0:3, 3:6] = -np.eye(3)
        G[9:12, 6:9] = np.eye(3)
        G[12:15, 9:12] = np.eye(3)
        self.ekf.F = np.eye(self.dim)
        self.ekf.F[:15, :15] += A * dt
        self.ekf.Q = np.zeros((self.dim, self.dim))
        self.ekf.Q[:15, :15] = G @ self.white @ G.T * dt
        self.ekf.predict()

    def retract(self) -> None:
        delta = self.ekf.x.ravel()
        self.rotation = self.rotation @ so3.exp(delta[None, 0:3])[0]
        self.position = self.position + delta[3:6]
        self.velocity = self.velocity + delta[6:9]
        self.biases = self.biases + delta[9:15]
        reset = np.eye(self.dim)
        reset[0:3, 0:3] -= 0.5 * so3.skew(delta[None, 0:3])[0]
        self.ekf.P = reset @ self.ekf.P @ reset.T
        self.ekf.x = np.zeros((self.dim, 1))


def run_inertial_ekf(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                     receiver: ReceiverSpec, imu: ImuTrack, spec: ImuSpec, *,
                     intrinsics: Intrinsics | None = None,
                     consider: ParameterUncertainty | None = None) -> InertialEkfEstimate:
    """Filter a log with its IMU (module docstring); poses and covariances are the receiver's
    (``world_T_rx``, 6x6 in its tangent ``[omega, v]``). ``consider`` (the receiver file's
    parameters and covariance) makes it a Schmidt-Kalman filter: the parameters in the error
    state after the 15, with zero gain (:func:`~qada_gtsam.assessment.consider.schmidt_update`),
    so that the poses' covariances carry their uncertainty."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size != len(epochs) or np.any(np.diff(stamps) <= 0):
        raise ValueError("need one strictly increasing timestamp per epoch")
    k = ((intrinsics or receiver.intrinsics).model_vector() if consider is None
         else consider.selection.fixed)
    epochs = absolute_epochs(epochs, receiver, k, causal=True)
    sensitivities = None if consider is None else np.full((len(epochs), 6, consider.size),
                                                          np.nan)
    imu = validate_imu(imu, spec.update_rate).track
    times = imu.stamps_ns + round(spec.time_offset * 1e9)
    forces, rates = np.asarray(imu.linear_acceleration), np.asarray(imu.angular_velocity)
    rx_T_imu = gtsam.Pose3(spec.rx_T_imu)
    imu_T_rx = rx_T_imu.inverse()
    adjoint = rx_T_imu.AdjointMap()
    bias_std = np.concatenate([np.full(3, spec.accelerometer_bias_std),
                               np.full(3, spec.gyroscope_bias_std)])
    poses: list[gtsam.Pose3 | None] = [None] * len(epochs)
    covariances: list[NDArray[np.float64] | None] = [None] * len(epochs)
    biases = np.full((len(epochs), 6), np.nan)
    clock = UpdateClock(len(epochs))
    steps, step_seconds = 0, 0.0
    guard = DarkRuleGuard(k, receiver.aperture_radius)
    state: _Filter | None = None
    for index, epoch in enumerate(epochs):
        clock.start()
        if state is None:
            start = tracking_start(epoch, receiver, k)
            if start is None:
                continue
            body = start.compose(rx_T_imu)
            state = _Filter(spec, body.rotation().matrix(), np.asarray(body.translation()),
                            bias_std, None if consider is None else consider.covariance)
        else:
            step_clock = time.perf_counter()
            steps += _propagate(state, times, forces, rates, stamps[index - 1], stamps[index])
            step_seconds += time.perf_counter() - step_clock
        world_T_rx = gtsam.Pose3(gtsam.Rot3(state.rotation), state.position).compose(imu_T_rx)
        epoch = guard.clear(epoch, stamps[index] * 1e-9, world_T_rx)  # at the prediction
        if len(epoch):
            prediction = predict_mu(world_T_rx.rotation().matrix(),
                                    np.asarray(world_T_rx.translation()), epoch.led_positions,
                                    k, receiver.aperture_radius, jacobians=True,
                                    luminaires=epoch.luminaires)
            to_receiver = adjoint.copy()
            to_receiver[:, 3:6] = adjoint[:, 3:6] @ state.rotation.T  # d p world -> body
            jacobian = np.zeros((2 * len(epoch), state.dim))
            jacobian[:, :6] = prediction.d_mu_d_pose.reshape(-1, 6) @ to_receiver
            if consider is not None:
                jacobian[:, 15:] = consider.selection.columns(
                    prediction.d_mu_d_intrinsics).reshape(-1, consider.size)
            blocks = normdiff_covariance(prediction.mu, epoch.snr,  # at the prediction
                                         receiver.noise_correlation)
            noise = np.zeros((2 * len(epoch), 2 * len(epoch)))
            for row, block in enumerate(blocks):
                noise[2 * row:2 * row + 2, 2 * row:2 * row + 2] = block
            if consider is None:
                state.ekf.update(epoch.t.reshape(-1, 1), lambda _x, H=jacobian: H,
                                 lambda _x, mu=prediction.mu: mu.reshape(-1, 1), R=noise)
            else:  # Schmidt: the parameters keep the file's values
                delta, state.ekf.P = schmidt_update(state.ekf.P, jacobian, noise,
                                                    (epoch.t - prediction.mu).reshape(-1), 15)
                state.ekf.x = delta.reshape(-1, 1)
            state.retract()
        world_T_imu = gtsam.Pose3(gtsam.Rot3(state.rotation), state.position)
        poses[index] = world_T_imu.compose(imu_T_rx)
        to_receiver = adjoint.copy()
        to_receiver[:, 3:6] = adjoint[:, 3:6] @ state.rotation.T
        covariances[index] = to_receiver @ state.ekf.P[:6, :6] @ to_receiver.T
        biases[index] = state.biases
        clock.stop(index)
        if sensitivities is not None:
            sensitivities[index] = to_receiver @ state_sensitivity(state.ekf.P, 15)
    return InertialEkfEstimate(stamps, poses, covariances, clock.wall_ms, Intrinsics.from_vector(k),
                               biases=biases,
                               us_per_imu_step=1e6 * step_seconds / max(steps, 1),
                               dark_rule_dropped=guard.dropped,
                               cpu_ms_per_epoch=clock.cpu_ms,
                               parameter_sensitivities=sensitivities)


def _propagate(state: _Filter, times, forces, rates, start_ns: int, stop_ns: int) -> int:
    """Propagate from ``start_ns`` to ``stop_ns`` (receiver clock) by the samples between, each
    stretch in :data:`~qada_gtsam.inertial.preintegration.SUBSTEPS` interpolated steps; returns the
    steps taken (none where the stream has no samples: the state is held)."""
    first = int(np.searchsorted(times, start_ns, side="right")) - 1
    last = int(np.searchsorted(times, stop_ns, side="left"))
    if first < 0 or last >= times.size:
        return 0
    count = 0
    for row in range(first, last):
        begin, end = max(times[row], start_ns), min(times[row + 1], stop_ns)
        span = times[row + 1] - times[row]
        for sub in range(SUBSTEPS):
            middle = begin + (end - begin) * (sub + 0.5) / SUBSTEPS
            weight = (middle - times[row]) / span
            state.propagate(forces[row] + weight * (forces[row + 1] - forces[row]),
                            rates[row] + weight * (rates[row + 1] - rates[row]),
                            (end - begin) * 1e-9 / SUBSTEPS)
            count += 1
    return count
