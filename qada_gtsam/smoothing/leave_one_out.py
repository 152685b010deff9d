"""Each epoch's pose as the smoother would have it without that epoch's own measurement.

The smoother chooses every epoch's LEDs and evaluates its weights ``Sigma`` at a reference pose
(:mod:`~qada_gtsam.assessment.dark_rule`), which must not depend on that epoch's noise. The
previous solve does: it holds the epoch's own measurement. Its leave-one-out pose does not. A
measurement touches one pose only, so removing it from the solve changes that pose's marginal
information from ``P^-1`` to ``P^-1 - J^T J`` (``J`` its whitened Jacobian at the estimate,
``P`` the pose's marginal covariance) and, to first order, moves the pose by

    delta = -(P^-1 - J^T J)^-1 J^T r

with ``r`` the whitened residual ``W (t - mu)`` at the estimate (Gauss-Newton's deletion
formula; e.g. Cook and Weisberg, *Residuals and Influence in Regression*, 1982, section 3.4).

On 8 office logs of 20 s at 0.5 W (development seed 3001) the smoother's boresight bias was
-0.27 of its std (t = -6.6 across the logs) with the previous solve as the reference, -0.12
(t = -2.4) with the truth as the reference, and -0.095 (t = -2.1) in three solves each at the
leave-one-out poses of the one before (the smoother's :data:`~qada_gtsam.smoothing.trajectory.
REFERENCE_SOLVES`), at 6.57 against 6.53 cm RMSE.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.per_epoch.batched_pose import whitened_jacobians
from qada_gtsam.per_epoch.padding import pad_epochs

#: Epochs per chunk (each epoch's deletion is its own).
CHUNK_EPOCHS = 8192

#: Smallest eigenvalue of the information left without the epoch, relative to the largest of
#: the pose's whole information, at which the deletion is taken: below, the neighbours alone do
#: not hold the pose to more digits than the subtraction loses (a log's only epoch, or an epoch
#: of a nearly noise-free log, whose own information is 1e18 times the motion prior's), and the
#: estimate itself is the reference.
MIN_REMAINING_INFORMATION = 1e-6


def leave_one_out_poses(epochs: Sequence[EpochObservation],
                        weights_mu: Sequence[NDArray[np.float64] | None] | None,
                        poses: Sequence[gtsam.Pose3],
                        covariances: Sequence[NDArray[np.float64] | None],
                        receiver: ReceiverSpec, theta: NDArray[np.float64]
                        ) -> list[gtsam.Pose3]:
    """Every epoch's pose without its own measurement (module docstring).

    Parameters
    ----------
    epochs : sequence of EpochObservation
        The LEDs the solve used, with an absolute noise level.
    weights_mu : sequence of ndarray (N_i, 2) or None, optional
        Where the solve evaluated each epoch's ``Sigma`` (``None``: at the measured ``t``).
    poses : sequence of gtsam.Pose3
        The solve's ``world_T_rx``.
    covariances : sequence of ndarray (6, 6) or None
        The solve's pose marginals (tangent ``[omega, v]``, rad and m); ``None`` keeps the pose.
    receiver : ReceiverSpec
    theta : ndarray, shape (3,) or (7,)
        The receiver parameters the solve held.

    Returns
    -------
    list of gtsam.Pose3
    """
    moved: list[gtsam.Pose3] = []
    for start in range(0, len(poses), CHUNK_EPOCHS):  # independent epochs: bounded memory
        rows = slice(start, start + CHUNK_EPOCHS)
        moved += _leave_one_out_chunk(epochs[rows], None if weights_mu is None
                                      else weights_mu[rows], poses[rows], covariances[rows],
                                      receiver, theta)
    return moved


def _leave_one_out_chunk(epochs, weights_mu, poses, covariances, receiver: ReceiverSpec,
                         theta: NDArray[np.float64]) -> list[gtsam.Pose3]:
    """:func:`leave_one_out_poses` of a chunk of epochs."""
    count = len(poses)
    rotations = np.array([pose.rotation().matrix() for pose in poses]).reshape(count, 3, 3)
    translations = np.array([np.asarray(pose.translation()) for pose in poses]).reshape(count, 3)
    padded = pad_epochs(epochs, theta, receiver, Weighting.SIGMA, weights_mu,
                        image_points=False)
    jacobians = whitened_jacobians(padded, rotations, translations, theta,
                                   receiver.aperture_radius).reshape(count, -1, 6)
    mu = predict_mu(rotations, translations, padded.led_positions, theta,
                    receiver.aperture_radius, luminaires=padded.luminaires).mu
    residuals = np.einsum("bnij,bnj->bni", padded.whiteners, padded.t - mu)
    residuals = np.where(padded.mask[..., None], residuals, 0.0).reshape(count, -1)
    jacobians_t = np.swapaxes(jacobians, 1, 2)
    return held_out_poses(poses, covariances, jacobians_t @ jacobians,
                          (jacobians_t @ residuals[..., None])[..., 0])


def held_out_poses(poses: Sequence[gtsam.Pose3],
                   covariances: Sequence[NDArray[np.float64] | None] | NDArray[np.float64],
                   measurement_information: NDArray[np.float64],
                   measurement_gradient: NDArray[np.float64]) -> list[gtsam.Pose3]:
    """The deletion formula (module docstring) from each epoch's own measurement terms.

    Parameters
    ----------
    poses : sequence of gtsam.Pose3
        The solve's ``world_T_rx``, K of them.
    covariances : sequence of ndarray (6, 6) or None, or ndarray (K, 6, 6)
        Their marginals; ``None`` keeps the pose.
    measurement_information : ndarray, shape (K, 6, 6)
        ``J^T J`` of each epoch's own QADA factors at the pose (whitened, tangent
        ``[omega, v]``); zero for an epoch without them.
    measurement_gradient : ndarray, shape (K, 6)
        ``J^T r`` with ``r = W (t - mu)`` the whitened residuals there.

    Returns
    -------
    list of gtsam.Pose3
    """
    count = len(poses)
    if isinstance(covariances, np.ndarray):
        known = np.ones(count, dtype=bool)
        stacked = covariances.reshape(count, 6, 6)
    else:
        known = np.array([covariance is not None for covariance in covariances], dtype=bool)
        stacked = np.array([np.eye(6) if covariance is None else covariance
                            for covariance in covariances]).reshape(count, 6, 6)
    information = np.linalg.inv(stacked)
    information = 0.5 * (information + np.swapaxes(information, 1, 2))
    remaining = information - measurement_information
    remaining = 0.5 * (remaining + np.swapaxes(remaining, 1, 2))
    held = (known & np.any(measurement_information != 0.0, axis=(1, 2))
            & (np.linalg.eigvalsh(remaining)[:, 0]
               > MIN_REMAINING_INFORMATION * np.linalg.eigvalsh(information)[:, -1]))
    steps = np.zeros((count, 6))
    if held.any():
        steps[held] = -np.linalg.solve(remaining[held],
                                       measurement_gradient[held][..., None])[..., 0]
    return [pose.retract(step) if keep else pose
            for pose, step, keep in zip(poses, steps, held, strict=True)]
