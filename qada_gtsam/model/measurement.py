"""The measurement function: ``mu(k, world_T_rx; LEDs)`` with analytic Jacobians (paper App. A).

Every estimator (GTSAM factors, EKF, bounds, baselines) calls :func:`predict_mu`; nothing else
re-derives the equations. The chain is ``mu(s(p(T), k))``: ``d mu / d s`` is diagonal
(``4 sqrt(1 - (s_j/l)^2) / (pi l)``, eq. A1) and ``d s / d (xi, k)`` is the pinhole Jacobian (eq. A2-A3
in GTSAM's right-perturbation convention, rotation first). A receiver as built (the 7-vector
``theta`` of :mod:`qada_gtsam.intrinsics`) or extended luminaires take the effective areas of
:mod:`~qada_gtsam.model.spot_model` instead; with the ideal values both give the same ``mu``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.model.aperture import mu_of_spot
from qada_gtsam.model.projection import points_in_receiver, project, projection_jacobians
from qada_gtsam.model.spot_model import Luminaires, differences_of_areas, predict_areas


@dataclass(frozen=True)
class MuPrediction:
    """Predicted normalized differences of the LEDs seen from one or more poses.

    Attributes
    ----------
    mu : ndarray, shape (..., N, 2)
        Noiseless normalized differences.
    spots : ndarray, shape (..., N, 2)
        Spot centres, m.
    p_rx : ndarray, shape (..., N, 3)
        LED positions in the receiver frame, m.
    d_mu_d_pose : ndarray, shape (..., N, 2, 6), optional
        ``d mu / d xi`` for ``T * Exp(xi)``, ``xi = [omega, v]`` (1/rad, 1/m).
    d_mu_d_intrinsics : ndarray, shape (..., N, 2, P), optional
        ``d mu / d`` the model vector (P = 3: ``[um, vm, h]``, 1/m; P = 7: ``theta``).
    """

    mu: NDArray[np.float64]
    spots: NDArray[np.float64]
    p_rx: NDArray[np.float64]
    d_mu_d_pose: NDArray[np.float64] | None = None
    d_mu_d_intrinsics: NDArray[np.float64] | None = None


def predict_mu(world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
               led_positions: NDArray[np.float64], k: NDArray[np.float64],
               aperture_radius: float, *, jacobians: bool = False,
               luminaires: Luminaires | None = None) -> MuPrediction:
    """Noiseless normalized differences and, when asked, their Jacobians.

    A numpy kernel without input checks (callers validate once, outside hot loops): every LED
    must be in front of the receiver (z > 0); spots outside ``|s_j| < l`` saturate with a zero
    derivative, so callers keep only usable LEDs.

    Parameters
    ----------
    world_R_rx : ndarray, shape (..., 3, 3)
        Receiver orientation(s).
    world_t_rx : ndarray, shape (..., 3)
        Aperture centre(s) in the world frame, m.
    led_positions : ndarray, shape (N, 3) or (..., N, 3)
        LED positions in the world frame, m.
    k : ndarray, shape (3,) or (..., 3), or (7,)
        Intrinsics ``[um, vm, h]``, m, or the as-built ``theta`` (gains and dead cross).
    aperture_radius : float
        ``l``, m.
    jacobians : bool
        Also compute ``d mu / d xi`` and ``d mu / d k``.
    luminaires : Luminaires, optional
        Emitting discs of the N LEDs (``None``: point sources).

    Returns
    -------
    MuPrediction
    """
    if luminaires is not None or np.shape(k)[-1] != 3:
        areas = predict_areas(world_R_rx, world_t_rx, led_positions, k, aperture_radius,
                              luminaires=luminaires, jacobians=jacobians)
        if not jacobians:
            return MuPrediction(differences_of_areas(areas.areas)[0], areas.spots, areas.p_rx)
        mu, (d_pose, d_k) = differences_of_areas(areas.areas, [areas.d_areas_d_pose,
                                                               areas.d_areas_d_params])
        return MuPrediction(mu, areas.spots, areas.p_rx, d_pose, d_k)
    p_rx = points_in_receiver(world_R_rx, world_t_rx, led_positions)
    spots = project(p_rx, k)
    mu, d_mu_d_spot = mu_of_spot(spots, aperture_radius, derivative=jacobians)
    if not jacobians:
        return MuPrediction(mu, spots, p_rx)
    d_spot_d_pose, d_spot_d_k = projection_jacobians(p_rx, k)
    return MuPrediction(mu, spots, p_rx,
                        d_mu_d_spot[..., :, None] * d_spot_d_pose,
                        d_mu_d_spot[..., :, None] * d_spot_d_k)


def d_mu_d_led_positions(d_mu_d_pose: NDArray[np.float64],
                         world_R_rx: NDArray[np.float64]) -> NDArray[np.float64]:
    """``d mu_j / d p_j`` for the LEDs' world positions, shape (..., N, 2, 3), 1/m.

    Moving an LED by ``delta`` moves it in the receiver frame as moving the receiver by
    ``-delta`` does (the luminaires' discs keep their world orientation), and the pose's
    translation perturbation ``v`` moves the receiver by ``R v``: so
    ``d mu / d p = -(d mu / d v) R^T``, from the pose Jacobian ``d_mu_d_pose`` (..., N, 2, 6) of
    :func:`predict_mu` at the pose with rotation ``world_R_rx`` (..., 3, 3).
    """
    rotation_t = np.swapaxes(np.asarray(world_R_rx), -1, -2)[..., None, :, :]
    return -(d_mu_d_pose[..., 3:6] @ rotation_t)
