"""Covariances of least-squares estimates: weighted (inverse information) and sandwich.

The unweighted estimator (the paper's eq. 26) has covariance
``(J^T J)^-1 J^T Sigma J (J^T J)^-1`` with ``Sigma`` of eq. 20; the ``sigma``-weighted one
``(J^T Sigma^-1 J)^-1``. When the noise level is unknown (relative SNR), both are scaled by the
a-posteriori variance factor ``r^T Sigma^-1 r / (m - n)`` of the residual ``r``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.factors.normdiff import NormDiffModel, Weighting
from qada_gtsam.model.observation import normdiff_whitener


def information_inverse(jacobian: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(J^T J)^-1`` for a whitened Jacobian (m, n); pseudo-inverse when singular."""
    return np.linalg.pinv(jacobian.T @ jacobian, hermitian=True)


def sandwich(jacobian: NDArray[np.float64], whiteners: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(J^T J)^-1 J^T Sigma J (J^T J)^-1`` for the unweighted Jacobian ``J`` (2N, n).

    ``whiteners`` (N, 2, 2) give ``Sigma_j^-1 = W_j^T W_j`` per LED.
    """
    count = whiteners.shape[0]
    bread = information_inverse(jacobian)
    blocks = jacobian.reshape(count, 2, -1)
    sigma_inv_root = np.linalg.inv(whiteners)  # W^-1, with Sigma = W^-1 W^-T
    scaled = np.einsum("nij,njk->nik", np.swapaxes(sigma_inv_root, 1, 2), blocks)
    meat = np.einsum("nij,nik->jk", scaled, scaled)
    return bread @ meat @ bread


def variance_factor(whitened_residual: NDArray[np.float64], parameters: int) -> float:
    """A-posteriori variance factor ``|r|^2 / (m - n)`` (1 when there is no redundancy)."""
    redundancy = whitened_residual.size - parameters
    if redundancy <= 0:
        return 1.0
    return float(whitened_residual @ whitened_residual / redundancy)


def estimator_covariance(jacobian: NDArray[np.float64], models: Sequence[NormDiffModel],
                         mus: Sequence[NDArray[np.float64]]
                         ) -> tuple[NDArray[np.float64], float, NDArray[np.float64]]:
    """Covariance of all parameters of a normalized-difference least-squares estimate.

    Parameters
    ----------
    jacobian : ndarray, shape (2 J, n)
        Whitened Jacobian of the graph at the estimate (its factors' weighting), rows in the
        order of ``models``.
    models : sequence of NormDiffModel
        The epochs' factor models (one weighting for all).
    mus : sequence of ndarray, shape (N_i, 2)
        Predicted ``mu`` of each epoch at the estimate.

    Returns
    -------
    covariance : ndarray, shape (n, n)
        ``(J^T J)^-1`` for ``sigma`` weighting, the sandwich for ``unweighted``, both scaled by
        the variance factor when the noise level is unknown.
    factor : float
        The variance factor applied (1 with a known noise level).
    residual : ndarray, shape (2 J,)
        The sigma-whitened residual at the estimate.
    """
    whiteners = [normdiff_whitener(m.epoch.t, m.epoch.snr, m.noise_correlation) for m in models]
    residual = np.concatenate([np.einsum("nij,nj->ni", w, mu - m.epoch.t).reshape(-1)
                               for w, mu, m in zip(whiteners, mus, models, strict=True)])
    noise_known = all(model.epoch.noise_known for model in models)
    factor = 1.0 if noise_known else variance_factor(residual, jacobian.shape[1])
    if models[0].weighting is Weighting.SIGMA:
        full = information_inverse(jacobian)
    else:
        full = sandwich(jacobian, np.concatenate(whiteners))
    return factor * full, factor, residual


def shared_parameter_covariance(pose_blocks: Sequence[NDArray[np.float64]],
                                shared_blocks: Sequence[NDArray[np.float64]],
                                models: Sequence[NormDiffModel],
                                mus: Sequence[NDArray[np.float64]]
                                ) -> tuple[NDArray[np.float64], float, NDArray[np.float64]]:
    """The shared parameters' block of :func:`estimator_covariance`, in time linear in the epochs.

    A calibration's Jacobian is block-arrow: epoch ``i`` depends on its own pose and on the shared
    intrinsics only. Eliminating each pose (the Schur complement) gives the shared block without
    forming the dense ``(2 J, 3 + 6 NT)`` matrix: with ``P_i`` the projection onto the columns
    of the pose block ``A_i`` and ``B_i`` the shared block, ``S = sum B_i^T (I - P_i) B_i`` and
    the weighted covariance is ``S^-1``; the sandwich is ``sum G_i Sigma_i G_i^T`` with
    ``G_i = S^-1 B_i^T (I - P_i)``.

    Parameters
    ----------
    pose_blocks, shared_blocks : sequences of ndarray, shapes (2 N_i, 6) and (2 N_i, p)
        Whitened Jacobian blocks of each epoch's factor (the factors' weighting).
    models, mus
        As for :func:`estimator_covariance`.

    Returns
    -------
    covariance : ndarray, shape (p, p)
    factor : float
    residual : ndarray, shape (2 J,)
    """
    whiteners = [normdiff_whitener(m.epoch.t, m.epoch.snr, m.noise_correlation) for m in models]
    residual = np.concatenate([np.einsum("nij,nj->ni", w, mu - m.epoch.t).reshape(-1)
                               for w, mu, m in zip(whiteners, mus, models, strict=True)])
    parameters = shared_blocks[0].shape[1] + sum(block.shape[1] for block in pose_blocks)
    noise_known = all(model.epoch.noise_known for model in models)
    factor = 1.0 if noise_known else variance_factor(residual, parameters)
    reduced = []  # (I - P_i) B_i
    for pose_block, shared_block in zip(pose_blocks, shared_blocks, strict=True):
        projection = pose_block @ information_inverse(pose_block) @ pose_block.T
        reduced.append(shared_block - projection @ shared_block)
    schur = sum(block.T @ block for block in reduced)  # B^T (I - P) B, P idempotent
    schur_inverse = np.linalg.pinv(schur, hermitian=True)
    if models[0].weighting is Weighting.SIGMA:
        return factor * schur_inverse, factor, residual
    meat = np.zeros_like(schur)
    for block, w in zip(reduced, whiteners, strict=True):
        # Sigma_i^(1/2) (I - P_i) B_i per LED, with Sigma_j = W_j^-1 W_j^-T
        rows = np.einsum("nji,njk->nik", np.linalg.inv(w), block.reshape(len(w), 2, -1))
        meat += np.einsum("nij,nik->jk", rows, rows)
    return factor * schur_inverse @ meat @ schur_inverse, factor, residual
