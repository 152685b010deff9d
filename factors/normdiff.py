"""The residual of GTSAM's factors on the normalized differences of one epoch (all usable LEDs in
one factor; the factors themselves are :mod:`~qada_gtsam.factors.normdiff_factors`): the
weighting, the robust loss and the stacked residual with its Jacobians.

The residual is ``W_j (mu_j(k, world_T_rx) - t_j)`` stacked over the LEDs ``j`` of the epoch, with
``W_j`` the weighting (identity for the paper's least squares, eq. 26; ``Sigma_j^-1/2`` of eq. 20
evaluated from the observation for ``sigma``) and an optional per-LED robust loss (Huber, Cauchy).
The loss of an LED is GTSAM's m-estimator ``rho(d)`` of its Mahalanobis distance
``d = |Sigma_j^-1/2 (mu_j - t_j)|`` (whatever the weighting, so one threshold serves both), put in
the factor as the square-rooted residual of Triggs et al., "Bundle Adjustment: a Modern
Synthesis", section 4.3: the LED's whitened 2-vector ``e`` is replaced by
``r = sqrt(2 rho(d)) e / d`` (:func:`robust_residuals`), so that the factor's error is
``sum rho(d_j)`` for the ``sigma`` weighting (``d = |e|``), and its Jacobian is the exact
derivative of ``r``, ``d``'s dependence on the state included: Gauss-Newton on it has the exact
gradient of that cost. (Until issue 24 the residual was ``sqrt(w(d)) e`` with ``w`` held within a
linearization: an error ``0.5 w(d) d^2`` whose linearization carried Huber's gradient, a cost
concave at the threshold on which Levenberg-Marquardt stopped on either side of it.) With an
unknown noise level the SNR is relative (``sigma_eta = 1`` RSS unit) and so is that distance:
state ``noise_std`` in the receiver file or set the threshold accordingly. The factors' own noise
model is unit: whitening happens inside.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_whitener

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
                       luminaires=None, robust: Robust = Robust.NONE,
                       robust_threshold: float | None = None,
                       distance_whiteners: NDArray[np.float64] | None = None,
                       model_jacobian: bool = True) -> tuple[NDArray[np.float64], ...]:
    """The factors' whitened residuals ``W_j (mu_j - t_j)`` of one epoch or a batch of them.

    Poses (..., 3, 3) and (..., 3); LEDs (..., N, 3); observations ``t`` (..., N, 2) and
    whiteners (..., N, 2, 2). An LED behind the receiver gets the constant residual
    :data:`_BEHIND_RESIDUAL` (0 with a robust loss) and zero Jacobians. With ``robust`` the
    residuals are the square-rooted ones of :func:`robust_residuals` (distances under
    ``distance_whiteners``, default ``whiteners``) with their exact Jacobians.

    Returns
    -------
    error : ndarray, shape (..., N, 2)
    d_pose, d_k : ndarray, shape (..., N, 2, 6) and (..., N, 2, P)
        With ``jacobians`` (right perturbations ``[omega, v]``; the model vector, ``None``
        without ``model_jacobian``: a smoother of fixed intrinsics).
    difference : ndarray, shape (..., N, 2)
        ``mu - t``.
    behind : ndarray of bool, shape (..., N)
    """
    prediction = predict_mu(world_R_rx, world_t_rx, led_positions, k, aperture_radius,
                            jacobians=jacobians, luminaires=luminaires)
    behind = prediction.p_rx[..., 2] <= 0.0
    difference = prediction.mu - t
    rooted = robust_residuals(difference, whiteners, robust, robust_threshold,
                              distance_whiteners=distance_whiteners, behind=behind)
    if not jacobians:
        return rooted.error, None, None, difference, behind
    d_pose = rooted.chain @ prediction.d_mu_d_pose
    d_k = rooted.chain @ prediction.d_mu_d_intrinsics if model_jacobian else None
    d_pose[behind] = 0.0  # also where the model's Jacobian is not finite (z = 0)
    if d_k is not None:
        d_k[behind] = 0.0
    return rooted.error, d_pose, d_k, difference, behind


def _threshold(robust: Robust, threshold: float | None) -> float:
    return float(threshold or ROBUST_THRESHOLDS[robust])


def robust_weights(distance: NDArray[np.float64], robust: Robust,
                   threshold: float | None = None) -> NDArray[np.float64]:
    """The m-estimator weights ``w(d)`` of Mahalanobis distances ``d`` (any shape; ``inf`` for an
    LED behind the receiver gives 0): GTSAM's ``mEstimator.Huber`` (``1`` up to the threshold
    ``k``, then ``k / d``) and ``Cauchy`` (``1 / (1 + (d / k)^2)``), elementwise (tested against
    GTSAM's ``weight``)."""
    distance = np.abs(np.asarray(distance, dtype=np.float64))
    if robust is Robust.NONE:
        return np.ones_like(distance)
    k = _threshold(robust, threshold)
    if robust is Robust.HUBER:
        with np.errstate(divide="ignore"):
            return np.where(distance <= k, 1.0, k / distance)
    return 1.0 / (1.0 + (distance / k) ** 2)


def robust_loss(distance: NDArray[np.float64], robust: Robust,
                threshold: float | None = None) -> NDArray[np.float64]:
    """The m-estimator's ``rho(d)`` of distances ``d`` (any shape, dimensionless): GTSAM's
    ``mEstimator.Huber.loss`` (``d^2 / 2`` up to the threshold ``k``, then ``k d - k^2 / 2``) and
    ``Cauchy.loss`` (``k^2 / 2 ln(1 + (d / k)^2)``); ``d^2 / 2`` without a loss."""
    distance = np.abs(np.asarray(distance, dtype=np.float64))
    if robust is Robust.NONE:
        return 0.5 * distance**2
    k = _threshold(robust, threshold)
    if robust is Robust.HUBER:
        return np.where(distance <= k, 0.5 * distance**2, k * distance - 0.5 * k * k)
    return 0.5 * k * k * np.log1p((distance / k) ** 2)


#: Below this ``u = (d / k)^2`` the Cauchy scale and slope come from their Taylor series (the
#: closed forms lose digits to cancellation near ``d = 0`` and are 0/0 at it).
_CAUCHY_SERIES_BELOW = 1e-3


def robust_root_scale(distance: NDArray[np.float64], robust: Robust,
                      threshold: float | None = None
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The square-rooted residual's scale ``s(d) = sqrt(2 rho(d)) / d`` and ``s'(d) / d``.

    ``r = s(d) e`` has ``|r|^2 / 2 = rho(d)`` when ``|e| = d``. Both are finite for every
    ``d >= 0`` (``s(0) = 1``); ``d = inf`` (an LED behind the receiver) gives 0 and 0.

    Huber: ``s = 1`` and ``s'/d = 0`` up to ``k``; beyond, ``s = sqrt(k (2 d - k)) / d`` and
    ``s'/d = -k (d - k) / (d^3 sqrt(k (2 d - k)))`` (continuous at ``k``: ``s`` is C1).
    Cauchy, with ``u = (d / k)^2`` and ``q(u) = ln(1 + u) / u``: ``s = sqrt(q)``,
    ``s'/d = q'(u) / (k^2 sqrt(q))``, ``q'(u) = (u / (1 + u) - ln(1 + u)) / u^2``, by their series
    below :data:`_CAUCHY_SERIES_BELOW`.

    Parameters
    ----------
    distance : ndarray
        Mahalanobis distances ``d`` (any shape, >= 0).
    robust : Robust
    threshold : float, optional
        ``k`` (default :data:`ROBUST_THRESHOLDS`).

    Returns
    -------
    scale, slope : ndarray
        ``s(d)`` and ``s'(d) / d`` (the shape of ``distance``).
    """
    distance = np.abs(np.asarray(distance, dtype=np.float64))
    if robust is Robust.NONE:
        return np.ones_like(distance), np.zeros_like(distance)
    k = _threshold(robust, threshold)
    finite = np.isfinite(distance)
    d = np.where(finite, distance, 1.0)
    if robust is Robust.HUBER:
        beyond = finite & (d > k)
        outer = np.where(beyond, d, 2.0 * k)  # a value beyond k where the closed form is unused
        root = np.sqrt(2.0 * k) * np.sqrt(outer - 0.5 * k)  # sqrt(2 rho), without overflow
        scale = np.where(beyond, root / outer, 1.0)
        slope = np.where(beyond, -(k / outer) * (1.0 - k / outer) / outer / root, 0.0)
    else:
        # beyond 1e150 k, u overflows: there s is below 1e-148 and s'/d below 1e-296
        u = np.minimum(d / k, 1e150) ** 2
        series = u < _CAUCHY_SERIES_BELOW
        small, big = np.where(series, u, 0.0), np.where(series, 1.0, u)
        log = np.log1p(big)
        q = np.where(series, 1.0 - small / 2.0 + small**2 / 3.0 - small**3 / 4.0
                     + small**4 / 5.0, log / big)
        q_prime = np.where(series, -0.5 + 2.0 * small / 3.0 - 0.75 * small**2 + 0.8 * small**3
                           - 5.0 * small**4 / 6.0, (1.0 / big) / (1.0 + big) - (log / big) / big)
        scale = np.sqrt(q)
        slope = q_prime / (k * k * scale)
    scale = np.where(finite, scale, 0.0)
    slope = np.where(finite, slope, 0.0)
    return scale, slope


class RobustResiduals(NamedTuple):
    """Per-LED residuals of a robust loss and the map from ``mu - t``'s Jacobian to theirs.

    Attributes
    ----------
    error : ndarray, shape (..., N, m)
        ``r_j``.
    chain : ndarray, shape (..., N, m, m)
        ``M_j`` with ``d r_j / d x = M_j d (mu_j - t_j) / d x`` for any variable ``x``.
    distance : ndarray, shape (..., N)
        ``d_j`` (``inf`` behind the receiver).
    """

    error: NDArray[np.float64]
    chain: NDArray[np.float64]
    distance: NDArray[np.float64]


def robust_residuals(difference: NDArray[np.float64], whiteners: NDArray[np.float64],
                     robust: Robust, threshold: float | None = None, *,
                     distance_whiteners: NDArray[np.float64] | None = None,
                     behind: NDArray[np.bool_] | None = None) -> RobustResiduals:
    """The square-rooted robust residuals of Triggs et al. (2000), section 4.3, per LED.

    With ``e = W (mu - t)`` (the weighting) and ``D = W_d (mu - t)`` (``distance_whiteners``;
    ``D = e`` without them), ``d = |D|``: ``r = s(d) e`` with ``s(d) = sqrt(2 rho(d)) / d``
    (:func:`robust_root_scale`), so ``|r|^2 / 2 = rho(d) |e|^2 / d^2``, which is ``rho(d)``
    when both whiteners agree (``sigma`` weighting). Its exact Jacobian, ``d``'s dependence on
    the state included, is ``M d(mu - t)/dx`` with
    ``M = s W + (s'(d) / d) e (W_d^T D)^T`` (since ``dd/dx = D^T W_d d(mu - t)/dx / d``).
    Without a loss ``r = e`` and ``M = W``. The whiteners are constants of the state.

    An LED ``behind`` the receiver keeps its handling: the residual
    :data:`_BEHIND_RESIDUAL` (times ``s(inf) = 0`` with a loss) and ``M = 0``.

    Parameters
    ----------
    difference : ndarray, shape (..., N, m)
        ``mu - t`` (or any residual before whitening; m = 2 here, 4 for the RSS factor).
    whiteners : ndarray, shape (..., N, m, m)
    robust : Robust
    threshold : float, optional
        ``k`` (default :data:`ROBUST_THRESHOLDS`).
    distance_whiteners : ndarray, shape (..., N, m, m), optional
    behind : ndarray of bool, shape (..., N), optional

    Returns
    -------
    RobustResiduals
    """
    whiteners = np.asarray(whiteners, dtype=np.float64)
    error = np.einsum("...ij,...j->...i", whiteners, difference)
    same = distance_whiteners is None or distance_whiteners is whiteners
    measure = error if same else np.einsum("...ij,...j->...i", distance_whiteners, difference)
    distance = np.linalg.norm(measure, axis=-1)
    if behind is not None:
        distance = np.where(behind, np.inf, distance)
    if robust is Robust.NONE:
        chain = whiteners
    else:
        scale, slope = robust_root_scale(distance, robust, threshold)
        gradient = np.einsum("...ji,...j->...i", whiteners if same else distance_whiteners,
                             measure)  # W_d^T D
        chain = (scale[..., None, None] * whiteners
                 + slope[..., None, None] * error[..., :, None] * gradient[..., None, :])
        error = scale[..., None] * error
    if behind is not None and np.any(behind):
        error[behind] = _BEHIND_RESIDUAL if robust is Robust.NONE else 0.0
        chain = np.array(np.broadcast_to(chain, error.shape + error.shape[-1:]))
        chain[behind] = 0.0
    return RobustResiduals(error, chain, distance)
