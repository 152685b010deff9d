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
