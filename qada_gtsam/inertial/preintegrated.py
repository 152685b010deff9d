"""GTSAM's preintegrated IMU intervals as arrays, and its ``CombinedImuFactor`` error with exact
Jacobians for every interval at once (numpy): the IMU term of the banded inertial smoother
(:mod:`~qada_gtsam.inertial.banded`).

GTSAM integrates (``PreintegratedCombinedMeasurements``, tangent-space preintegration, bias
estimate zero); from each interval this module keeps what its factor uses: the preintegrated
tangent vector ``zeta = [theta, p, v]`` (9,), its derivative with respect to the bias (9, 6: the
accelerometer's, then the gyroscope's; the correction is linear), the interval's length, and the
factor's noise model as its whitening matrix ``R`` (15, 15), read from the factor itself.

The error is GTSAM's (``PreintegrationBase::computeErrorAndJacobians`` and
``NavState::localCoordinates``, tangent preintegration, no Coriolis): with
``zeta = zeta_0 + Z b_i``,

    R_hat = R_i Exp(theta)
    t_hat = t_i + R_i p + dt v_i + dt^2 / 2 g
    v_hat = v_i + R_i v + dt g
    e = [Log(R_j^T R_hat), R_j^T (t_hat - t_j), R_j^T (v_hat - v_j), b_i - b_j]

for the IMU's navigation states ``(R, t, v)`` in the world (gravity ``g`` along world -z) and
its biases ``b``. The Jacobians are for the smoother's state step per epoch
:data:`STATE` = ``[omega, dp, dv, db]``: the pose's right perturbation ``R Exp(omega)``, ``t + R
dp`` (GTSAM's ``Pose3`` chart to first order), the world velocity ``v + dv`` and the bias ``b +
db``, as GTSAM's ``Vector3`` and ``ConstantBias`` retract. The tests hold error and Jacobians to
GTSAM's factor and to numerical differentiation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.inertial.preintegration import ImuIntervals, preintegration_parameters
from qada_gtsam.model import so3

#: Error and state dimensions: navigation (rotation, position, velocity) and bias.
NAV, BIAS = 9, 6
#: Unknowns per epoch of the inertial smoother: pose ``[omega, dp]``, velocity, bias.
STATE = NAV + BIAS


@dataclass(frozen=True)
class PreintegratedIntervals:
    """The preintegrated IMU of the intervals between consecutive epochs (M = epochs - 1).

    Attributes
    ----------
    covered : ndarray of bool, shape (M,)
        Whether the IMU covers the interval (else the rows below are zero).
    dt : ndarray, shape (M,)
        Preintegrated time, s.
    zeta : ndarray, shape (M, 9)
        GTSAM's tangent preintegration ``[theta (rad), p (m), v (m/s)]`` at zero bias.
    zeta_d_bias : ndarray, shape (M, 9, 6)
        Its derivative with respect to the bias (accelerometer m/s^2, then gyroscope rad/s).
    whiteners : ndarray, shape (M, 15, 15) or (M, 15)
        The factor's whitening matrix ``R`` (``R^T R`` its information), or its diagonal when
        every factor's noise model is diagonal (GTSAM 4.3 builds the ``CombinedImuFactor``'s
        from the diagonal of the preintegrated covariance).
    gravity : ndarray, shape (3,)
        World gravity, m/s^2.
    """

    covered: NDArray[np.bool_]
    dt: NDArray[np.float64]
    zeta: NDArray[np.float64]
    zeta_d_bias: NDArray[np.float64]
    whiteners: NDArray[np.float64]
    gravity: NDArray[np.float64]

    def whiten(self, rows: slice, errors: NDArray[np.float64],
               jacobians: Sequence[NDArray[np.float64]] = ()):
        """``R e`` of the intervals ``rows`` (B, 15), and ``R J`` of each of ``jacobians``
        (B, 15, n)."""
        whiteners = self.whiteners[rows]
        if whiteners.ndim == 2:
            return (whiteners * errors,
                    *(whiteners[:, :, None] * jacobian for jacobian in jacobians))
        return ((whiteners @ errors[..., None])[..., 0],
                *(whiteners @ jacobian for jacobian in jacobians))

    def whitener(self, index: int) -> NDArray[np.float64]:
        """Interval ``index``'s whitening matrix ``R``, (15, 15)."""
        whitener = self.whiteners[index]
        return np.diag(whitener) if whitener.ndim == 1 else whitener

    @property
    def nbytes(self) -> int:
        """Bytes held (for the memory per epoch of BENCHMARKS.md)."""
        return sum(array.nbytes for array in (self.covered, self.dt, self.zeta,
                                              self.zeta_d_bias, self.whiteners))


def preintegrated_intervals(intervals: ImuIntervals, spec: ImuSpec) -> PreintegratedIntervals:
    """Integrate every covered interval with GTSAM and keep what its factor uses (module
    docstring). The bias derivative is read from ``predict`` at unit biases from the origin
    (exact: the correction is linear, and ``theta`` is recovered by ``Logmap``)."""
    params = preintegration_parameters(spec)
    gravity = np.asarray(params.n_gravity, dtype=np.float64)
    count = len(intervals.samples)
    covered = np.array([interval is not None for interval in intervals.samples], dtype=bool)
    dt, zeta = np.zeros(count), np.zeros((count, NAV))
    zeta_d_bias = np.zeros((count, NAV, BIAS))
    whiteners = np.zeros((count, STATE))  # the diagonal, until a factor's model is not
    origin = gtsam.NavState(gtsam.Rot3(), np.zeros(3), np.zeros(3))
    unit_biases = [gtsam.imuBias.ConstantBias(unit[:3], unit[3:]) for unit in np.eye(BIAS)]
    zero_bias = gtsam.imuBias.ConstantBias()
    for index in np.flatnonzero(covered):
        measurements = intervals.preintegrate(int(index), params, zero_bias)
        length = measurements.deltaTij()
        dt[index] = length
        zeta[index] = np.concatenate([gtsam.Rot3.Logmap(measurements.deltaRij()),
                                      measurements.deltaPij(), measurements.deltaVij()])
        for column, bias in enumerate(unit_biases):
            state = measurements.predict(origin, bias)
            zeta_d_bias[index, :, column] = np.concatenate([
                gtsam.Rot3.Logmap(state.attitude()),
                state.position() - 0.5 * length**2 * gravity,
                state.velocity() - length * gravity]) - zeta[index]
        model = gtsam.CombinedImuFactor(0, 1, 2, 3, 4, 5, measurements).noiseModel()
        if isinstance(model, gtsam.noiseModel.Diagonal) and whiteners.ndim == 2:
            whiteners[index] = model.invsigmas()
            continue
        if whiteners.ndim == 2:
            whiteners = whiteners[:, :, None] * np.eye(STATE)
        whiteners[index] = model.R()
    return PreintegratedIntervals(covered, dt, zeta, zeta_d_bias, whiteners, gravity)


@dataclass
class NavigationStates:
    """The IMU's states at a stack of epochs: ``world_R_imu`` (B, 3, 3), ``world_t_imu`` (B, 3)
    m, world velocity (B, 3) m/s, bias (B, 6) (accelerometer m/s^2, gyroscope rad/s)."""

    rotations: NDArray[np.float64]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    biases: NDArray[np.float64]

    def rows(self, rows) -> NavigationStates:
        """The states of epochs ``rows`` (a slice or an index array)."""
        return NavigationStates(self.rotations[rows], self.positions[rows],
                                self.velocities[rows], self.biases[rows])

    def retract(self, step: NDArray[np.float64]) -> NavigationStates:
        """The states moved by ``step`` (B, 15) (module docstring's chart)."""
        return NavigationStates(
            self.rotations @ so3.exp(step[:, 0:3]),
            self.positions + (self.rotations @ step[:, 3:6, None])[..., 0],
            self.velocities + step[:, 6:9], self.biases + step[:, 9:15])


def imu_errors(before: NavigationStates, after: NavigationStates, zeta: NDArray[np.float64],
               zeta_d_bias: NDArray[np.float64], dt: NDArray[np.float64],
               gravity: NDArray[np.float64], jacobians: bool = False):
    """The factor's (unwhitened) errors of B intervals from the states ``before`` to ``after``
    (module docstring), shape (B, 15); with ``jacobians`` also their derivatives with respect to
    the state steps before and after, each (B, 15, 15)."""
    rotation_i, rotation_j = before.rotations, after.rotations
    corrected = zeta + np.einsum("bij,bj->bi", zeta_d_bias, before.biases)
    theta, delta_p, delta_v = corrected[:, 0:3], corrected[:, 3:6], corrected[:, 6:9]
    dt_column = dt[:, None]
    rotation_j_t = np.swapaxes(rotation_j, 1, 2)
    exp_theta = so3.exp(theta)
    relative = rotation_j_t @ rotation_i @ exp_theta
    predicted_t = (before.positions + np.einsum("bij,bj->bi", rotation_i, delta_p)
                   + dt_column * before.velocities + 0.5 * dt_column**2 * gravity)
    predicted_v = (before.velocities + np.einsum("bij,bj->bi", rotation_i, delta_v)
                   + dt_column * gravity)
    error_r = so3.log(relative)
    error_p = np.einsum("bij,bj->bi", rotation_j_t, predicted_t - after.positions)
    error_v = np.einsum("bij,bj->bi", rotation_j_t, predicted_v - after.velocities)
    errors = np.concatenate([error_r, error_p, error_v, before.biases - after.biases], axis=1)
    if not jacobians:
        return errors
    count = errors.shape[0]
    d_before, d_after = np.zeros((count, STATE, STATE)), np.zeros((count, STATE, STATE))
    log_inverse = so3.log_derivative(error_r)
    j_to_i = rotation_j_t @ rotation_i
    d_before[:, 0:3, 0:3] = log_inverse @ np.swapaxes(exp_theta, 1, 2)
    d_before[:, 3:6, 0:3] = -j_to_i @ so3.skew(delta_p)
    d_before[:, 3:6, 3:6] = j_to_i
    d_before[:, 3:6, 6:9] = dt[:, None, None] * rotation_j_t
    d_before[:, 6:9, 0:3] = -j_to_i @ so3.skew(delta_v)
    d_before[:, 6:9, 6:9] = rotation_j_t
    d_before[:, 0:3, 9:15] = log_inverse @ so3.exp_derivative(theta) @ zeta_d_bias[:, 0:3]
    d_before[:, 3:6, 9:15] = j_to_i @ zeta_d_bias[:, 3:6]
    d_before[:, 6:9, 9:15] = j_to_i @ zeta_d_bias[:, 6:9]
    d_before[:, 9:15, 9:15] = np.eye(BIAS)
    d_after[:, 0:3, 0:3] = -log_inverse @ np.swapaxes(relative, 1, 2)
    d_after[:, 3:6, 0:3] = so3.skew(error_p)
    d_after[:, 3:6, 3:6] = -np.eye(3)
    d_after[:, 6:9, 0:3] = so3.skew(error_v)
    d_after[:, 6:9, 6:9] = -rotation_j_t
    d_after[:, 9:15, 9:15] = -np.eye(BIAS)
    return errors, d_before, d_after
