"""GTSAM ``CustomFactor``s on the normalized differences of one epoch (all usable LEDs in one
factor), on the residual of :mod:`~qada_gtsam.factors.normdiff`: a receiver pose, with the
receiver's parameters as a variable, with LED positions as variables (a survey), an IMU body pose
through the extrinsic, and the extrinsic and time offset themselves. The factors' own noise
model is unit: whitening happens inside.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.factors.normdiff import NormDiffModel, Robust, whitened_residuals
from qada_gtsam.intrinsics import ParameterSelection
from qada_gtsam.model.measurement import d_mu_d_led_positions
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.model.so3 import skew


class _Residual:
    """Callable building the stacked whitened residual and its Jacobians for ``CustomFactor``."""

    def __init__(self, model: NormDiffModel, intrinsics: NDArray[np.float64] | None,
                 selection: ParameterSelection | None = None) -> None:
        self.model = model
        self.fixed_intrinsics = intrinsics
        self.selection = selection
        self.whiteners = np.ascontiguousarray(model.whiteners())
        # the Mahalanobis distance of the robust loss is under eq. 20 at t, whatever the weighting
        self.distance_whiteners = (normdiff_whitener(model.epoch.t, model.epoch.snr,
                                                     model.noise_correlation)
                                   if model.robust is not Robust.NONE else None)

    def evaluate(self, pose: gtsam.Pose3, k: NDArray[np.float64], want_jacobians: bool,
                 led_positions: NDArray[np.float64] | None = None
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None,
                            NDArray[np.float64] | None]:
        """Whitened residual (2N,) and, when asked, Jacobians (2N, 6) and (2N, P) for the model
        vector ``k`` (P = 3 or 7); ``led_positions`` (N, 3) replace the epoch's."""
        epoch = self.model.epoch
        error, d_pose, d_k, _, _ = whitened_residuals(
            pose.rotation().matrix(), np.asarray(pose.translation()),
            epoch.led_positions if led_positions is None else led_positions,
            epoch.t, self.whiteners, k, self.model.aperture_radius, jacobians=want_jacobians,
            luminaires=epoch.luminaires, robust=self.model.robust,
            robust_threshold=self.model.robust_threshold,
            distance_whiteners=self.distance_whiteners)
        if not want_jacobians:
            return error.reshape(-1), None, None
        return error.reshape(-1), d_pose.reshape(-1, 6), d_k.reshape(-1, d_k.shape[-1])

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
