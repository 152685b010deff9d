"""The IMU's part of the inertial graphs: GTSAM's preintegrated ``CombinedImuFactor`` between
consecutive QADA epochs, over the IMU samples between them.

IMU samples are put on the receiver's clock by the file's ``time_offset`` (``t_rx = t_imu +
offset``) and interpolated linearly between samples, integrated in :data:`SUBSTEPS` steps per
sample period. An interval between two epochs that the IMU stream does not cover (a gap longer
than :data:`MAX_IMU_GAP_SAMPLES` sample periods, or after the stream stopped) gets the
constant-velocity prior and a bias random walk instead, and is counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.factors.motion import ConstantVelocityPrior, pose_key, velocity_key
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.rss_log import ImuTrack

#: An interval whose IMU samples are further apart than this many sample periods is not covered.
MAX_IMU_GAP_SAMPLES = 3.0
#: Integration steps per stretch between two IMU samples. GTSAM integrates each step to first
#: order (the specific force rotated by the attitude at the step's start): at 200 Hz, on the
#: office circle, a noise-free stream drifted 6-9 mm in 2 s, an error above the MEMS noise that
#: made the trackers overconfident; linear interpolation and 4 steps cut it fourfold.
SUBSTEPS = 4
#: The ``CombinedImuFactor``'s error: rotation, position and velocity each in the frame of the
#: later state (Forster et al.'s residual, GTSAM's before 4.3), not GTSAM 4.3's default, the
#: logarithm of the relative extended pose, which couples position and velocity errors to the
#: rotation's at second order. The two agree to first order; the component-wise error has the
#: closed-form Jacobians of :mod:`~qada_gtsam.inertial.preintegrated`, which the banded smoother
#: evaluates for every interval at once (tested against GTSAM's factor in this mode). Prediction
#: and covariance do not depend on it.
ERROR_MODE = gtsam.ImuFactorErrorMode.ComponentWise
#: Std of the first epoch's velocity prior, m/s (weak: the data fix it).
INITIAL_SPEED_STD = 1.0


def bias_key(index: int) -> int:
    """Key of epoch ``index``'s IMU bias."""
    return gtsam.symbol("b", index)


def preintegration_parameters(spec: ImuSpec) -> gtsam.PreintegrationCombinedParams:
    """GTSAM's parameters for the file: gravity along -z, continuous-time noise densities, and
    the factor's error component-wise (:data:`ERROR_MODE`)."""
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(spec.gravity)
    params.setImuFactorErrorMode(ERROR_MODE)
    params.setGyroscopeCovariance(spec.gyroscope_noise_density**2 * np.eye(3))
    params.setAccelerometerCovariance(spec.accelerometer_noise_density**2 * np.eye(3))
    params.setIntegrationCovariance(1e-10 * np.eye(3))
    params.setBiasOmegaCovariance(spec.gyroscope_random_walk**2 * np.eye(3))
    params.setBiasAccCovariance(spec.accelerometer_random_walk**2 * np.eye(3))
    return params


@dataclass(frozen=True)
class ImuIntervals:
    """The IMU samples of every interval between consecutive epochs: per interval the steps to
    integrate, as (specific forces (S, 3), angular rates (S, 3), durations (S,) s), or ``None``
    where the stream does not cover it."""

    samples: list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None]

    @property
    def uncovered(self) -> int:
        return sum(interval is None for interval in self.samples)

    def preintegrate(self, interval: int, params: gtsam.PreintegrationCombinedParams,
                     bias: gtsam.imuBias.ConstantBias) -> gtsam.PreintegratedCombinedMeasurements:
        """GTSAM's preintegration of one interval's steps (which must be covered)."""
        measurements = gtsam.PreintegratedCombinedMeasurements(params, bias)
        forces, rates, durations = self.samples[interval]
        for force, rate, duration in zip(forces, rates, durations, strict=True):
            measurements.integrateMeasurement(force, rate, float(duration))
        return measurements


def imu_intervals(imu: ImuTrack, spec: ImuSpec, stamps_ns: NDArray[np.int64],
                  substeps: int = SUBSTEPS) -> ImuIntervals:
    """The integration steps of each interval ``[t_i, t_i+1)`` of the epochs (receiver clock;
    module docstring): :func:`interval_steps` of each, computed for all intervals at once (the
    same elementwise arithmetic, so the same bits: the streaming engine plans its intervals one
    at a time with :func:`interval_steps`)."""
    times = imu.stamps_ns + round(spec.time_offset * 1e9)
    forces, rates = np.asarray(imu.linear_acceleration), np.asarray(imu.angular_velocity)
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    starts, stops = stamps[:-1], stamps[1:]
    first = np.searchsorted(times, starts, side="right") - 1
    last = np.searchsorted(times, stops, side="left")  # first sample at or after each stop
    covered = (first >= 0) & (last < times.size)
    gaps = np.concatenate([[0], np.cumsum(np.diff(times) > MAX_IMU_GAP_SAMPLES
                                          * (1e9 / spec.update_rate))])
    first, last = np.clip(first, 0, None), np.minimum(last, times.size - 1)
    covered &= gaps[last] == gaps[first]  # no stretch between them longer than the limit
    counts = np.where(covered, last - first, 0)
    interval = np.repeat(np.arange(starts.size), counts)
    rows = first[interval] + (np.arange(interval.size)
                              - np.repeat(np.cumsum(counts) - counts, counts))
    begin = np.maximum(times[rows], starts[interval])
    end = np.minimum(times[rows + 1], stops[interval])
    fractions = (np.arange(substeps) + 0.5) / substeps
    middles = begin[:, None] + (end - begin)[:, None] * fractions
    weight = ((middles - times[rows][:, None])
              / (times[rows + 1] - times[rows])[:, None]).reshape(-1, 1)
    steps = np.repeat(rows, substeps)
    all_forces = forces[steps] + weight * (forces[steps + 1] - forces[steps])
    all_rates = rates[steps] + weight * (rates[steps + 1] - rates[steps])
    all_durations = np.repeat((end - begin) * 1e-9 / substeps, substeps)
    bounds = np.concatenate([[0], np.cumsum(counts * substeps)])
    return ImuIntervals([(all_forces[a:b], all_rates[a:b], all_durations[a:b]) if ok else None
                         for a, b, ok in zip(bounds[:-1], bounds[1:], covered, strict=True)])


def interval_steps(times: NDArray[np.int64], forces: NDArray[np.float64],
                   rates: NDArray[np.float64], start_ns: int, stop_ns: int, spec: ImuSpec,
                   substeps: int = SUBSTEPS
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
    """The integration steps of one interval ``[start_ns, stop_ns)`` (receiver clock) from
    samples at ``times`` (S,) (receiver clock, ns; increasing) with specific forces and angular
    rates (S, 3): every stretch between two samples (or an epoch) in ``substeps`` equal steps,
    each at the measurement interpolated linearly to its middle; ``None`` where the samples do
    not cover the interval (none at or before its start, none at or after its end, or two more
    than :data:`MAX_IMU_GAP_SAMPLES` periods apart)."""
    limit = MAX_IMU_GAP_SAMPLES * (1e9 / spec.update_rate)
    first = int(np.searchsorted(times, start_ns, side="right")) - 1
    last = int(np.searchsorted(times, stop_ns, side="left"))  # first sample at or after stop
    if first < 0 or last >= times.size:
        return None
    rows = np.arange(first, last)
    if np.any(times[rows + 1] - times[rows] > limit):
        return None
    begin = np.maximum(times[rows], start_ns)
    end = np.minimum(times[rows + 1], stop_ns)
    fractions = (np.arange(substeps) + 0.5) / substeps
    middles = begin[:, None] + (end - begin)[:, None] * fractions  # (R, substeps) ns
    weight = ((middles - times[rows][:, None])
              / (times[rows + 1] - times[rows])[:, None]).reshape(-1, 1)
    rows = np.repeat(rows, substeps)
    return (forces[rows] + weight * (forces[rows + 1] - forces[rows]),
            rates[rows] + weight * (rates[rows + 1] - rates[rows]),
            np.repeat((end - begin) * 1e-9 / substeps, substeps))


def inertial_factors(intervals: ImuIntervals, spec: ImuSpec, stamps: NDArray[np.int64],
                     motion: ConstantVelocityPrior, offset: int = 0) -> gtsam.NonlinearFactorGraph:
    """The IMU's part of the graph: the first velocity's and bias's priors, and per interval the
    ``CombinedImuFactor``, or where the stream does not cover it the constant-velocity prior and
    a bias random walk; the epochs' keys start at index ``offset``."""
    params = preintegration_parameters(spec)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorVector(velocity_key(offset), np.zeros(3),
                                      gtsam.noiseModel.Isotropic.Sigma(3, INITIAL_SPEED_STD)))
    bias_sigmas = np.concatenate([np.full(3, spec.accelerometer_bias_std),
                                  np.full(3, spec.gyroscope_bias_std)])
    graph.add(gtsam.PriorFactorConstantBias(bias_key(offset), gtsam.imuBias.ConstantBias(),
                                            gtsam.noiseModel.Diagonal.Sigmas(bias_sigmas)))
    for local, interval in enumerate(intervals.samples):
        index = offset + local
        if interval is None:
            dt = (stamps[local + 1] - stamps[local]) * 1e-9
            graph.push_back(motion.factors(index + 1, dt))
            graph.add(bias_walk(spec, index, dt))
            continue
        measurements = intervals.preintegrate(local, params, gtsam.imuBias.ConstantBias())
        graph.add(gtsam.CombinedImuFactor(pose_key(index), velocity_key(index),
                                          pose_key(index + 1), velocity_key(index + 1),
                                          bias_key(index), bias_key(index + 1), measurements))
    return graph


def bias_walk(spec: ImuSpec, index: int, dt: float) -> gtsam.BetweenFactorConstantBias:
    """The bias random walk from epoch ``index`` to the next over ``dt`` s (where no IMU factor
    joins them)."""
    walk = np.sqrt(dt) * np.concatenate([np.full(3, spec.accelerometer_random_walk),
                                         np.full(3, spec.gyroscope_random_walk)])
    return gtsam.BetweenFactorConstantBias(bias_key(index), bias_key(index + 1),
                                           gtsam.imuBias.ConstantBias(),
                                           gtsam.noiseModel.Diagonal.Sigmas(np.maximum(walk, 1e-9)))
