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
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray
from scipy.stats import chi2

from qada_gtsam.assessment.consider import ParameterUncertainty, schmidt_update, state_sensitivity
from qada_gtsam.assessment.dark_rule import DarkRuleGuard
from qada_gtsam.assessment.outliers import DivergenceMonitor
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.intrinsics import Intrinsics, ParameterSelection
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_covariance
from qada_gtsam.online.update_clock import UpdateClock
from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.per_epoch.start_gate import StartGate

#: Standard deviations (rad, m) added to the start's attitude and position covariance when the
#: receiver's parameters are uncertain: the per-epoch start holds them exact (the EKF's former
#: initial covariance).
UNCERTAIN_START_STD = (0.05, 0.05)
#: False-alarm probability of the innovation gate in robust tracking.
GATE_ALPHA = 1e-3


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


def _skew(vector: NDArray[np.float64]) -> NDArray[np.float64]:
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _process(rotation: NDArray[np.float64], dt: float, motion: ConstantVelocityPrior,
             dim: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``F`` and ``Q`` of one prediction over ``dt`` seconds (``dim`` x ``dim``, 9 or 12)."""
    transition = np.eye(dim)
    transition[3:6, 6:9] = rotation.T * dt
    to_error_state = np.eye(9)
    to_error_state[3:6, 3:6] = rotation.T
    noise = np.zeros((dim, dim))
    noise[:9, :9] = to_error_state @ motion.covariance(dt) @ to_error_state.T
    return transition, noise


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
    motion = motion or ConstantVelocityPrior()
    if consider is not None and intrinsics_covariance is not None:
        raise ValueError("give either intrinsics_covariance (estimated along) or consider "
                         "(held at the file's values), not both")
    selection = ParameterSelection.for_covariance(intrinsics or receiver.intrinsics,
                                                  intrinsics_covariance)
    if consider is not None:
        selection, intrinsics_covariance = consider.selection, consider.covariance
    k, estimated = selection.fixed, len(selection.estimated)
    sensitivities = (None if consider is None
                     else np.full((len(epochs), 6, estimated), np.nan))
    epochs = absolute_epochs(epochs, receiver, k, causal=True)  # the motion model has units
    dim = 9 + estimated
    ekf = ExtendedKalmanFilter(dim_x=dim, dim_z=2)
    pose, velocity = None, np.zeros(3)
    poses: list[gtsam.Pose3 | None] = [None] * len(epochs)
    covariances: list[NDArray[np.float64] | None] = [None] * len(epochs)
    clock = UpdateClock(len(epochs))
    gate = None if gate_alpha is None else float(chi2.ppf(1.0 - gate_alpha, 2))
    monitor = DivergenceMonitor()
    gated, restarts = 0, 0
    guard = DarkRuleGuard.corrected(k, receiver.aperture_radius, receiver.noise_correlation)
    start_gate = StartGate(receiver, k, "none" if gate is None else "huber", motion)
    for index, epoch in enumerate(epochs):
        clock.start()
        if pose is None:
            start = start_gate.offer(epoch, int(stamps[index]))
            if start is None:
                guard.clear(epoch, stamps[index] * 1e-9, None)  # its RSS sums for later
                continue
            pose = start.pose
            ekf.x = np.zeros((dim, 1))
            ekf.P = np.zeros((dim, dim))
            ekf.P[:6, :6] = start.covariance  # the per-epoch estimate's, which it passed
            if estimated and consider is None:  # estimated along: the start held them exact
                ekf.P[:6, :6] += np.diag(np.repeat(np.square(UNCERTAIN_START_STD), 3))
            ekf.P[6:9, 6:9] = motion.initial_speed_std**2 * np.eye(3)
            if estimated:
                ekf.P[9:, 9:] = intrinsics_covariance
        else:
            dt = (stamps[index] - stamps[index - 1]) * 1e-9
            rotation = pose.rotation().matrix()
            ekf.F, ekf.Q = _process(rotation, dt, motion, dim)
            ekf.predict()
            pose = gtsam.Pose3(pose.rotation(), gtsam.Point3(*(np.asarray(pose.translation())
                                                               + velocity * dt)))
        epoch = guard.clear(epoch, stamps[index] * 1e-9, pose)  # at the prediction
        if len(epoch) > 0:
            prediction = predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()),
                                    epoch.led_positions, k, receiver.aperture_radius,
                                    jacobians=True, luminaires=epoch.luminaires)
            jacobian = np.zeros((2 * len(epoch), dim))
            jacobian[:, :6] = prediction.d_mu_d_pose.reshape(-1, 6)
            if estimated:
                jacobian[:, 9:] = selection.columns(prediction.d_mu_d_intrinsics).reshape(
                    -1, estimated)
            in_front = prediction.p_rx[:, 2] > 0.0
            blocks = normdiff_covariance(np.where(in_front[:, None], prediction.mu, epoch.t),
                                         epoch.snr, receiver.noise_correlation)
            if gate is not None:
                keep = _innovation_gate(epoch.t - prediction.mu, jacobian, ekf.P, blocks, gate)
                gated += int(np.count_nonzero(~keep))
                if monitor.update(int(keep.sum()), len(epoch)):
                    pose, velocity, restarts = None, np.zeros(3), restarts + 1
                    monitor.lost = 0
                    continue
                epoch, blocks = epoch.subset(keep), blocks[keep]
                jacobian = jacobian.reshape(-1, 2, dim)[keep].reshape(-1, dim)
                prediction_mu = prediction.mu[keep]
            else:
                prediction_mu = prediction.mu
        if len(epoch) > 0:
            noise = np.zeros((2 * len(epoch), 2 * len(epoch)))
            for row, block in enumerate(blocks):
                noise[2 * row:2 * row + 2, 2 * row:2 * row + 2] = block
            if consider is None:
                ekf.update(epoch.t.reshape(-1, 1), lambda _x, H=jacobian: H,
                           lambda _x, mu=prediction_mu: mu.reshape(-1, 1), R=noise)
                delta = ekf.x.ravel()
            else:  # the Schmidt-Kalman filter: no gain for the considered parameters
                delta, ekf.P = schmidt_update(ekf.P, jacobian, noise,
                                              (epoch.t - prediction_mu).reshape(-1), 9)
            pose = pose.retract(delta[:6])
            velocity = velocity + delta[6:9]
            if estimated and consider is None:
                k = k.copy()
                k[list(selection.estimated)] += delta[9:]
            reset = np.eye(dim)
            reset[0:3, 0:3] -= 0.5 * _skew(delta[:3])
            ekf.P = reset @ ekf.P @ reset.T
            ekf.x = np.zeros((dim, 1))
        poses[index] = pose
        covariances[index] = ekf.P[:6, :6].copy()
        clock.stop(index)
        if sensitivities is not None:
            sensitivities[index] = state_sensitivity(ekf.P, 9)
    return EkfEstimate(stamps, poses, covariances, clock.wall_ms, Intrinsics.from_vector(k), gated,
                       restarts, cpu_ms_per_epoch=clock.cpu_ms, dark_rule_dropped=guard.dropped,
                       start_waited=start_gate.waited, parameter_sensitivities=sensitivities)


def _innovation_gate(innovation: NDArray[np.float64], jacobian: NDArray[np.float64],
                     covariance: NDArray[np.float64], blocks: NDArray[np.float64],
                     threshold: float) -> NDArray[np.bool_]:
    """LEDs whose normalized innovation squared is within ``threshold``, shape (N,)."""
    rows = jacobian.reshape(len(blocks), 2, -1)
    innovation_covariance = rows @ covariance @ rows.transpose(0, 2, 1) + blocks
    solved = np.linalg.solve(innovation_covariance, innovation[..., None])[..., 0]
    return np.einsum("ni,ni->n", innovation, solved) <= threshold
