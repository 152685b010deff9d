"""One epoch's update of the error-state EKF: the state a streaming tracker
(:class:`~qada_gtsam.online.streaming.StreamingTracker`) keeps between epochs and its prediction
and update, once the start gate has given it a start (:mod:`~qada_gtsam.online.ekf` has the
filter's equations; :func:`~qada_gtsam.online.ekf.run_ekf` is a loop over the streaming
tracker).
"""

from __future__ import annotations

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
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_covariance
from qada_gtsam.online.engine import EngineUpdate, held_parameters
from qada_gtsam.per_epoch.start_gate import StartCandidate, StartGate

#: Standard deviations (rad, m) added to the start's attitude and position covariance when the
#: receiver's parameters are uncertain: the per-epoch start holds them exact (the EKF's former
#: initial covariance).
UNCERTAIN_START_STD = (0.05, 0.05)
#: False-alarm probability of the innovation gate in robust tracking.
GATE_ALPHA = 1e-3


@dataclass(frozen=True)
class EkfOptions:
    """The EKF's options (those of :func:`~qada_gtsam.online.ekf.run_ekf`, which documents
    them).

    Attributes
    ----------
    intrinsics : Intrinsics, optional
    motion : ConstantVelocityPrior, optional
        Its noise densities (default: :class:`ConstantVelocityPrior`'s).
    intrinsics_covariance : ndarray (3, 3) or (7, 7), optional
        Parameters uncertain and estimated along, m^2.
    gate_alpha : float, optional
        Innovation gating and restarts (robust tracking).
    consider : ParameterUncertainty, optional
        The Schmidt-Kalman filter on the receiver file's parameters.
    """

    intrinsics: Intrinsics | None = None
    motion: ConstantVelocityPrior | None = None
    intrinsics_covariance: NDArray[np.float64] | None = None
    gate_alpha: float | None = None
    consider: ParameterUncertainty | None = None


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


class EkfEngine:
    """The error-state EKF between epochs.

    Parameters
    ----------
    receiver : ReceiverSpec
    options : EkfOptions

    Raises
    ------
    ValueError
        With both ``intrinsics_covariance`` and ``consider``.
    """

    def __init__(self, receiver: ReceiverSpec, options: EkfOptions) -> None:
        self.motion = options.motion or ConstantVelocityPrior()
        consider, covariance = options.consider, options.intrinsics_covariance
        selection = held_parameters(receiver, options.intrinsics, covariance, consider)
        if consider is not None:
            covariance = consider.covariance
        self.receiver, self.consider = receiver, consider
        self.selection, self.intrinsics_covariance = selection, covariance
        self.k, self.estimated = selection.fixed, len(selection.estimated)
        self.dim = 9 + self.estimated
        self.ekf = ExtendedKalmanFilter(dim_x=self.dim, dim_z=2)
        self.pose: gtsam.Pose3 | None = None
        self.velocity = np.zeros(3)
        self.threshold = (None if options.gate_alpha is None
                          else float(chi2.ppf(1.0 - options.gate_alpha, 2)))
        self.monitor = DivergenceMonitor()
        self.restarts = 0
        self.guard = DarkRuleGuard.corrected(self.k, receiver.aperture_radius,
                                             receiver.noise_correlation)
        self.gate = StartGate(receiver, self.k, "none" if self.threshold is None else "huber",
                              self.motion)

    @property
    def tracking(self) -> bool:
        """Whether the filter holds a state (else the start gate is offered the next epoch)."""
        return self.pose is not None

    def _begin(self, start: StartCandidate) -> None:
        """The state at the start gate's pose, with that per-epoch estimate's covariance."""
        ekf, dim = self.ekf, self.dim
        self.pose = start.pose
        ekf.x = np.zeros((dim, 1))
        ekf.P = np.zeros((dim, dim))
        ekf.P[:6, :6] = start.covariance  # the per-epoch estimate's, which it passed
        if self.estimated and self.consider is None:  # estimated along: the start held them
            ekf.P[:6, :6] += np.diag(np.repeat(np.square(UNCERTAIN_START_STD), 3))
        ekf.P[6:9, 6:9] = self.motion.initial_speed_std**2 * np.eye(3)
        if self.estimated:
            ekf.P[9:, 9:] = self.intrinsics_covariance

    def _predict(self, dt: float) -> None:
        pose, ekf = self.pose, self.ekf
        ekf.F, ekf.Q = _process(pose.rotation().matrix(), dt, self.motion, self.dim)
        ekf.predict()
        self.pose = gtsam.Pose3(pose.rotation(), gtsam.Point3(*(np.asarray(pose.translation())
                                                                + self.velocity * dt)))

    def update(self, index: int, stamp_ns: int, dt_s: float | None, epoch: EpochObservation,
               start: StartCandidate | None) -> EngineUpdate:
        """Epoch ``index`` at ``stamp_ns`` (``dt_s`` after the epoch before it): started at
        ``start`` when the start gate has just accepted one, else predicted over ``dt_s``; then
        updated with the epoch's LEDs clear of the dark rule at the prediction."""
        del index  # the filter's state has no per-epoch keys
        if start is not None:
            self._begin(start)
        else:
            self._predict(dt_s)
        ekf, dim, k, receiver = self.ekf, self.dim, self.k, self.receiver
        pose = self.pose
        epoch = self.guard.clear(epoch, stamp_ns * 1e-9, pose)  # at the prediction
        excluded = 0
        if len(epoch) > 0:
            prediction = predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()),
                                    epoch.led_positions, k, receiver.aperture_radius,
                                    jacobians=True, luminaires=epoch.luminaires)
            jacobian = np.zeros((2 * len(epoch), dim))
            jacobian[:, :6] = prediction.d_mu_d_pose.reshape(-1, 6)
            if self.estimated:
                jacobian[:, 9:] = self.selection.columns(prediction.d_mu_d_intrinsics).reshape(
                    -1, self.estimated)
            in_front = prediction.p_rx[:, 2] > 0.0
            blocks = normdiff_covariance(np.where(in_front[:, None], prediction.mu, epoch.t),
                                         epoch.snr, receiver.noise_correlation)
            if self.threshold is not None:
                keep = _innovation_gate(epoch.t - prediction.mu, jacobian, ekf.P, blocks,
                                        self.threshold)
                excluded = int(np.count_nonzero(~keep))
                if self.monitor.update(int(keep.sum()), len(epoch)):
                    self.pose, self.velocity = None, np.zeros(3)
                    self.restarts += 1
                    self.monitor.lost = 0
                    return EngineUpdate(diverged=True, restarted=True, leds_excluded=excluded)
                epoch, blocks = epoch.subset(keep), blocks[keep]
                jacobian = jacobian.reshape(-1, 2, dim)[keep].reshape(-1, dim)
                prediction_mu = prediction.mu[keep]
            else:
                prediction_mu = prediction.mu
        if len(epoch) > 0:
            self._correct(epoch, jacobian, blocks, prediction_mu)
        return EngineUpdate(self.pose, self.velocity, timed=True, leds_excluded=excluded)

    def _correct(self, epoch: EpochObservation, jacobian: NDArray[np.float64],
                 blocks: NDArray[np.float64], prediction_mu: NDArray[np.float64]) -> None:
        """The Kalman update with the epoch's ``t`` (``jacobian`` (2N, dim), ``blocks`` the
        LEDs' 2x2 noise, ``prediction_mu`` (N, 2)), retracted into the nominal state."""
        ekf, dim = self.ekf, self.dim
        noise = np.zeros((2 * len(epoch), 2 * len(epoch)))
        for row, block in enumerate(blocks):
            noise[2 * row:2 * row + 2, 2 * row:2 * row + 2] = block
        if self.consider is None:
            ekf.update(epoch.t.reshape(-1, 1), lambda _x, H=jacobian: H,
                       lambda _x, mu=prediction_mu: mu.reshape(-1, 1), R=noise)
            delta = ekf.x.ravel()
        else:  # the Schmidt-Kalman filter: no gain for the considered parameters
            delta, ekf.P = schmidt_update(ekf.P, jacobian, noise,
                                          (epoch.t - prediction_mu).reshape(-1), 9)
        self.pose = self.pose.retract(delta[:6])
        self.velocity = self.velocity + delta[6:9]
        if self.estimated and self.consider is None:
            self.k = self.k.copy()
            self.k[list(self.selection.estimated)] += delta[9:]
        reset = np.eye(dim)
        reset[0:3, 0:3] -= 0.5 * _skew(delta[:3])
        ekf.P = reset @ ekf.P @ reset.T
        ekf.x = np.zeros((dim, 1))

    def covariance(self, index: int
                   ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """The filtered pose's covariance (6x6, ``[theta, rho]``) and, for the Schmidt filter,
        its sensitivity ``S = P_x,theta P_theta,theta^-1`` (6xE)."""
        del index
        sensitivity = (None if self.consider is None
                       else state_sensitivity(self.ekf.P, 9))
        return self.ekf.P[:6, :6].copy(), sensitivity

    def intrinsics(self) -> Intrinsics:
        """The intrinsics now (estimated along when they were uncertain)."""
        return Intrinsics.from_vector(self.k)


def _innovation_gate(innovation: NDArray[np.float64], jacobian: NDArray[np.float64],
                     covariance: NDArray[np.float64], blocks: NDArray[np.float64],
                     threshold: float) -> NDArray[np.bool_]:
    """LEDs whose normalized innovation squared is within ``threshold``, shape (N,)."""
    rows = jacobian.reshape(len(blocks), 2, -1)
    innovation_covariance = rows @ covariance @ rows.transpose(0, 2, 1) + blocks
    solved = np.linalg.solve(innovation_covariance, innovation[..., None])[..., 0]
    return np.einsum("ni,ni->n", innovation, solved) <= threshold
