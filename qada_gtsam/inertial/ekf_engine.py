"""The inertial error-state EKF between epochs, for the streaming tracker
(:class:`~qada_gtsam.online.streaming.StreamingTracker`): the filter of
:mod:`~qada_gtsam.inertial.ekf` as an :class:`~qada_gtsam.online.engine.Engine` that also takes
IMU samples (:meth:`InertialEkfEngine.push_imu`).

IMU samples are kept by the rule of :func:`~qada_gtsam.imu.validation.validate_imu` (one is kept
when its stamp is later than every kept one and its six values are finite; the others are
counted by that function's reasons), shifted to the receiver clock by the IMU file's time
offset, and held in :class:`ImuBuffer` until the epochs after them have used them: the buffer
keeps the last sample at or before the last epoch tracked and those after it, at most
:data:`MAX_IMU_BUFFER_S` of them. An epoch's update propagates from the previous epoch by the
samples between (interpolated, :func:`propagate`), as the offline filter always did; the
streaming tracker releases an epoch only once a sample at or after it has arrived (or the IMU
has been silent too long, :data:`~qada_gtsam.online.streaming.IMU_WAIT_NS`), so that the
samples an update uses are those a finished log gives it.
"""

from __future__ import annotations

import time
from collections import deque

import gtsam
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty, schmidt_update, state_sensitivity
from qada_gtsam.assessment.dark_rule import DarkRuleGuard
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.inertial.preintegration import INITIAL_SPEED_STD, SUBSTEPS
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model import so3
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_covariance
from qada_gtsam.online.engine import EngineUpdate
from qada_gtsam.per_epoch.estimate import tracking_start
from qada_gtsam.per_epoch.start_gate import StartCandidate

#: Initial standard deviations of the attitude and position errors: rad, m.
_INITIAL_STD = (0.05, 0.05)
#: Most IMU time the buffer holds, s: samples older than that before the last one are dropped
#: (counted). An RSS stream that stops while the IMU runs on would otherwise grow it without end;
#: the next epoch then propagates over what is left (ten minutes at 200 Hz is 120 000 samples).
MAX_IMU_BUFFER_S = 600.0


_EYE3 = np.eye(3)


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``[v]x`` of one 3-vector (:func:`~qada_gtsam.model.so3.skew` without the batch)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _exp(omega: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rodrigues' formula for one rotation vector, as :func:`~qada_gtsam.model.so3.exp`."""
    angle = float(np.linalg.norm(omega))
    w = _skew(omega / max(angle, 1e-300))
    return _EYE3 + np.sin(angle) * w + (1.0 - np.cos(angle)) * w @ w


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
        self._white_diagonal = np.concatenate([np.full(3, spec.accelerometer_noise_density**2),
                                               np.full(3, spec.gyroscope_noise_density**2),
                                               np.full(3, spec.accelerometer_random_walk**2),
                                               np.full(3, spec.gyroscope_random_walk**2)])
        self._identity = np.eye(self.dim)
        self._constant_noise = np.zeros((self.dim, self.dim))  # Q / dt but the rotated block
        for row, column in ((0, 3), (9, 6), (12, 9)):
            self._constant_noise[row:row + 3, row:row + 3] = np.diag(
                self._white_diagonal[column:column + 3])

    def propagate(self, force: NDArray[np.float64], rate: NDArray[np.float64], dt: float) -> None:
        a = force - self.biases[:3]
        w = rate - self.biases[3:]
        R = self.rotation
        world_a = R @ a + self.gravity
        self.position = self.position + self.velocity * dt + 0.5 * world_a * dt**2
        self.velocity = self.velocity + world_a * dt
        self.rotation = R @ _exp(w * dt)
        # F = I + A dt and Q = G Q_c G^T dt written by blocks (this runs 800 times a second)
        F = self._identity.copy()
        F[0:3, 0:3] -= _skew(w) * dt
        F[0:3, 12:15] = -_EYE3 * dt
        F[3:6, 6:9] = _EYE3 * dt
        F[6:9, 0:3] = -R @ _skew(a) * dt
        F[6:9, 9:12] = -R * dt
        Q = self._constant_noise * dt
        Q[6:9, 6:9] = (R * self._white_diagonal[0:3]) @ R.T * dt
        self.ekf.F, self.ekf.Q = F, Q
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


class ImuBuffer:
    """IMU samples in the receiver clock, as the tracker may still need them (module docstring).

    Attributes
    ----------
    dropped : int
        Samples dropped unused because the buffer held :data:`MAX_IMU_BUFFER_S`.
    """

    def __init__(self, spec: ImuSpec) -> None:
        self.offset_ns = round(spec.time_offset * 1e9)
        self.limit = max(2, int(np.ceil(MAX_IMU_BUFFER_S * spec.update_rate)))
        self._times: deque[int] = deque()
        self._rates: deque[NDArray[np.float64]] = deque()
        self._forces: deque[NDArray[np.float64]] = deque()
        self._newest: int | None = None  # IMU clock
        self.dropped = 0

    @property
    def newest_ns(self) -> int | None:
        """The newest kept sample's stamp in the receiver clock, ns (``None``: none yet)."""
        return None if self._newest is None else self._newest + self.offset_ns

    def push(self, stamp_ns: int, angular_velocity: NDArray[np.float64],
             linear_acceleration: NDArray[np.float64]) -> str | None:
        """Keep one sample (IMU clock, rad/s, m/s^2), or say why not: ``non-finite``,
        ``duplicate`` or ``out of order`` (:func:`~qada_gtsam.imu.validation.validate_imu`'s
        reasons)."""
        if not (np.all(np.isfinite(angular_velocity))
                and np.all(np.isfinite(linear_acceleration))):
            return "non-finite"
        if self._newest is not None and stamp_ns <= self._newest:
            return "duplicate" if stamp_ns == self._newest else "out of order"
        self._newest = stamp_ns
        self._times.append(stamp_ns + self.offset_ns)
        self._rates.append(np.asarray(angular_velocity, dtype=float))
        self._forces.append(np.asarray(linear_acceleration, dtype=float))
        if len(self._times) > self.limit:
            self._pop()
            self.dropped += 1
        return None

    def arrays(self) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """Stamps (receiver clock, ns) (S,), accelerometer (S, 3) and gyroscope (S, 3)."""
        if not self._times:
            return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
        return (np.fromiter(self._times, np.int64, len(self._times)), np.array(self._forces),
                np.array(self._rates))

    def trim(self, used_until_ns: int) -> None:
        """Forget the samples before the last one at or before ``used_until_ns``: the next
        interval starts there."""
        while len(self._times) > 1 and self._times[1] <= used_until_ns:
            self._pop()

    def _pop(self) -> None:
        self._times.popleft()
        self._rates.popleft()
        self._forces.popleft()


class ImuIntake:
    """An engine's IMU side: samples into its :class:`ImuBuffer` (``imu``)."""

    imu: ImuBuffer

    @property
    def imu_newest_ns(self) -> int | None:
        """The newest IMU sample in the receiver clock, ns."""
        return self.imu.newest_ns

    def push_imu(self, stamp_ns: int, angular_velocity: NDArray[np.float64],
                 linear_acceleration: NDArray[np.float64]) -> str | None:
        """One IMU sample (:meth:`ImuBuffer.push`)."""
        return self.imu.push(stamp_ns, angular_velocity, linear_acceleration)


class ClosedFormStart:
    """The inertial EKF's start: the first epoch with a closed-form pose from 4 or more LEDs
    (:func:`~qada_gtsam.per_epoch.estimate.tracking_start`), under the filter's initial
    attitude and position std (:data:`_INITIAL_STD`)."""

    def __init__(self, receiver: ReceiverSpec, k: NDArray[np.float64]) -> None:
        self.receiver, self.k = receiver, k
        self.waited = 0

    def offer(self, epoch: EpochObservation, stamp_ns: int) -> StartCandidate | None:
        pose = tracking_start(epoch, self.receiver, self.k)
        if pose is None:
            self.waited += 1
            return None
        return StartCandidate(stamp_ns * 1e-9, pose, np.diag(np.repeat(
            np.square(_INITIAL_STD), 3)))


class InertialEkfEngine(ImuIntake):
    """The inertial EKF of :mod:`~qada_gtsam.inertial.ekf` between epochs (module docstring).

    Parameters
    ----------
    receiver : ReceiverSpec
    spec : ImuSpec
    intrinsics : Intrinsics, optional
        Default: the receiver's.
    consider : ParameterUncertainty, optional
        The Schmidt-Kalman form (the receiver file's parameters, considered).
    """

    def __init__(self, receiver: ReceiverSpec, spec: ImuSpec, *,
                 intrinsics: Intrinsics | None = None,
                 consider: ParameterUncertainty | None = None) -> None:
        self.receiver, self.spec, self.consider = receiver, spec, consider
        self.k = ((intrinsics or receiver.intrinsics).model_vector() if consider is None
                  else consider.selection.fixed)
        self.gate = ClosedFormStart(receiver, self.k)
        self.guard = DarkRuleGuard(self.k, receiver.aperture_radius)
        self.imu = ImuBuffer(spec)
        self.rx_T_imu = gtsam.Pose3(spec.rx_T_imu)
        self.imu_T_rx = self.rx_T_imu.inverse()
        self.adjoint = self.rx_T_imu.AdjointMap()
        self.bias_std = np.concatenate([np.full(3, spec.accelerometer_bias_std),
                                        np.full(3, spec.gyroscope_bias_std)])
        self.state: _Filter | None = None
        self.steps, self.step_seconds = 0, 0.0
        self._previous_ns: int | None = None

    @property
    def tracking(self) -> bool:
        return self.state is not None

    def update(self, index: int, stamp_ns: int, dt_s: float | None, epoch: EpochObservation,
               start: StartCandidate | None) -> EngineUpdate:
        """Start at ``start``, or propagate from the previous epoch; then the QADA update."""
        if start is not None:
            body = start.pose.compose(self.rx_T_imu)
            self.state = _Filter(self.spec, body.rotation().matrix(),
                                 np.asarray(body.translation()), self.bias_std,
                                 None if self.consider is None else self.consider.covariance)
        else:
            step_clock = time.perf_counter()
            self.steps += propagate(self.state, *self.imu.arrays(), self._previous_ns,
                                    stamp_ns)
            self.step_seconds += time.perf_counter() - step_clock
        self._previous_ns = stamp_ns
        self.imu.trim(stamp_ns)
        state = self.state
        world_T_rx = gtsam.Pose3(gtsam.Rot3(state.rotation), state.position).compose(
            self.imu_T_rx)
        epoch = self.guard.clear(epoch, stamp_ns * 1e-9, world_T_rx)  # at the prediction
        if len(epoch):
            self._measurement_update(epoch, world_T_rx)
        pose = gtsam.Pose3(gtsam.Rot3(state.rotation), state.position).compose(self.imu_T_rx)
        return EngineUpdate(pose, state.velocity.copy(), timed=True,
                            imu_biases=state.biases.copy())

    def _measurement_update(self, epoch: EpochObservation, world_T_rx: gtsam.Pose3) -> None:
        state, consider, receiver = self.state, self.consider, self.receiver
        prediction = predict_mu(world_T_rx.rotation().matrix(),
                                np.asarray(world_T_rx.translation()), epoch.led_positions,
                                self.k, receiver.aperture_radius, jacobians=True,
                                luminaires=epoch.luminaires)
        jacobian = np.zeros((2 * len(epoch), state.dim))
        jacobian[:, :6] = prediction.d_mu_d_pose.reshape(-1, 6) @ self._to_receiver()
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

    def _to_receiver(self) -> NDArray[np.float64]:
        """``d xi_rx / d [theta, dp]``: the adjoint, with the position in the world."""
        to_receiver = self.adjoint.copy()
        to_receiver[:, 3:6] = self.adjoint[:, 3:6] @ self.state.rotation.T
        return to_receiver

    def covariance(self, index: int
                   ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """The receiver pose's covariance (6x6) and, with ``consider``, its sensitivity (6xE)."""
        to_receiver = self._to_receiver()
        covariance = to_receiver @ self.state.ekf.P[:6, :6] @ to_receiver.T
        if self.consider is None:
            return covariance, None
        return covariance, to_receiver @ state_sensitivity(self.state.ekf.P, 15)

    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_vector(self.k)


def propagate(state: _Filter, times, forces, rates, start_ns: int, stop_ns: int) -> int:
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
