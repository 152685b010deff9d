"""The batch smoother with an IMU: GTSAM's preintegrated inertial factors between QADA epochs.

Per QADA epoch ``i`` the graph holds the IMU's navigation state (``world_T_imu`` as ``x_i`` and
its world velocity ``v_i``) and the IMU's bias ``b_i`` (accelerometer, gyroscope). Consecutive
epochs are joined by GTSAM's ``CombinedImuFactor`` over the IMU samples between them
(``PreintegratedCombinedMeasurements``, gravity along world -z, the IMU file's noise densities and
bias random walks): it replaces the motion prior. The QADA factors act on the receiver pose
``world_T_imu * imu_T_rx`` (:func:`~qada_gtsam.factors.normdiff.body_pose_factor`). The biases
start at zero under a prior of the file's initial-bias std; the velocities start from the
per-epoch poses' differences; no static start is assumed, and epochs without LEDs still get a
pose from the IMU. The graph holds GTSAM's own value types (``imuBias.ConstantBias``), so it is
solved by GTSAM's ``LevenbergMarquardtOptimizer``.

IMU samples are put on the receiver's clock by the file's ``time_offset`` (``t_rx = t_imu +
offset``) and held constant until the next sample (GTSAM's zero-order hold). An interval between
two epochs that the IMU stream does not cover (a gap longer than :data:`MAX_IMU_GAP_SAMPLES`
sample periods, or after the stream stopped) gets the constant-velocity prior and a bias random
walk instead, and is counted.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.estimation.batch_smoother import batch_start
from qada_gtsam.estimation.noise_level import absolute_epochs
from qada_gtsam.factors.motion import ConstantVelocityPrior, pose_key, velocity_key
from qada_gtsam.factors.normdiff import NormDiffModel, body_pose_factor
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.imu.validation import ImuValidation, validate_imu
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.rss_log import ImuTrack

#: An interval whose IMU samples are further apart than this many sample periods is not covered.
MAX_IMU_GAP_SAMPLES = 3.0
#: Std of the first epoch's velocity prior, m/s (weak: the data fix it).
INITIAL_SPEED_STD = 1.0


def bias_key(index: int) -> int:
    """Key of epoch ``index``'s IMU bias."""
    return gtsam.symbol("b", index)


def preintegration_parameters(spec: ImuSpec) -> gtsam.PreintegrationCombinedParams:
    """GTSAM's parameters for the file: gravity along -z, continuous-time noise densities."""
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(spec.gravity)
    params.setGyroscopeCovariance(spec.gyroscope_noise_density**2 * np.eye(3))
    params.setAccelerometerCovariance(spec.accelerometer_noise_density**2 * np.eye(3))
    params.setIntegrationCovariance(1e-10 * np.eye(3))
    params.setBiasOmegaCovariance(spec.gyroscope_random_walk**2 * np.eye(3))
    params.setBiasAccCovariance(spec.accelerometer_random_walk**2 * np.eye(3))
    return params


@dataclass(frozen=True)
class ImuIntervals:
    """The IMU samples of every interval between consecutive epochs: per interval the sample
    indices and their hold durations (s), or ``None`` where the stream does not cover it."""

    samples: list[tuple[NDArray[np.int64], NDArray[np.float64]] | None]

    @property
    def uncovered(self) -> int:
        return sum(interval is None for interval in self.samples)


def imu_intervals(imu: ImuTrack, spec: ImuSpec, stamps_ns: NDArray[np.int64]) -> ImuIntervals:
    """Which IMU samples hold over each interval ``[t_i, t_i+1)`` of the epochs (receiver clock),
    and for how long (module docstring)."""
    times = imu.stamps_ns + round(spec.time_offset * 1e9)
    period_ns = 1e9 / spec.update_rate
    limit = MAX_IMU_GAP_SAMPLES * period_ns
    ends = np.append(times[1:], times[-1] + int(period_ns)) if times.size else times
    intervals = []
    for start, stop in pairwise(stamps_ns):
        first = int(np.searchsorted(times, start, side="right")) - 1
        last = int(np.searchsorted(times, stop, side="left"))
        if first < 0 or last > times.size or times.size == 0:
            intervals.append(None)
            continue
        index = np.arange(first, last)
        if index.size == 0 or np.any(ends[index] - times[index] > limit) or (
                ends[index[-1]] < stop):
            intervals.append(None)
            continue
        begin = np.maximum(times[index], start)
        end = np.minimum(ends[index], stop)
        intervals.append((index, (end - begin) * 1e-9))
    return ImuIntervals(intervals)


@dataclass(frozen=True)
class InertialTrack:
    """Outcome of :func:`smooth_inertial`: receiver poses ``world_T_rx`` and their covariances
    (6x6, tangent ``[omega, v]``), the IMU's world velocities (K, 3) and biases (K, 6:
    accelerometer then gyroscope, m/s^2 and rad/s), the intervals without IMU, and what the IMU
    validation skipped (:mod:`~qada_gtsam.imu.validation`)."""

    poses: list[gtsam.Pose3]
    pose_covariances: list[NDArray[np.float64]] | None
    velocities: NDArray[np.float64]
    biases: NDArray[np.float64]
    iterations: int
    converged: bool
    reason: str
    uncovered_intervals: int
    imu: ImuValidation | None = None


def _start_values(epochs, stamps_ns, receiver, intrinsics, rx_T_imu: gtsam.Pose3,
                  count: int) -> gtsam.Values:
    starts = batch_start(epochs, receiver, intrinsics)
    bodies = [pose.compose(rx_T_imu) for pose in starts]
    positions = np.array([np.asarray(body.translation()) for body in bodies])
    seconds = (np.asarray(stamps_ns) - stamps_ns[0]) * 1e-9
    velocities = np.gradient(positions, seconds, axis=0) if count > 1 else np.zeros((1, 3))
    values = gtsam.Values()
    for index, body in enumerate(bodies):
        values.insert(pose_key(index), body)
        values.insert(velocity_key(index), velocities[index])
        values.insert(bias_key(index), gtsam.imuBias.ConstantBias())
    return values


def smooth_inertial(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                    receiver: ReceiverSpec, imu: ImuTrack, spec: ImuSpec, *,
                    intrinsics: Intrinsics | None = None,
                    motion: ConstantVelocityPrior | None = None, max_iterations: int = 50,
                    pose_covariances: bool = True) -> InertialTrack:
    """Smooth a log with its IMU (module docstring).

    Parameters
    ----------
    epochs, stamps_ns
        The QADA epochs (normalized differences) and their receiver-clock stamps (ns).
    receiver : ReceiverSpec
    imu : ImuTrack
        The IMU samples (IMU clock, IMU frame), in the bag's order: validated first.
    spec : ImuSpec
        Noise densities, rate, ``T_rx_imu`` and ``time_offset``.
    intrinsics : Intrinsics, optional
        Fixed receiver parameters (default: the receiver file's).
    motion : ConstantVelocityPrior, optional
        For intervals the IMU does not cover.
    max_iterations : int
    pose_covariances : bool

    Returns
    -------
    InertialTrack
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size != len(epochs) or stamps.size < 2 or np.any(np.diff(stamps) <= 0):
        raise ValueError("need at least two epochs with strictly increasing timestamps")
    intrinsics = intrinsics or receiver.intrinsics
    k = intrinsics.model_vector()
    epochs = absolute_epochs(epochs, receiver, k)
    motion = motion or ConstantVelocityPrior()
    rx_T_imu = gtsam.Pose3(spec.rx_T_imu)
    imu_T_rx = rx_T_imu.inverse()
    params = preintegration_parameters(spec)
    validation = validate_imu(imu, spec.update_rate, MAX_IMU_GAP_SAMPLES)
    imu = validation.track
    intervals = imu_intervals(imu, spec, stamps)
    graph = gtsam.NonlinearFactorGraph()
    for index, epoch in enumerate(epochs):
        if len(epoch):
            model = NormDiffModel(epoch, receiver.aperture_radius, receiver.noise_correlation)
            graph.add(body_pose_factor(pose_key(index), model, k, imu_T_rx))
    graph.add(gtsam.PriorFactorVector(velocity_key(0), np.zeros(3),
                                      gtsam.noiseModel.Isotropic.Sigma(3, INITIAL_SPEED_STD)))
    bias_sigmas = np.concatenate([np.full(3, spec.accelerometer_bias_std),
                                  np.full(3, spec.gyroscope_bias_std)])
    graph.add(gtsam.PriorFactorConstantBias(bias_key(0), gtsam.imuBias.ConstantBias(),
                                            gtsam.noiseModel.Diagonal.Sigmas(bias_sigmas)))
    for index, interval in enumerate(intervals.samples):
        if interval is None:
            dt = (stamps[index + 1] - stamps[index]) * 1e-9
            graph.push_back(motion.factors(index + 1, dt))
            walk = np.sqrt(dt) * np.concatenate([np.full(3, spec.accelerometer_random_walk),
                                                 np.full(3, spec.gyroscope_random_walk)])
            graph.add(gtsam.BetweenFactorConstantBias(
                bias_key(index), bias_key(index + 1), gtsam.imuBias.ConstantBias(),
                gtsam.noiseModel.Diagonal.Sigmas(np.maximum(walk, 1e-9))))
            continue
        rows, durations = interval
        measurements = gtsam.PreintegratedCombinedMeasurements(params,
                                                                gtsam.imuBias.ConstantBias())
        for row, duration in zip(rows, durations, strict=True):
            if duration > 0:
                measurements.integrateMeasurement(imu.linear_acceleration[row],
                                                  imu.angular_velocity[row], float(duration))
        graph.add(gtsam.CombinedImuFactor(pose_key(index), velocity_key(index),
                                          pose_key(index + 1), velocity_key(index + 1),
                                          bias_key(index), bias_key(index + 1), measurements))
    values = _start_values(epochs, stamps, receiver, intrinsics, rx_T_imu, len(epochs))
    parameters = gtsam.LevenbergMarquardtParams()
    parameters.setMaxIterations(max_iterations)
    parameters.setRelativeErrorTol(1e-10)
    parameters.setAbsoluteErrorTol(1e-12)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, parameters)
    result = optimizer.optimize()
    iterations = int(optimizer.iterations())
    converged = iterations < max_iterations
    reason = ("converged" if converged else f"no convergence in {max_iterations} iterations")
    poses = [result.atPose3(pose_key(i)).compose(imu_T_rx) for i in range(len(epochs))]
    covariances = None
    if pose_covariances:
        marginals = gtsam.Marginals(graph, result)
        adjoint = rx_T_imu.AdjointMap()  # xi_rx = Ad_{rx_T_imu} xi_imu
        covariances = [adjoint @ marginals.marginalCovariance(pose_key(i)) @ adjoint.T
                       for i in range(len(epochs))]
    velocities = np.array([result.atVector(velocity_key(i)) for i in range(len(epochs))])
    biases = np.array([result.atConstantBias(bias_key(i)).vector() for i in range(len(epochs))])
    return InertialTrack(poses, covariances, velocities, biases, iterations, converged, reason,
                         intervals.uncovered, validation)
