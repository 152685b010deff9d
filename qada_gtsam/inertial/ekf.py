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

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.inertial.ekf_engine import InertialEkfEngine
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.online.ekf import EkfEstimate
from qada_gtsam.online.stream_results import StreamEstimate, gathered_sensitivities
from qada_gtsam.online.streaming import StreamingTracker
from qada_gtsam.online.update_clock import UpdateClock
from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.rss_log import ImuTrack


@dataclass(frozen=True)
class InertialEkfEstimate(EkfEstimate):
    """:class:`~qada_gtsam.online.ekf.EkfEstimate` with the IMU biases at each epoch
    (K, 6: accelerometer, gyroscope; NaN before the start), the mean time per IMU step (us) and
    the LED observations left out as too close to the importer's dark rule at the prediction
    (:mod:`~qada_gtsam.assessment.dark_rule`)."""

    biases: NDArray[np.float64] | None = None
    us_per_imu_step: float = float("nan")
    dark_rule_dropped: int = 0


def run_inertial_ekf(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                     receiver: ReceiverSpec, imu: ImuTrack, spec: ImuSpec, *,
                     intrinsics: Intrinsics | None = None,
                     consider: ParameterUncertainty | None = None) -> InertialEkfEstimate:
    """Filter a log with its IMU (module docstring); poses and covariances are the receiver's
    (``world_T_rx``, 6x6 in its tangent ``[omega, v]``). ``consider`` (the receiver file's
    parameters and covariance) makes it a Schmidt-Kalman filter: the parameters in the error
    state after the 15, with zero gain (:func:`~qada_gtsam.assessment.consider.schmidt_update`),
    so that the poses' covariances carry their uncertainty.

    A loop over the streaming tracker (:class:`~qada_gtsam.online.streaming.StreamingTracker`
    with :class:`~qada_gtsam.inertial.ekf_engine.InertialEkfEngine`), fed the log's epochs and
    IMU samples in time order (receiver clock; a sample before an epoch at the same time)."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size != len(epochs) or np.any(np.diff(stamps) <= 0):
        raise ValueError("need one strictly increasing timestamp per epoch")
    engine = InertialEkfEngine(receiver, spec, intrinsics=intrinsics, consider=consider)
    epochs = absolute_epochs(epochs, receiver, engine.k, causal=True)
    clock = UpdateClock(len(epochs))
    tracker = StreamingTracker(None, receiver, "ekf", clock=clock, engine=engine)
    results = fed_in_time_order(tracker, epochs, stamps, imu, engine.imu.offset_ns)
    biases = np.full((len(epochs), 6), np.nan)
    for result in results:
        if result.imu_biases is not None:
            biases[result.index] = result.imu_biases
    sensitivities = gathered_sensitivities(results, len(epochs),
                                           None if consider is None else consider.size)
    return InertialEkfEstimate(stamps, [result.world_T_rx for result in results],
                               [result.covariance for result in results], clock.wall_ms,
                               engine.intrinsics(), biases=biases,
                               us_per_imu_step=1e6 * engine.step_seconds / max(engine.steps, 1),
                               dark_rule_dropped=tracker.counts.dark_rule_dropped,
                               cpu_ms_per_epoch=clock.cpu_ms,
                               parameter_sensitivities=sensitivities,
                               start_waited=tracker.counts.start_waited)


def fed_in_time_order(tracker: StreamingTracker, epochs: Sequence[EpochObservation],
                      stamps_ns: NDArray[np.int64], imu: ImuTrack, offset_ns: int
                      ) -> list[StreamEstimate]:
    """A finished log through a streaming tracker with an IMU engine: its epochs and IMU
    samples pushed in the order a driver delivers them (:func:`time_ordered`, the IMU stamps
    moved to the receiver clock by ``offset_ns``), then ``finish``; every estimate, in order."""
    results = []
    for kind, row in time_ordered(stamps_ns, np.asarray(imu.stamps_ns, dtype=np.int64)
                                  + offset_ns):
        if kind == IMU_MESSAGE:
            results += tracker.push_imu(int(imu.stamps_ns[row]), imu.angular_velocity[row],
                                        imu.linear_acceleration[row])
        else:
            results += tracker.push_epoch(int(stamps_ns[row]), epochs[row])
    return results + tracker.finish()


#: The kinds of :func:`time_ordered`'s messages.
IMU_MESSAGE, RSS_MESSAGE = 0, 1


def time_ordered(rss_stamps_ns: NDArray[np.int64], imu_stamps_ns: NDArray[np.int64]
                 ) -> list[tuple[int, int]]:
    """The order in which a driver would deliver a log's messages: ``(kind, row)`` by stamp (one
    clock), an IMU sample before an RSS epoch at the same time, each stream in its own order
    (a stable sort: an out-of-order IMU sample stays where the log has it, to be counted)."""
    kinds = np.concatenate([np.full(imu_stamps_ns.size, IMU_MESSAGE),
                            np.full(rss_stamps_ns.size, RSS_MESSAGE)])
    rows = np.concatenate([np.arange(imu_stamps_ns.size), np.arange(rss_stamps_ns.size)])
    stamps = np.concatenate([np.maximum.accumulate(imu_stamps_ns) if imu_stamps_ns.size
                             else imu_stamps_ns, rss_stamps_ns])
    order = np.lexsort((kinds, stamps))
    return list(zip(kinds[order].tolist(), rows[order].tolist(), strict=True))
