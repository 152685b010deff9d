"""ISAM2 and the fixed-lag smoother on the inertial graph over a finished log: a loop over the
streaming tracker (:class:`~qada_gtsam.online.streaming.StreamingTracker` with
:class:`~qada_gtsam.inertial.graph_engine.InertialGraphEngine`), fed the log's epochs and IMU
samples in the order a driver delivers them."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.inertial.ekf import fed_in_time_order
from qada_gtsam.inertial.graph_engine import InertialGraphEngine
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.online.graph_tracker import OnlineEstimate
from qada_gtsam.online.stream_results import gathered_sensitivities
from qada_gtsam.online.streaming import StreamingTracker
from qada_gtsam.online.update_clock import UpdateClock
from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.rss_log import ImuTrack


@dataclass(frozen=True)
class InertialOnlineEstimate(OnlineEstimate):
    """:class:`~qada_gtsam.online.graph_tracker.OnlineEstimate` with the intervals between
    epochs that the IMU samples did not cover (the constant-velocity prior took them)."""

    uncovered_intervals: int = 0


def track_online_inertial(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                          receiver: ReceiverSpec, imu: ImuTrack, spec: ImuSpec, *,
                          mode: str = "isam2", lag_s: float = 1.0,
                          intrinsics: Intrinsics | None = None,
                          motion: ConstantVelocityPrior | None = None,
                          covariances: bool = False,
                          consider: ParameterUncertainty | None = None
                          ) -> InertialOnlineEstimate:
    """Track a log epoch by epoch with its IMU: ISAM2 (restarted from an exact anchor, as
    :func:`~qada_gtsam.online.graph_tracker.track_online`) or the fixed-lag smoother, on the graph
    of :func:`~qada_gtsam.inertial.graph.smooth_inertial`.

    Each epoch adds its QADA factor, the ``CombinedImuFactor`` from the previous epoch and its
    navigation state and bias, started from the previous estimate propagated by the IMU
    (``PreintegratedCombinedMeasurements.predict``); every factor is linearized once, there.
    Tracking starts at the first epoch with a closed-form pose from 4 or more LEDs, after a
    warm-up of :data:`~qada_gtsam.inertial.graph.WARMUP_S`: the batch solution of that window
    (relinearized to convergence, which the online update cannot do) starts the solver, and the
    window's epochs get their poses at its end (their covariances are not queried). From a single
    closed-form start the tracker kept the start's attitude error in its linearization: at 1 W
    its online error was 3.4 x the constant-velocity tracker's. An interval the IMU samples do
    not cover gets ``motion`` (default the constant-velocity prior) and a bias random walk.
    ``consider`` carries the receiver file's parameter covariance into the poses' as
    :func:`~qada_gtsam.online.graph_tracker.track_online` does (the parameters a variable pinned
    at the file's values).

    Returns
    -------
    InertialOnlineEstimate
        Receiver poses ``world_T_rx`` and covariances (6x6, tangent ``[omega, v]``).
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size != len(epochs) or np.any(np.diff(stamps) <= 0):
        raise ValueError("need one strictly increasing timestamp per epoch")
    engine = InertialGraphEngine(receiver, spec, mode, lag_s=lag_s, intrinsics=intrinsics,
                                 motion=motion, consider=consider)
    epochs = absolute_epochs(epochs, receiver, engine.k, causal=True)
    clock = UpdateClock(len(epochs))
    tracker = StreamingTracker(None, receiver, mode, clock=clock, engine=engine,
                               covariances=covariances)
    results = fed_in_time_order(tracker, epochs, stamps, imu, engine.imu.offset_ns)
    sensitivities = gathered_sensitivities(
        results, len(epochs), consider.size if consider is not None and covariances else None)
    counts = tracker.counts
    return InertialOnlineEstimate(mode, stamps, [result.world_T_rx for result in results],
                                  [result.covariance for result in results],
                                  tracker.final_poses(),
                                  clock.wall_ms, None, 0, engine.restarts,
                                  dark_rule_dropped=counts.dark_rule_dropped,
                                  cpu_ms_per_epoch=clock.cpu_ms,
                                  parameter_sensitivities=sensitivities,
                                  start_waited=counts.start_waited,
                                  uncovered_intervals=engine.uncovered)
