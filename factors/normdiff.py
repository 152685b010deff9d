"""GTSAM factors on the normalized differences of one epoch (all usable LEDs in one factor).

The residual is ``W_j (mu_j(k, world_T_rx) - t_j)`` stacked over the LEDs ``j`` of the epoch, with
``W_j`` the weighting (identity for the paper's least squares, eq. 26; ``Sigma_j^-1/2`` of eq. 20
evaluated from the observation for ``sigma``) and optional per-LED robust weights (Huber, Cauchy).
The robust weight of an LED is GTSAM's m-estimator weight of its Mahalanobis distance
``|Sigma_j^-1/2 (mu_j - t_j)|`` (whatever the weighting, so one threshold serves both), held fixed
within a linearization (iteratively reweighted least squares). With an unknown noise level the SNR
is relative (``sigma_eta = 1`` RSS unit) and so is that distance: state ``noise_std`` in the
receiver file or set the threshold accordingly. The factors' own noise model is unit: whitening
happens inside.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.intrinsics import ParameterSelection
from qada_gtsam.model.measurement import d_mu_d_led_positions, predict_mu
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.model.so3 import skew

#: Residual of an LED that is behind the receiver in the current estimate (mu saturates at +-1).
_BEHIND_RESIDUAL = 2.0


class Weighting(StrEnum):
    """How the LEDs of an epoch are weighted."""

    UNWEIGHTED = "unweighted"
    SIGMA = "sigma"


class Robust(StrEnum):
    """Per-LED robust loss on the whitened 2-vector residual."""

    NONE = "none"
    HUBER = "huber"
    CAUCHY = "cauchy"


#: Default thresholds on the 2-D Mahalanobis distance: the 95% radius of a chi-square with 2 degrees
#: of freedom, so that 95% of clean LEDs keep their full weight under Huber.
ROBUST_THRESHOLDS = {Robust.HUBER: 2.4477, Robust.CAUCHY: 2.4477}


@dataclass(frozen=True)
class NormDiffModel:
    """What a factor needs besides its keys: the epoch, the aperture and the weighting.

    ``Sigma`` (eq. 20) is evaluated at the measured ``t`` (the paper's weighting), or at
    ``weights_mu`` when given: a prediction that does not depend on this epoch's noise (an online
    tracker's, or a previous solve's). Weights from the measured ``t`` move with its noise: the
    residuals whose ``t`` came out smaller weigh more, and a solve that averages many epochs is
    pulled toward spots nearer the centre (on 30 s office logs at 1 W, a pose offset held
    constant over the log came out 4.7 mm low along the boresight, 5.4 of its std, against 1.4 mm
    with the weights at the true ``mu``). With the measured RSS sum for the SNR the whitened
    residual ``(D - mu S) / sigma_S`` is then exactly linear in the noise.
    """

    epoch: EpochObservation
    aperture_radius: float
    noise_correlation: float
    weighting: Weighting = Weighting.SIGMA
    robust: Robust = Robust.NONE
    robust_threshold: float | None = None
    weights_mu: NDArray[np.float64] | None = None

    def whiteners(self) -> NDArray[np.float64]:
        """``W_j`` of every LED, shape (N, 2, 2)."""
        if self.weighting is Weighting.UNWEIGHTED:
            return np.broadcast_to(np.eye(2), (len(self.epoch), 2, 2))
        at = self.epoch.t if self.weights_mu is None else self.weights_mu
        return normdiff_whitener(at, self.epoch.snr, self.noise_correlation)

    def robust_estimator(self) -> gtsam.noiseModel.mEstimator.Base | None:
        """GTSAM's m-estimator for the chosen loss, or ``None``."""
        if self.robust is Robust.NONE:
            return None
        threshold = self.robust_threshold or ROBUST_THRESHOLDS[self.robust]
        if self.robust is Robust.HUBER:
            return gtsam.noiseModel.mEstimator.Huber.Create(threshold)
        return gtsam.noiseModel.mEstimator.Cauchy.Create(threshold)


def whitened_residuals(world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
                       led_positions: NDArray[np.float64], t: NDArray[np.float64],
                       whiteners: NDArray[np.float64], k: NDArray[np.float64],
                       aperture_radius: float, *, jacobians: bool = False,
                       luminaires=None) -> tuple[NDArray[np.float64], ...]:
    """The factors' whitened residuals ``W_j (mu_j - t_j)`` of one epoch or a batch of them.

    Poses (..., 3, 3) and (..., 3); LEDs (..., N, 3); observations ``t`` (..., N, 2) and
    whiteners (..., N, 2, 2). An LED behind the receiver gets the constant residual
    :data:`_BEHIND_RESIDUAL` and zero Jacobians.

    Returns
    -------
    error : ndarray, shape (..., N, 2)
    d_pose, d_k : ndarray, shape (..., N, 2, 6) and (..., N, 2, P)
        With ``jacobians`` (right perturbations ``[omega, v]``; the model vector).
    difference : ndarray, shape (..., N, 2)
        ``mu - t`` (for robust weights).
    behind : ndarray of bool, shape (..., N)
    """
    prediction = predict_mu(world_R_rx, world_t_rx, led_positions, k, aperture_radius,
                            jacobians=jacobians, luminaires=luminaires)
    behind = prediction.p_rx[..., 2] <= 0.0
    difference = prediction.mu - t
    error = np.einsum("...ij,...j->...i", whiteners, difference)
    error[behind] = _BEHIND_RESIDUAL
    if not jacobians:
        return error, None, None, difference, behind
    d_pose = whiteners @ prediction.d_mu_d_pose
    d_k = whiteners @ prediction.d_mu_d_intrinsics
    d_pose[behind] = 0.0
    d_k[behind] = 0.0
    return error, d_pose, d_k, difference, behind


def robust_weights(distance: NDArray[np.float64], robust: Robust,
                   threshold: float | None = None) -> NDArray[np.float64]:
    """The m-estimator weights ``w(d)`` of Mahalanobis distances ``d`` (any shape; ``inf`` for an
    LED behind the receiver gives 0): GTSAM's ``mEstimator.Huber`` (``1`` up to the threshold
    ``k``, then ``k / d``) and ``Cauchy`` (``1 / (1 + (d / k)^2)``), elementwise (tested against
    GTSAM's ``weight``)."""
    distance = np.abs(np.asarray(distance, dtype=np.float64))
    if robust is Robust.NONE:
        return np.ones_like(distance)
    k = threshold or ROBUST_THRESHOLDS[robust]
    if robust is Robust.HUBER:
        with np.errstate(divide="ignore"):
            return np.where(distance <= k, 1.0, k / distance)
    return 1.0 / (1.0 + (distance / k) ** 2)


class _Residual:
    """Callable building the stacked whitened residual and its Jacobians for ``CustomFactor``."""

    def __init__(self, model: NormDiffModel, intrinsics: NDArray[np.float64] | None,
                 selection: ParameterSelection | None = None) -> None:
        self.model = model
        self.fixed_intrinsics = intrinsics
        self.selection = selection
        self.whiteners = np.ascontiguousarray(model.whiteners())
        self.estimator = model.robust_estimator()
        self.distance_whiteners = (normdiff_whitener(model.epoch.t, model.epoch.snr,
                                                     model.noise_correlation)
                                   if self.estimator is not None else None)

    def evaluate(self, pose: gtsam.Pose3, k: NDArray[np.float64], want_jacobians: bool,
                 led_positions: NDArray[np.float64] | None = None
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None,
                            NDArray[np.float64] | None]:
        """Whitened residual (2N,) and, when asked, Jacobians (2N, 6) and (2N, P) for the model
        vector ``k`` (P = 3 or 7); ``led_positions`` (N, 3) replace the epoch's."""
        epoch = self.model.epoch
        error, d_pose, d_k, difference, behind = whitened_residuals(
            pose.rotation().matrix(), np.asarray(pose.translation()),
            epoch.led_positions if led_positions is None else led_positions,
            epoch.t, self.whiteners, k, self.model.aperture_radius, jacobians=want_jacobians,
            luminaires=epoch.luminaires)
        scale = self._robust_scale(difference, behind)
        error *= scale[:, None]
        if not want_jacobians:
            return error.reshape(-1), None, None
        d_pose *= scale[:, None, None]
        d_k *= scale[:, None, None]
        return error.reshape(-1), d_pose.reshape(-1, 6), d_k.reshape(-1, d_k.shape[-1])

    def _robust_scale(self, difference: NDArray[np.float64],
                      behind: NDArray[np.bool_]) -> NDArray[np.float64]:
        """``sqrt(w(d_j))`` per LED for the Mahalanobis distance ``d_j``, shape (N,)."""
        if self.estimator is None:
            return np.ones(difference.shape[0])
        distance = np.linalg.norm(np.einsum("nij,nj->ni", self.distance_whiteners, difference),
                                  axis=1)
        distance[behind] = np.inf
        return np.sqrt(robust_weights(distance, self.model.robust, self.model.robust_threshold))

    def pose_only(self, factor: gtsam.CustomFactor, values: gtsam.Values,
                  jacobians: list[NDArray[np.float64]] | None) -> NDArray[np.float64]:
        pose = values.atPose3(factor.keys()[0])
        error, d_pose, _ = self.evaluate(pose, self.fixed_intrinsics, jacobians is not None)
        if jacobians is not None:
            jacobians[0] = d_pose
        return error

    def pose_and_intrinsics(self, factor: gtsam.CustomFactor, values: gtsam.Values,
                            jacobians: list[NDArray[np.float64]] | None) -> NDArray[np.float64]:
        keys = factor.keys()
        pose = values.atPose3(keys[0])
        k = values.atVector(keys[1])
        if self.selection is not None:
            k = self.selection.full(k)
        error, d_pose, d_k = self.evaluate(pose, k, jacobians is not None)
        if jacobians is not None:
            jacobians[0] = d_pose
            jacobians[1] = d_k if self.selection is None else self.selection.columns(d_k)
        return error


class _LedResidual(_Residual):
    """The residual with some of the epoch's LED positions as ``Point3`` variables (a survey)."""

    def __init__(self, model: NormDiffModel, intrinsics: NDArray[np.float64],
                 led_keys: list[int | None]) -> None:
        super().__init__(model, intrinsics)
        self.rows = [row for row, key in enumerate(led_keys) if key is not None]

    def pose_and_leds(self, factor: gtsam.CustomFactor, values: gtsam.Values,
                      jacobians: list[NDArray[np.float64]] | None) -> NDArray[np.float64]:
        keys = factor.keys()
        pose = values.atPose3(keys[0])
        positions = self.model.epoch.led_positions.copy()
        for row, key in zip(self.rows, keys[1:], strict=True):
            positions[row] = values.atPoint3(key)
        error, d_pose, _ = self.evaluate(pose, self.fixed_intrinsics, jacobians is not None,
                                         positions)
        if jacobians is not None:
            jacobians[0] = d_pose
            d_led = d_mu_d_led_positions(d_pose.reshape(-1, 2, 6), pose.rotation().matrix())
            for slot, row in enumerate(self.rows, start=1):
                block = np.zeros((d_pose.shape[0], 3))
                block[2 * row:2 * row + 2] = d_led[row]
                jacobians[slot] = block
        return error


def pose_led_factor(pose_key: int, led_keys: list[int | None], model: NormDiffModel,
                    intrinsics: NDArray[np.float64]) -> gtsam.CustomFactor:
    """Factor on one ``Pose3`` and the ``Point3`` world positions of the epoch's LEDs whose entry
    in ``led_keys`` (one per LED of the epoch) is a key; ``None`` keeps the epoch's position."""
    residual = _LedResidual(model, np.asarray(intrinsics, dtype=np.float64), led_keys)
    noise = gtsam.noiseModel.Unit.Create(2 * len(model.epoch))
    return gtsam.CustomFactor(noise, [pose_key, *(key for key in led_keys if key is not None)],
                              residual.pose_and_leds)


class _BodyResidual(_Residual):
    """The residual of the receiver pose ``world_T_body * body_T_rx`` (an IMU's body frame)."""

    def __init__(self, model: NormDiffModel, intrinsics: NDArray[np.float64],
                 body_T_rx: gtsam.Pose3) -> None:
        super().__init__(model, intrinsics)
        self.body_T_rx = body_T_rx
        # T Exp(xi) C = T C Exp(Ad_{C^-1} xi): the body Jacobian is the receiver's times this
        self.adjoint = body_T_rx.inverse().AdjointMap()

    def body_pose(self, factor: gtsam.CustomFactor, values: gtsam.Values,
                  jacobians: list[NDArray[np.float64]] | None) -> NDArray[np.float64]:
        world_T_rx = values.atPose3(factor.keys()[0]).compose(self.body_T_rx)
        error, d_pose, _ = self.evaluate(world_T_rx, self.fixed_intrinsics, jacobians is not None)
        if jacobians is not None:
            jacobians[0] = d_pose @ self.adjoint
        return error


class _ExtrinsicResidual(_Residual):
    """The residual of ``world_T_rx = X Exp(-delta xi) C``: an IMU body pose ``X`` (key 0), its
    world velocity (key 1), the extrinsic ``C = imu_T_rx`` (key 2) and the time offset's change
    ``delta`` (s, key 3; a 1-vector), with ``xi = [omega, R^T v]`` the body's twist (``omega``
    measured, rad/s)."""

    def __init__(self, model: NormDiffModel, intrinsics: NDArray[np.float64],
                 omega: NDArray[np.float64]) -> None:
        super().__init__(model, intrinsics)
        self.omega = np.asarray(omega, dtype=np.float64)

    def residual(self, factor: gtsam.CustomFactor, values: gtsam.Values,
                 jacobians: list[NDArray[np.float64]] | None) -> NDArray[np.float64]:
        keys = factor.keys()
        body, velocity = values.atPose3(keys[0]), values.atVector(keys[1])
        extrinsic, delta = values.atPose3(keys[2]), float(values.atVector(keys[3])[0])
        rotation = body.rotation().matrix()
        twist = np.concatenate([self.omega, rotation.T @ velocity])
        shift = gtsam.Pose3.Expmap(-delta * twist)
        world_T_rx = body.compose(shift).compose(extrinsic)
        error, d_rx, _ = self.evaluate(world_T_rx, self.fixed_intrinsics, jacobians is not None)
        if jacobians is not None:
            to_rx = extrinsic.inverse().AdjointMap()
            # through the twist: Exp(-delta (xi + d)) = Exp(-delta xi) Exp(-delta J_r d), and its
            # body velocity R^T v turns with the attitude, d(R^T v)/d theta = [R^T v]x
            through_twist = -delta * d_rx @ to_rx @ gtsam.Pose3.ExpmapDerivative(-delta * twist)
            turn = np.zeros((6, 6))
            turn[3:, :3] = skew(twist[None, 3:])[0]
            jacobians[0] = (d_rx @ shift.compose(extrinsic).inverse().AdjointMap()
                            + through_twist @ turn)
            lift = np.zeros((6, 3))
            lift[3:] = rotation.T
            jacobians[1] = through_twist @ lift
            jacobians[2] = d_rx
            jacobians[3] = -(d_rx @ to_rx @ twist)[:, None]
        return error


def extrinsic_factor(body_key: int, velocity_key: int, extrinsic_key: int, offset_key: int,
                     model: NormDiffModel, intrinsics: NDArray[np.float64],
                     omega: NDArray[np.float64]) -> gtsam.CustomFactor:
    """The QADA factor of an epoch for the IMU-receiver calibration
    (:class:`_ExtrinsicResidual`): body pose, velocity, ``imu_T_rx`` and the time offset."""
    residual = _ExtrinsicResidual(model, np.asarray(intrinsics, dtype=np.float64), omega)
    noise = gtsam.noiseModel.Unit.Create(2 * len(model.epoch))
    return gtsam.CustomFactor(noise, [body_key, velocity_key, extrinsic_key, offset_key],
                              residual.residual)


def body_pose_factor(body_key: int, model: NormDiffModel, intrinsics: NDArray[np.float64],
                     body_T_rx: gtsam.Pose3) -> gtsam.CustomFactor:
    """Factor on a body's ``Pose3`` (``world_T_body``, e.g. an IMU's) whose receiver sits at
    ``body_T_rx``; the QADA model on ``world_T_rx = world_T_body * body_T_rx``."""
    residual = _BodyResidual(model, np.asarray(intrinsics, dtype=np.float64), body_T_rx)
    noise = gtsam.noiseModel.Unit.Create(2 * len(model.epoch))
    return gtsam.CustomFactor(noise, [body_key], residual.body_pose)


def pose_factor(pose_key: int, model: NormDiffModel,
                intrinsics: NDArray[np.float64]) -> gtsam.CustomFactor:
    """Factor on one ``Pose3`` with the receiver's model vector fixed (``[um, vm, h]`` in m, or
    the as-built ``theta``)."""
    residual = _Residual(model, np.asarray(intrinsics, dtype=np.float64))
    noise = gtsam.noiseModel.Unit.Create(2 * len(model.epoch))
    return gtsam.CustomFactor(noise, [pose_key], residual.pose_only)


def pose_intrinsics_factor(pose_key: int, intrinsics_key: int, model: NormDiffModel,
                           selection: ParameterSelection | None = None) -> gtsam.CustomFactor:
    """Factor on one ``Pose3`` and the shared intrinsics variable.

    Without ``selection`` the variable is the whole model vector (``[um, vm, h]``, m); with it,
    the variable holds the estimated entries of ``selection`` and the others stay fixed.
    """
    residual = _Residual(model, None, selection)
    noise = gtsam.noiseModel.Unit.Create(2 * len(model.epoch))
    return gtsam.CustomFactor(noise, [pose_key, intrinsics_key], residual.pose_and_intrinsics)


class _BodyIntrinsicsResidual(_BodyResidual):
    """:class:`_BodyResidual` with the receiver's parameters a variable (key 1): the entries of
    ``selection`` estimated, the rest fixed."""

    def __init__(self, model: NormDiffModel, body_T_rx: gtsam.Pose3,
                 selection: ParameterSelection) -> None:
        super().__init__(model, selection.fixed, body_T_rx)
        self.selection = selection

    def body_pose_and_intrinsics(self, factor: gtsam.CustomFactor, values: gtsam.Values,
                                 jacobians: list[NDArray[np.float64]] | None
                                 ) -> NDArray[np.float64]:
        keys = factor.keys()
        world_T_rx = values.atPose3(keys[0]).compose(self.body_T_rx)
        k = self.selection.full(values.atVector(keys[1]))
        error, d_pose, d_k = self.evaluate(world_T_rx, k, jacobians is not None)
        if jacobians is not None:
            jacobians[0] = d_pose @ self.adjoint
            jacobians[1] = self.selection.columns(d_k)
        return error


def body_pose_intrinsics_factor(body_key: int, intrinsics_key: int, model: NormDiffModel,
                                body_T_rx: gtsam.Pose3,
                                selection: ParameterSelection) -> gtsam.CustomFactor:
    """:func:`body_pose_factor` with the receiver's parameters a variable: the estimated entries
    of ``selection`` (the others fixed at its values)."""
    residual = _BodyIntrinsicsResidual(model, body_T_rx, selection)
    noise = gtsam.noiseModel.Unit.Create(2 * len(model.epoch))
    return gtsam.CustomFactor(noise, [body_key, intrinsics_key],
                              residual.body_pose_and_intrinsics)
