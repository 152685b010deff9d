"""The per-epoch estimate's second-order bias (Box 1971), and its removal.

A least-squares estimate of a model nonlinear in its parameters is biased at order ``sigma^2``:
with the whitened residuals ``r(delta) = W (mu(T Exp(delta)) - t)``, their Jacobian ``J`` and the
Hessian ``H_i`` of each residual (6 x 6, tangent ``[omega, v]``), ``C = (J^T J)^-1``,

    E[delta_hat] = -1/2 C J^T d,    d_i = tr(H_i C)

(M. J. Box, "Bias in nonlinear estimation", J. R. Stat. Soc. B 33, 1971, eq. 2.4, for fixed
weights: ``Sigma`` evaluated at a reference, as the epoch gate does). An epoch of few LEDs at
low power is curved at the scale of its noise: on 20 s office logs at 1 W (4 logs, seed 3001;
the gate's epochs, mostly 4 LEDs) the estimate lay 6.9 mm too far along the boresight on
average, 0.14 of its std, of which this predicts 5.3 mm (REPRODUCTION.md, "Honest covariances").

The bias is evaluated at the estimate (plug-in); ``H_i`` by central differences of the factor's
analytic Jacobian blocks (:func:`~qada_gtsam.per_epoch.batched_pose.whitened_jacobians`) along
each tangent axis. Where the predicted bias is large against the covariance (:data:`MAX_BIAS_STDS`)
the expansion itself is not to be trusted: the caller withholds that epoch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.per_epoch.batched_pose import retract_poses, whitened_jacobians
from qada_gtsam.per_epoch.padding import pad_epochs

#: Central-difference step of the Jacobian blocks (rad, m): the Hessians' truncation error is
#: then 1e-10 of their scale, their rounding error 1e-8.
HESSIAN_STEP = 1e-5
#: Epochs per batch of the moments: their quadratic forms take 6 (2N)^2 floats an epoch (120 kB
#: with 25 LEDs), so an hour at 50 Hz in one batch would take 20 GB; 256 take 31 MB.
CHUNK_EPOCHS = 256
#: Largest predicted bias, in Mahalanobis units of the epoch's covariance, at which the
#: correction is applied: beyond one std the second-order expansion is not small, and the
#: Gaussian covariance around it is not a claim to make.
MAX_BIAS_STDS = 1.0


def second_order_bias(epochs: Sequence[EpochObservation],
                      weights_mu: Sequence[NDArray[np.float64] | None],
                      world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
                      receiver: ReceiverSpec, k: NDArray[np.float64]
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Box's bias of each epoch's estimate and its size against the estimate's covariance
    (:func:`second_order_moments` without the covariance)."""
    moments = second_order_moments(epochs, weights_mu, world_R_rx, world_t_rx, receiver, k)
    return moments.bias, moments.bias_stds


@dataclass(frozen=True)
class SecondOrderMoments:
    """Second-order moments of ``B`` per-epoch estimates (module docstring).

    Attributes
    ----------
    bias : ndarray, shape (B, 6)
        ``E[delta_hat]`` in the tangent ``[omega, v]`` at each estimate (rad, m): the estimate is
        ``truth * Exp(delta_hat)``, so ``estimate * Exp(-bias)`` removes it. Zero where ``J`` is
        rank-deficient.
    bias_stds : ndarray, shape (B,)
        ``sqrt(bias^T C^-1 bias)``; NaN where ``J`` is rank-deficient.
    covariance_increase : ndarray, shape (B, 6, 6)
        ``Cov(delta_2)``: what the second-order term adds to ``C`` (zero where rank-deficient).
    """

    bias: NDArray[np.float64]
    bias_stds: NDArray[np.float64]
    covariance_increase: NDArray[np.float64]


def second_order_moments(epochs: Sequence[EpochObservation],
                         weights_mu: Sequence[NDArray[np.float64] | None],
                         world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
                         receiver: ReceiverSpec, k: NDArray[np.float64]) -> SecondOrderMoments:
    """Bias and second-order covariance of each epoch's least-squares estimate.

    With whitened noise ``e ~ N(0, I)``, ``A = C J^T`` and ``Q = I - J A``, the normal equations
    expanded to second order give ``delta_hat = A e + delta_2`` with, per tangent axis ``k``,
    ``delta_2,k = sum_i (C H_i A e)_k (Q e)_i - 1/2 (A e)^T (sum_i A_ki H_i) (A e)``: a quadratic
    form ``e^T M_k e``. Its mean ``tr(M_k)`` is Box's bias, and since ``e`` is Gaussian its
    covariance is ``2 tr(S_k S_l)`` (``S_k`` the symmetric part of ``M_k``); it is uncorrelated
    with ``A e`` (third moments vanish), so ``C + Cov(delta_2)`` is the estimate's covariance to
    that order.

    Parameters
    ----------
    epochs : sequence of EpochObservation
        The LEDs each estimate used, ``B`` epochs.
    weights_mu : sequence of ndarray (N_i, 2) or None
        Where each epoch's ``Sigma`` was evaluated (the estimate's weights held fixed).
    world_R_rx : ndarray, shape (B, 3, 3)
    world_t_rx : ndarray, shape (B, 3), m
        The estimates.
    receiver : ReceiverSpec
    k : ndarray, shape (3,) or (7,)
        The receiver parameters the estimates used.

    Returns
    -------
    SecondOrderMoments
    """
    count = len(epochs)
    if not count:
        return SecondOrderMoments(np.zeros((0, 6)), np.zeros(0), np.zeros((0, 6, 6)))
    if count > CHUNK_EPOCHS:  # the quadratic forms are (B, 6, 2N, 2N): bounded memory
        parts = [second_order_moments(epochs[start:start + CHUNK_EPOCHS],
                                      weights_mu[start:start + CHUNK_EPOCHS],
                                      world_R_rx[start:start + CHUNK_EPOCHS],
                                      world_t_rx[start:start + CHUNK_EPOCHS], receiver, k)
                 for start in range(0, count, CHUNK_EPOCHS)]
        return SecondOrderMoments(*(np.concatenate([getattr(part, name) for part in parts])
                                    for name in ("bias", "bias_stds", "covariance_increase")))
    padded = pad_epochs(epochs, k, receiver, Weighting.SIGMA, weights_mu)
    jacobian = whitened_jacobians(padded, world_R_rx, world_t_rx, k, receiver.aperture_radius)
    hessian = np.zeros((*jacobian.shape, 6))
    for axis in range(6):
        step = np.zeros((count, 6))
        step[:, axis] = HESSIAN_STEP
        ahead = whitened_jacobians(padded, *retract_poses(world_R_rx, world_t_rx, step), k,
                                   receiver.aperture_radius)
        behind = whitened_jacobians(padded, *retract_poses(world_R_rx, world_t_rx, -step), k,
                                    receiver.aperture_radius)
        hessian[..., axis] = (ahead - behind) / (2.0 * HESSIAN_STEP)
    rows = jacobian.shape[1] * 2
    flat = jacobian.reshape(count, rows, 6)
    hessians = 0.5 * (hessian + np.swapaxes(hessian, -1, -2)).reshape(count, rows, 6, 6)
    information = np.swapaxes(flat, 1, 2) @ flat
    rank_ok = np.linalg.matrix_rank(information, hermitian=True) == 6
    covariance = np.linalg.pinv(information, hermitian=True)
    gain = covariance @ np.swapaxes(flat, 1, 2)  # A, (B, 6, n)
    annihilator = np.eye(rows) - flat @ gain  # Q, (B, n, n)
    curvature_gain = np.einsum("bkj,bijl,bln->bikn", covariance, hessians, gain)  # C H_i A
    forms = np.einsum("bikn,bim->bknm", curvature_gain, annihilator)
    weighted = np.einsum("bki,bijl->bkjl", gain, hessians)  # sum_i A_ki H_i, (B, 6, 6, 6)
    forms -= 0.5 * np.einsum("bjn,bkjm->bknm", gain,
                             np.einsum("bkjl,blm->bkjm", weighted, gain))
    symmetric = 0.5 * (forms + np.swapaxes(forms, -1, -2))
    bias = np.einsum("bknn->bk", symmetric)
    increase = 2.0 * np.einsum("bknm,blmn->bkl", symmetric, symmetric)
    bias_stds = np.sqrt(np.einsum("bi,bij,bj->b", bias, information, bias))
    return SecondOrderMoments(np.where(rank_ok[:, None], bias, 0.0),
                              np.where(rank_ok, bias_stds, np.nan),
                              np.where(rank_ok[:, None, None], increase, 0.0))


def bias_removed(world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
                 bias: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``estimate * Exp(-bias)`` for stacks (B, 3, 3), (B, 3) and biases (B, 6)."""
    return retract_poses(world_R_rx, world_t_rx, -bias)
