"""Block-tridiagonal and block-arrow normal equations in LAPACK's banded storage: the linear
algebra of the banded smoothers (:mod:`~qada_gtsam.smoothing.batch_smoother`, the survey in
:mod:`~qada_gtsam.smoothing.map_survey`, the inertial smoother and calibration in
:mod:`~qada_gtsam.inertial.banded` and :mod:`~qada_gtsam.inertial.banded_extrinsic`).

A system holds per epoch a diagonal block and the block to the next epoch (any block size
``b``); the banded matrix is built in Fortran order for LAPACK (a banded Cholesky, linear in the
epochs); the marginals are the diagonal blocks of the inverse by the Rauch-Tung-Striebel
recursion; a block-arrow system adds shared variables as a border, eliminated by their Schur
complement, with the coupling dense or sparse.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse
from numpy.typing import NDArray

from qada_gtsam.graphs.solver import DIAGONAL_FLOOR, LoopOutcome, damped_loop

#: Epochs linearized per numpy batch (bounds the memory of the Jacobians and the measurement
#: model's temporaries: at 8192, about 600 MB above the system on an hour's inertial smoother).
CHUNK_EPOCHS = 2048


#: Levenberg-Marquardt's first damping on the banded paths (Marquardt's, relative to the
#: diagonal; the graphs' loop starts at 1e-4). The directions a log holds weakly against their
#: diagonal (an IMU's biases with the yaw; a blackout's poses) took several steps of tenfold
#: falling damping before a Gauss-Newton step: from 1e-8, a 60 s office log took 12 steps
#: instead of 17 at 5 W (poses within 3e-9 m) and 36 instead of 44 at 0.5 W (within 3e-6 m,
#: 7e-5 of their std); the inertial smoother 4-6 instead of 7-8 per solve. From 1e-10, steps
#: near the minimum were refused in a row.
INITIAL_DAMPING = 1e-8


@dataclass(frozen=True)
class BatchSystem:
    """The normal equations: diagonal blocks (K, b, b), blocks to the next epoch (K-1, b, b),
    gradient (K, b), and the cost."""

    diagonal: NDArray[np.float64]
    upper: NDArray[np.float64]
    gradient: NDArray[np.float64]
    cost: float


def band_by_epoch(band: NDArray[np.float64], block: int) -> NDArray[np.float64]:
    """A Fortran-ordered band (2b, bK) viewed as [band row, column in its block, epoch]."""
    view = band.reshape((band.shape[0], block, band.shape[1] // block), order="F")
    if not np.shares_memory(view, band):
        raise AssertionError("internal error: the band is not in Fortran order")
    return view


def banded_matrix(system: BatchSystem, damping: float) -> NDArray[np.float64]:
    """The damped normal matrix of a block-tridiagonal system (blocks of any size ``b``) in
    LAPACK's upper banded storage, shape (2b, bK), in Fortran order (LAPACK's: a C-ordered band
    is copied on its way in, 650 MB for an hour's inertial smoother)."""
    count, block = system.diagonal.shape[:2]
    bandwidth = 2 * block - 1
    band = np.zeros((bandwidth + 1, block * count), order="F")
    by_epoch = band_by_epoch(band, block)
    for offset in range(block):  # entry (a, a + offset) of a diagonal block
        by_epoch[bandwidth - offset, offset:] = np.diagonal(system.diagonal, offset, 1, 2).T
    for offset in range(1 - block, block):  # entry (a, a + offset) of a block to the next epoch
        columns = slice(max(offset, 0), block + min(offset, 0))
        by_epoch[bandwidth - block - offset, columns, 1:] = np.diagonal(system.upper, offset,
                                                                        1, 2).T
    diagonal = band[bandwidth].copy()
    band[bandwidth] = diagonal + damping * np.maximum(diagonal, DIAGONAL_FLOOR)
    return band


def marginal_blocks(system: BatchSystem, keep: int | None = None) -> NDArray[np.float64]:
    """Diagonal blocks of the inverse of the (undamped) normal matrix, shape (K, b, b), or their
    leading ``keep`` x ``keep`` parts.

    LAPACK's banded Cholesky ``A = U^T U`` gives ``U`` block upper bidiagonal (blocks ``U_kk``
    and ``U_k,k+1``); then backward ``Sigma_K = U_KK^-1 U_KK^-T`` and ``Sigma_k = U_kk^-1
    U_kk^-T + G_k Sigma_k+1 G_k^T`` with ``G_k = U_kk^-1 U_k,k+1`` (the Rauch-Tung-Striebel
    recursion). The blocks' inverses are taken for :data:`CHUNK_EPOCHS` epochs at a time; only
    the recursion is a loop over the epochs.
    """
    count, block = system.diagonal.shape[:2]
    keep = block if keep is None else keep
    bandwidth = 2 * block - 1
    factor = scipy.linalg.cholesky_banded(banded_matrix(system, 0.0), lower=False,
                                          overwrite_ab=True, check_finite=False)
    by_epoch = band_by_epoch(factor, block)
    marginals = np.empty((count, keep, keep))
    following = None
    for stop in range(count, 0, -CHUNK_EPOCHS):  # from the end, a chunk of epochs at a time
        rows = slice(max(stop - CHUNK_EPOCHS, 0), stop)
        diagonal = np.zeros((rows.stop - rows.start, block, block))
        for offset in range(block):  # entry (a, a + offset) of U_kk
            index = np.arange(block - offset)
            diagonal[:, index, index + offset] = by_epoch[bandwidth - offset, offset:, rows].T
        inverse = np.linalg.inv(diagonal)
        own = inverse @ np.swapaxes(inverse, 1, 2)
        gains = None
        if rows.stop - rows.start > 1 or rows.stop < count:
            upper = np.zeros((rows.stop - rows.start, block, block))
            coupled = slice(rows.start + 1, min(rows.stop + 1, count))
            width = coupled.stop - coupled.start
            for offset in range(1 - block, block):  # entry (a, a + offset) of U_k,k+1
                columns = np.arange(max(offset, 0), block + min(offset, 0))
                upper[:width, columns - offset, columns] = \
                    by_epoch[bandwidth - block - offset, columns[0]:columns[-1] + 1, coupled].T
            gains = inverse @ upper
        for local in range(rows.stop - rows.start - 1, -1, -1):
            index = rows.start + local
            if following is None:
                following = own[local]
            else:
                gain = gains[local]
                following = own[local] + gain @ following @ gain.T
            marginals[index] = following[:keep, :keep]
    return marginals


#: Columns of the coupling ``B`` solved at once by :func:`arrow_step`.
ARROW_COLUMNS = 16


def _column_chunks(columns: int):
    return [slice(start, min(start + ARROW_COLUMNS, columns))
            for start in range(0, columns, ARROW_COLUMNS)]


def _dense_columns(coupling, columns: slice) -> NDArray[np.float64]:
    """Columns of ``B`` (dense or sparse) as a dense array (bK, c)."""
    part = coupling[:, columns]
    return part.toarray() if scipy.sparse.issparse(part) else np.asarray(part)


def arrow_step(system, damping: float):
    """The damped step of a block-arrow system ``(A, B, C, g_C)``: ``A`` the epochs'
    block-tridiagonal :class:`BatchSystem`, ``B`` (bK, S) their coupling to S shared variables
    (dense, or a scipy sparse matrix), ``C`` (S, S) the shared block and ``g_C`` its gradient.
    The banded Cholesky of ``A`` solves for the gradient and for ``B`` (:data:`ARROW_COLUMNS`
    columns at a time), the shared variables' Schur complement ``C - B^T A^-1 B`` (dense) for
    their step, and the epochs' step follows by one more solve: linear in the epochs, with no
    array of bK x S. ``None`` if not positive definite; else the step ``(epochs (K, b), shared
    (S,))`` and the Schur complement (the shared variables' information)."""
    poses, coupling, shared, shared_gradient = system
    block = poses.diagonal.shape[1]
    try:
        factor = scipy.linalg.cholesky_banded(banded_matrix(poses, damping), lower=False,
                                              overwrite_ab=True, check_finite=False)
    except np.linalg.LinAlgError:
        return None

    def solve(right: NDArray[np.float64]) -> NDArray[np.float64]:
        return scipy.linalg.cho_solve_banded((factor, False), right, check_finite=False)

    y = solve(poses.gradient.reshape(-1))
    c = shared.copy()
    diagonal = np.diag(c).copy()
    c[np.diag_indices_from(c)] = diagonal + damping * np.maximum(diagonal, DIAGONAL_FLOOR)
    schur = c.copy()
    for columns in _column_chunks(c.shape[0]):
        schur[:, columns] -= coupling.T @ solve(_dense_columns(coupling, columns))
    schur = 0.5 * (schur + schur.T)
    try:
        shared_step = (scipy.linalg.solve(schur, -shared_gradient + coupling.T @ y,
                                          assume_a="pos") if c.size else np.zeros(0))
    except (np.linalg.LinAlgError, scipy.linalg.LinAlgWarning):
        return None
    pose_step = -y - (solve(coupling @ shared_step) if c.size else 0.0)
    return (np.asarray(pose_step).reshape(-1, block), shared_step), schur


def arrow_loop(start, cost: float, linearize, evaluate, **options) -> LoopOutcome:
    """Levenberg-Marquardt (:func:`~qada_gtsam.graphs.solver.damped_loop`, its ``options``) on
    a block-arrow problem: ``linearize(state)`` gives :func:`arrow_step`'s system, a state's
    ``retract`` takes ``(epochs' step, shared step)``."""

    def solve(system, damping: float):
        solved = arrow_step(system, damping)
        return None if solved is None else solved[0]

    return damped_loop(start, cost, linearize=linearize, solve=solve,
                       retract=lambda current, step: current.retract(step), evaluate=evaluate,
                       largest_step=lambda step: float(max(np.max(np.abs(step[0])),
                                                           np.max(np.abs(step[1]),
                                                                  initial=0.0))),
                       **options)


def arrow_shared_part(system, shared_covariance: NDArray[np.float64],
                      keep: int) -> NDArray[np.float64]:
    """The shared variables' part of the epochs' marginal covariances: the leading ``keep``
    x ``keep`` of each epoch's diagonal block of ``X P X^T`` (``X = A^-1 B``, ``P`` the shared
    covariance (S, S)), shape (K, keep, keep), from ``Y = A^-1 (B L)`` with ``L L^T = P``,
    :data:`ARROW_COLUMNS` columns at a time."""
    poses, coupling, _, _ = system
    count, block = poses.diagonal.shape[:2]
    added = np.zeros((count, keep, keep))
    if not shared_covariance.size:
        return added
    factor = scipy.linalg.cholesky_banded(banded_matrix(poses, 0.0), lower=False,
                                          overwrite_ab=True, check_finite=False)
    root = np.linalg.cholesky(shared_covariance)
    for columns in _column_chunks(root.shape[1]):
        solved = scipy.linalg.cho_solve_banded((factor, False), coupling @ root[:, columns],
                                               check_finite=False)
        rows = solved.reshape(count, block, -1)[:, :keep]
        added += rows @ np.swapaxes(rows, 1, 2)
    return added
