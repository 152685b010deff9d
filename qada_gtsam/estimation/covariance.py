"""Covariances of least-squares estimates: weighted (inverse information) and sandwich.

The unweighted estimator (the paper's eq. 26) has covariance
``(J^T J)^-1 J^T Sigma J (J^T J)^-1`` with ``Sigma`` of eq. 20; the ``sigma``-weighted one
``(J^T Sigma^-1 J)^-1``. When the noise level is unknown (relative SNR), both are scaled by the
a-posteriori variance factor ``r^T Sigma^-1 r / (m - n)`` of the residual ``r``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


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
