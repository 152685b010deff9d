"""Streaming error-state EKF on SE(3) plus velocity, on filterpy's ``ExtendedKalmanFilter``.

Nominal state: ``world_T_rx`` (a ``gtsam.Pose3``) and the world velocity ``v`` (m/s). Error state
(9): ``[theta, rho, dv]`` with ``T_true = T * Exp([theta, rho])`` (GTSAM's right perturbation, so
``rho`` is in the receiver frame) and ``v_true = v + dv``.

Motion model: the factor graph's constant-velocity prior
(:class:`~qada_gtsam.factors.motion.ConstantVelocityPrior`: white acceleration of density ``q_acc``
(m/s^2/sqrt(Hz)) and a rotation random walk of density ``q_rot`` (rad/sqrt(s))). Nominal
prediction ``r += v dt``; error dynamics ``rho' = rho + R^T dv dt``, i.e.
``F = [[I, 0, 0], [0, I, R^T dt], [0, 0, I]]``, and the prior's discrete noise with its position
rows expressed in the receiver frame (``Q = G Q_world G^T``, ``G = blockdiag(I, R^T, I)``).

Measurement: the epoch's stacked ``t`` with ``h = mu(k, T)`` and ``H = [d mu / d xi, 0]``: the same
:func:`~qada_gtsam.model.measurement.predict_mu` and Jacobians as the factors; ``R`` is eq. 20
evaluated at the predicted ``mu``, on the LEDs clear of the importer's dark rule at the
prediction (:mod:`~qada_gtsam.assessment.dark_rule`: weights or LEDs chosen by the measured
``t`` select its noise). After each update the error is retracted into the nominal state,
reset to zero, and the covariance transported by ``G = blockdiag(I - [theta/2]x, I, I)`` (the
first-order reset Jacobian of a right-perturbed rotation).

Uncertain intrinsics (``intrinsics_covariance``, e.g. a calibration's): the error state gains
``dk`` (3, m), constant (no process noise), started with that covariance, with
``H = [d mu / d xi, 0, d mu / d k]``; the intrinsics are then estimated along and their
uncertainty enters the pose covariance. Without it the intrinsics are taken as exact.

Innovation gating (``gate_alpha``, robust tracking): an LED whose normalized innovation squared
``r_j^T S_j^-1 r_j`` (``S_j = H_j P H_j^T + R_j``, 2 degrees of freedom) exceeds the chi-square
quantile ``1 - gate_alpha`` is left out of the update and counted. When every LED of
:data:`~qada_gtsam.assessment.outliers.DIVERGENCE_EPOCHS` consecutive epochs with 3 or more LEDs
is gated the filter has lost track: it is restarted from the next robust per-epoch pose, the
restart is counted, and the epoch's pose is ``None`` (a diverged filter never reports a pose as
good).

:func:`run_ekf` is a loop over the streaming tracker
(:class:`~qada_gtsam.online.streaming.StreamingTracker`), fed the log's epochs in order; the
filter between epochs is :class:`~qada_gtsam.online.ekf_engine.EkfEngine`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.online.ekf_engine import GATE_ALPHA, UNCERTAIN_START_STD, EkfOptions
from qada_gtsam.online.stream_results import gathered_sensitivities
from qada_gtsam.online.streaming import StreamingTracker
from qada_gtsam.online.update_clock import UpdateClock

__all__ = ["GATE_ALPHA", "UNCERTAIN_START_STD", "EkfEstimate", "run_ekf"]


@dataclass(frozen=True)
class EkfEstimate:
    """Per-epoch filtered poses, their 6x6 covariances (``[theta, rho]``), update times (wall,
    ms; ``cpu_ms_per_epoch`` their CPU time) and the intrinsics at the end (estimated along when
    they were uncertain); with considered parameters (the Schmidt filter) the sensitivities
    ``S = P_x,theta P_theta,theta^-1`` of each pose, (K, 6, E), NaN before the start."""

    stamps_ns: NDArray[np.int64]
    poses: list[gtsam.Pose3 | None]
    covariances: list[NDArray[np.float64] | None]
    ms_per_epoch: NDArray[np.float64]
    intrinsics: Intrinsics | None = None
    gated_leds: int = 0
    restarts: int = 0
    cpu_ms_per_epoch: NDArray[np.float64] | None = None
    dark_rule_dropped: int = 0
    start_waited: int = 0
    parameter_sensitivities: NDArray[np.float64] | None = None

    @property
    def coverage(self) -> float:
        """Fraction of epochs with a pose."""
        return float(np.mean([pose is not None for pose in self.poses]))


def run_ekf(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
            receiver: ReceiverSpec, *, intrinsics: Intrinsics | None = None,
            motion: ConstantVelocityPrior | None = None,
            intrinsics_covariance: NDArray[np.float64] | None = None,
            gate_alpha: float | None = None,
            consider: ParameterUncertainty | None = None) -> EkfEstimate:
    """Filter a log epoch by epoch; it starts where the start gate accepts a pose
    (:class:`~qada_gtsam.per_epoch.start_gate.StartGate`), with that per-epoch estimate's
    covariance.

    ``motion`` holds the noise densities (default: those of :class:`ConstantVelocityPrior`);
    ``intrinsics_covariance`` (3x3 over ``[um, vm, h]``, m^2, or 7x7 over the as-built ``theta``)
    makes the receiver's parameters uncertain and estimated along; ``gate_alpha`` turns on
    innovation gating and restarts (module docstring). ``consider`` (the receiver file's
    parameters and covariance) makes it the Schmidt-Kalman filter: the parameters in the error
    state under that covariance with zero gain, held at the file's values, so that the poses'
    covariances carry their uncertainty (:func:`~qada_gtsam.assessment.consider.schmidt_update`).
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size != len(epochs) or np.any(np.diff(stamps) <= 0):
        raise ValueError("need one strictly increasing timestamp per epoch")
    options = EkfOptions(intrinsics, motion, intrinsics_covariance, gate_alpha, consider)
    clock = UpdateClock(len(epochs))
    tracker = StreamingTracker(None, receiver, "ekf", options=options, clock=clock)
    results = []
    for stamp, epoch in zip(stamps.tolist(), epochs, strict=True):
        results += tracker.push_epoch(stamp, epoch)
    results += tracker.finish()
    sensitivities = gathered_sensitivities(results, len(epochs),
                                           None if consider is None else consider.size)
    counts = tracker.counts
    return EkfEstimate(stamps, [result.world_T_rx for result in results],
                       [result.covariance for result in results], clock.wall_ms,
                       tracker.intrinsics(), counts.leds_excluded, counts.restarts,
                       cpu_ms_per_epoch=clock.cpu_ms, dark_rule_dropped=counts.dark_rule_dropped,
                       start_waited=counts.start_waited, parameter_sensitivities=sensitivities)
