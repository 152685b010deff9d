"""The receiver file's parameter covariance carried into tracked poses: the consider form.

A receiver file states the parameters ``theta`` (``[um, vm, h]`` or the as-built 7-vector) and
their covariance ``P`` (``intrinsics_covariance`` 3x3, ``parameter_covariance`` 7x7, e.g. a
calibration's). A tracker that uses them holds ``theta`` at the file's values and estimates the
poses; the poses then err by ``S (theta_file - theta_true)`` besides the noise, with
``S = d(pose estimate) / d(theta)`` (6 x E per pose, GTSAM's tangent ``[omega, v]``). The
consider (Schmidt) covariance of a pose is

    C + S P S^T,

``C`` its covariance with ``theta`` exact. ``theta`` is not estimated again: the file's
covariance may come from the very log being tracked (a moving-log calibration), and estimating
``theta`` from it a second time would count its data twice.

How each estimator gets ``S`` (the Gauss-Newton sensitivity of its solution, at the solution):

- per epoch: ``S = -(A^T A)^-1 A^T B`` with ``A``, ``B`` the epoch's whitened Jacobians for the
  pose and for ``theta`` (:func:`epoch_sensitivities`);
- the batch smoother: ``S = -H_xx^-1 H_x,theta`` from the same normal system, banded
  (:func:`~qada_gtsam.smoothing.batch_smoother.parameter_sensitivities`) or GTSAM's graph,
  eliminated with ``theta`` last and back-substituted (:func:`graph_sensitivities`);
- ISAM2 and the fixed-lag smoother: ``theta`` is a solver variable pinned at the file's values by
  a prior of covariance ``PIN_RELATIVE_STD^2 P``, and ``S`` is the regression of a pose on
  ``theta`` in their joint marginal, ``S = C_x,theta C_theta,theta^-1`` (:func:`split_joint`).
  In a Gaussian model that slope is ``-H_xx^-1 H_x,theta`` whatever the prior on ``theta``; the
  pin only keeps the estimate at the file's values (it moves ``theta`` by at most
  ``PIN_RELATIVE_STD^2`` of the data's pull);
- the EKF: the Schmidt-Kalman filter, ``theta`` in the error state with zero gain
  (:func:`schmidt_update`); its pose block is already ``C + S P S^T`` and its cross-covariance
  ``S P``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.intrinsics import PARAMETER_NAMES, Intrinsics, ParameterSelection
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_whitener

#: Standard deviation of the pin on ``theta`` in the online solvers, relative to the file's.
PIN_RELATIVE_STD = 1e-5


@dataclass(frozen=True)
class ParameterUncertainty:
    """The parameters a tracker holds at the receiver file's values, with their covariance.

    Attributes
    ----------
    selection : ParameterSelection
        The model vector (``[um, vm, h]``, or ``theta`` (7,) when the covariance is 7x7) and the
        indices of its uncertain entries (those with a positive variance).
    covariance : ndarray, shape (E, E)
        Covariance of those entries (m^2, and the gains' units).
    """

    selection: ParameterSelection
    covariance: NDArray[np.float64]

    @classmethod
    def of(cls, receiver: ReceiverSpec,
           intrinsics: Intrinsics | None = None) -> ParameterUncertainty | None:
        """The receiver file's parameter covariance (``parameter_covariance`` when it states
        one, else ``intrinsics_covariance``) around ``intrinsics`` (default: the file's);
        ``None`` when it states none or every variance is zero."""
        covariance = (receiver.parameter_covariance if receiver.parameter_covariance is not None
                      else receiver.intrinsics_covariance)
        if covariance is None:
            return None
        return cls.from_covariance(intrinsics or receiver.intrinsics, covariance)

    @classmethod
    def from_covariance(cls, intrinsics: Intrinsics,
                        covariance: NDArray[np.float64]) -> ParameterUncertainty | None:
        """From a 3x3 covariance of ``[um, vm, h]`` or a 7x7 one of ``theta``."""
        covariance = np.asarray(covariance, dtype=np.float64)
        full = ParameterSelection.for_covariance(intrinsics, covariance)
        uncertain = tuple(int(i) for i in np.flatnonzero(np.diag(covariance) > 0.0))
        if not uncertain:
            return None
        return cls(ParameterSelection(full.fixed, uncertain),
                   covariance[np.ix_(uncertain, uncertain)].copy())

    @property
    def size(self) -> int:
        """Number ``E`` of uncertain parameters."""
        return len(self.selection.estimated)

    @property
    def names(self) -> list[str]:
        """Their names (:data:`~qada_gtsam.intrinsics.PARAMETER_NAMES`)."""
        return [PARAMETER_NAMES[index] for index in self.selection.estimated]

    @property
    def std(self) -> NDArray[np.float64]:
        """Their standard deviations, shape (E,)."""
        return np.sqrt(np.diag(self.covariance))

    def pinned_covariance(self) -> NDArray[np.float64]:
        """The covariance of the pin that holds them in an online solver, (E, E)."""
        return PIN_RELATIVE_STD**2 * self.covariance


def consider_covariance(covariance: NDArray[np.float64] | None,
                        sensitivity: NDArray[np.float64] | None,
                        parameter_covariance: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """``C + S P S^T`` (``None`` where there is no ``C``; ``C`` unchanged without ``S``).

    Parameters
    ----------
    covariance : ndarray, shape (6, 6), optional
        ``C``, with the parameters exact.
    sensitivity : ndarray, shape (6, E), optional
        ``S``.
    parameter_covariance : ndarray, shape (E, E)
        ``P``.
    """
    if covariance is None:
        return None
    if sensitivity is None or not np.all(np.isfinite(sensitivity)):
        return covariance
    added = sensitivity @ parameter_covariance @ sensitivity.T
    return covariance + 0.5 * (added + added.T)


def conditional_covariances(covariances: Sequence[NDArray[np.float64] | None],
                            sensitivities: NDArray[np.float64] | None,
                            parameter_covariance: NDArray[np.float64] | None
                            ) -> list[NDArray[np.float64] | None]:
    """The poses' covariances with the parameters exact, ``C = consider - S P S^T`` (what the
    fit test's leverage needs); the covariances themselves without ``sensitivities``."""
    if sensitivities is None or parameter_covariance is None:
        return list(covariances)
    return [None if c is None else consider_covariance(c, s, -parameter_covariance)
            for c, s in zip(covariances, sensitivities, strict=True)]


def split_joint(joint: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A pose's covariance with the parameters exact and its sensitivity, from the joint
    marginal of the pose and the parameters.

    Parameters
    ----------
    joint : ndarray, shape (6 + E, 6 + E)
        Pose block first.

    Returns
    -------
    conditional : ndarray, shape (6, 6)
        ``C_xx - S C_theta,x``.
    sensitivity : ndarray, shape (6, E)
        ``S = C_x,theta C_theta,theta^-1``.
    """
    xx, xt, tt = joint[:6, :6], joint[:6, 6:], joint[6:, 6:]
    sensitivity = np.linalg.solve(tt, xt.T).T
    conditional = xx - sensitivity @ xt.T
    return 0.5 * (conditional + conditional.T), sensitivity


def epoch_sensitivities(epochs: Sequence[EpochObservation],
                        poses: Sequence[gtsam.Pose3 | None], uncertainty: ParameterUncertainty,
                        receiver: ReceiverSpec, weighting: str = "sigma",
                        robust: str = "none") -> NDArray[np.float64]:
    """``S = -(A^T A)^-1 A^T B`` of each per-epoch pose (module docstring), shape (K, 6, E);
    NaN where an epoch has no pose or fewer than 3 LEDs.

    ``A`` and ``B`` are the whitened Jacobians of the epoch's normalized differences for the
    pose and for the uncertain parameters, at the pose, with ``Sigma`` (eq. 20) at the ``mu``
    predicted there (``weighting="unweighted"``: identity) and, with a robust loss, each LED
    scaled by the square root of its m-estimator weight there, as the estimator's last
    iteration weighs it.
    """
    from qada_gtsam.factors.normdiff import Robust, robust_weights

    k = uncertainty.selection.fixed
    out = np.full((len(epochs), 6, uncertainty.size), np.nan)
    for index, (epoch, pose) in enumerate(zip(epochs, poses, strict=True)):
        if pose is None or len(epoch) < 3:
            continue
        rotation, position = pose.rotation().matrix(), np.asarray(pose.translation())
        prediction = predict_mu(rotation, position, epoch.led_positions, k,
                                receiver.aperture_radius, jacobians=True,
                                luminaires=epoch.luminaires)
        front = prediction.p_rx[:, 2] > 0.0
        whitener = normdiff_whitener(np.where(front[:, None], prediction.mu, epoch.t),
                                     epoch.snr, receiver.noise_correlation)
        if weighting == "unweighted":
            scaled = np.broadcast_to(np.eye(2), whitener.shape).copy()
        else:
            scaled = whitener.copy()
        if Robust(robust) is not Robust.NONE:
            distance = np.linalg.norm(np.einsum("nij,nj->ni", whitener, prediction.mu - epoch.t),
                                      axis=1)
            scaled *= np.sqrt(robust_weights(distance, Robust(robust)))[:, None, None]
        scaled[~front] = 0.0
        a = (scaled @ prediction.d_mu_d_pose).reshape(-1, 6)
        b = uncertainty.selection.columns(scaled @ prediction.d_mu_d_intrinsics).reshape(
            -1, uncertainty.size)
        try:
            out[index] = -np.linalg.solve(a.T @ a, a.T @ b)
        except np.linalg.LinAlgError:
            continue
    return out


def with_consider(covariances: Sequence[NDArray[np.float64] | None],
                  sensitivities: NDArray[np.float64],
                  parameter_covariance: NDArray[np.float64]) -> list[NDArray[np.float64] | None]:
    """:func:`consider_covariance` of every pose, (K,) of (6, 6) or None."""
    return [consider_covariance(c, s, parameter_covariance)
            for c, s in zip(covariances, sensitivities, strict=True)]


def graph_sensitivities(linear: gtsam.GaussianFactorGraph, theta_key: int,
                        pose_keys: Sequence[int], size: int) -> NDArray[np.float64]:
    """``S = -H_xx^-1 H_x,theta`` of the poses ``pose_keys`` from a linearized graph over every
    variable and ``theta`` (key ``theta_key``, ``size`` entries): every other variable is
    eliminated with ``theta`` left, and the Bayes net is back-substituted at ``theta`` moved by
    each unit vector, less at ``theta`` unmoved (the graph's own step). Linear in the log.

    Returns
    -------
    ndarray, shape (len(pose_keys), 6, size)
    """
    others = [int(key) for key in linear.keyVector() if int(key) != int(theta_key)]
    bayes_net, _ = linear.eliminatePartialSequential(others)

    def solve(shift: NDArray[np.float64]) -> gtsam.VectorValues:
        given = gtsam.VectorValues()
        given.insert(theta_key, shift)
        return bayes_net.optimize(given)

    base = solve(np.zeros(size))
    out = np.empty((len(pose_keys), 6, size))
    for column in range(size):
        moved = solve(np.eye(size)[column])
        for row, key in enumerate(pose_keys):
            out[row, :, column] = moved.at(key) - base.at(key)
    return out


def schmidt_update(covariance: NDArray[np.float64], jacobian: NDArray[np.float64],
                   noise: NDArray[np.float64], innovation: NDArray[np.float64],
                   considered_from: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One Schmidt-Kalman update: the error state's entries from ``considered_from`` on are
    considered parameters, kept at their values (zero gain) while their covariance and their
    cross-covariance with the rest shape the other entries' gain and covariance.

    ``K = P H^T (H P H^T + R)^-1`` with its considered rows zeroed; Joseph's form
    ``P' = (I - K H) P (I - K H)^T + K R K^T`` (the covariance of that suboptimal gain's error).
    For the estimated entries ``K``, ``P'_xx`` and ``P'_x,theta`` equal the augmented EKF's;
    ``P'_theta,theta = P_theta,theta``.

    Parameters
    ----------
    covariance : ndarray, shape (n, n)
    jacobian : ndarray, shape (m, n)
    noise : ndarray, shape (m, m)
    innovation : ndarray, shape (m,)
        ``z - h(x)``.
    considered_from : int

    Returns
    -------
    delta : ndarray, shape (n,)
        The error-state update (zero in the considered entries).
    covariance : ndarray, shape (n, n)
    """
    cross = covariance @ jacobian.T
    gain = np.linalg.solve(jacobian @ cross + noise, cross.T).T
    gain[considered_from:] = 0.0
    reduction = np.eye(covariance.shape[0]) - gain @ jacobian
    updated = reduction @ covariance @ reduction.T + gain @ noise @ gain.T
    return gain @ innovation, 0.5 * (updated + updated.T)


def state_sensitivity(covariance: NDArray[np.float64], considered_from: int,
                      rows: slice = slice(0, 6)) -> NDArray[np.float64]:
    """``S = P_x,theta P_theta,theta^-1`` of a Schmidt filter's ``rows`` (default the pose's),
    shape (rows, E): the estimate's error is ``S`` times the parameters' error plus a part
    uncorrelated with it."""
    considered = covariance[considered_from:, considered_from:]
    return np.linalg.solve(considered, covariance[rows, considered_from:].T).T
