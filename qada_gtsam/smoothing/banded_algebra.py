"""Block-tridiagonal and block-arrow normal equations in LAPACK's banded storage: the linear
algebra of the banded smoothers (:mod:`~qada_gtsam.smoothing.batch_smoother`, the survey in
:mod:`~qada_gtsam.smoothing.map_survey`, the inertial smoother and calibration in
:mod:`~qada_gtsam.inertial.banded` and :mod:`~qada_gtsam.inertial.banded_extrinsic`).

A system (:class:`BatchSystem`) holds per epoch a diagonal block and the block to the next epoch
(any block size ``b``), written straight into the banded matrix in Fortran order for LAPACK (a
banded Cholesky in place, linear in the epochs); the marginals are the diagonal blocks of the
inverse by the Rauch-Tung-Striebel recursion; a block-arrow system adds shared variables as a
border, eliminated by their Schur complement, with the coupling dense or sparse.
"""

from __future__ import annotations

import ctypes
import itertools
from collections.abc import Callable
from functools import cache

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


class BatchSystem:
    """Block-tridiagonal normal equations (K epochs of ``b`` unknowns) held in LAPACK's upper
    banded storage from the start, shape (2b, bK) in Fortran order, with the gradient (K, b) and
    the cost.

    A linearization adds its blocks into the band (:meth:`add_diagonal_blocks`,
    :meth:`set_upper_blocks`), and a solve factors the band in place (:meth:`factor`): no second
    copy of an hour's system exists (two took 1.3 GB on an hour's inertial smoother). A damped
    factorization consumes the band, so that Levenberg-Marquardt linearizes again to retry with
    more damping (:func:`~qada_gtsam.graphs.solver.damped_loop`'s ``consumes_system``); the
    undamped factor is kept for every later use (marginals, sensitivities, the survey's
    Schur complement).
    """

    def __init__(self, count: int, block: int) -> None:
        release_freed_memory()  # before the largest array of a linearization
        self.count, self.block = count, block
        self.bandwidth = 2 * block - 1
        self.band: NDArray[np.float64] | None = np.zeros((2 * block, block * count), order="F")
        self.gradient = np.zeros((count, block))
        self.cost = 0.0
        self._factor: NDArray[np.float64] | None = None  # the undamped Cholesky factor
        #: The first epochs of independent blocks (no term joins an epoch before one to one
        #: after): logs joined in one survey. The factor is then block-diagonal as well, and
        #: the Schur complement onto the shared variables a sum over the blocks
        #: (:func:`schur_onto_shared`).
        self.segments = np.zeros(1, dtype=np.int64)

    @classmethod
    def of_blocks(cls, diagonal: NDArray[np.float64], upper: NDArray[np.float64],
                  gradient: NDArray[np.float64], cost: float) -> BatchSystem:
        """From diagonal blocks (K, b, b), blocks to the next epoch (K - 1, b, b), the gradient
        (K, b) and the cost."""
        count, block = diagonal.shape[:2]
        system = cls(count, block)
        system.add_diagonal_blocks(slice(0, count), diagonal)
        if count > 1:
            system.set_upper_blocks(slice(0, count - 1), upper)
        system.gradient[:] = gradient
        system.cost = float(cost)
        return system

    def _by_epoch(self) -> NDArray[np.float64]:
        if self.band is None:
            raise AssertionError("internal error: the banded system was already factored")
        return band_by_epoch(self.band, self.block)

    def add_diagonal_blocks(self, rows: slice, blocks: NDArray[np.float64],
                            at: int = 0) -> None:
        """Add symmetric ``blocks`` (B, w, w) to the epochs ``rows``' diagonal blocks, at their
        unknowns ``at:at + w``."""
        by_epoch, width = self._by_epoch(), blocks.shape[-1]
        for offset in range(width):  # entry (a, a + offset)
            by_epoch[self.bandwidth - offset, at + offset:at + width, rows] += np.diagonal(
                blocks, offset, 1, 2).T

    def set_upper_blocks(self, rows: slice, blocks: NDArray[np.float64]) -> None:
        """Set the blocks (B, b, b) from the epochs ``rows`` to the next ones."""
        by_epoch, block = self._by_epoch(), self.block
        following = slice(rows.start + 1, rows.stop + 1)
        for offset in range(1 - block, block):  # entry (a, a + offset) of the next epoch's
            columns = slice(max(offset, 0), block + min(offset, 0))
            by_epoch[self.bandwidth - block - offset, columns, following] = np.diagonal(
                blocks, offset, 1, 2).T

    def main_diagonal(self) -> NDArray[np.float64]:
        """The matrix's diagonal, (K, b), a view to add to."""
        self._by_epoch()
        view = self.band[self.bandwidth].reshape(self.count, self.block)
        if not np.shares_memory(view, self.band):
            raise AssertionError("internal error: the band's diagonal is not a view")
        return view

    def factor(self, damping: float = 0.0) -> NDArray[np.float64] | None:
        """The upper Cholesky factor of the matrix plus Marquardt's ``damping * diag`` (floored
        at :data:`~qada_gtsam.graphs.solver.DIAGONAL_FLOOR`), computed in the band's memory;
        ``None`` when it is not positive definite. With ``damping`` 0 the factor is kept for
        later calls; any other damping consumes the band."""
        if self._factor is not None and damping == 0.0:
            return self._factor
        if self.band is None:
            raise AssertionError("internal error: the banded system was already factored")
        band, self.band = self.band, None
        if damping:
            diagonal = band[self.bandwidth]
            band[self.bandwidth] = diagonal + damping * np.maximum(diagonal, DIAGONAL_FLOOR)
        try:
            factor = scipy.linalg.cholesky_banded(band, lower=False, overwrite_ab=True,
                                                  check_finite=False)
        except np.linalg.LinAlgError:
            return None
        if damping == 0.0:
            self._factor = factor
        return factor

    def solve(self, right: NDArray[np.float64], damping: float = 0.0
              ) -> NDArray[np.float64] | None:
        """``(A + damping diag A)^-1 right`` for ``right`` (bK,) or (bK, c) (:meth:`factor`)."""
        factor = self.factor(damping)
        if factor is None:
            return None
        return scipy.linalg.cho_solve_banded((factor, False), right, check_finite=False)

    def step(self, damping: float) -> NDArray[np.float64] | None:
        """The damped Gauss-Newton step (K, b), or ``None`` (not positive definite)."""
        solved = self.solve(-self.gradient.reshape(-1), damping)
        return None if solved is None else solved.reshape(self.count, self.block)


@cache
def _malloc_trim() -> Callable[[int], int] | None:
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None


def release_freed_memory() -> None:
    """Hand the pages the allocator holds free back to the system (glibc's ``malloc_trim``;
    nothing elsewhere). Between the linearizations of an hour-long log the small arrays of a
    chunk sit among freed large ones, and glibc keeps the freed pages: the constant-velocity
    smoother's peak on an hour was 1.14-1.23 GB without this, 1.05 GB with it, at no
    measurable cost in time."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def band_by_epoch(band: NDArray[np.float64], block: int) -> NDArray[np.float64]:
    """A Fortran-ordered band (2b, bK) viewed as [band row, column in its block, epoch]."""
    view = band.reshape((band.shape[0], block, band.shape[1] // block), order="F")
    if not np.shares_memory(view, band):
        raise AssertionError("internal error: the band is not in Fortran order")
    return view


def marginal_blocks(system: BatchSystem, keep: int | None = None) -> NDArray[np.float64]:
    """Diagonal blocks of the inverse of the (undamped) normal matrix, shape (K, b, b), or their
    leading ``keep`` x ``keep`` parts.

    LAPACK's banded Cholesky ``A = U^T U`` gives ``U`` block upper bidiagonal (blocks ``U_kk``
    and ``U_k,k+1``); then backward ``Sigma_K = U_KK^-1 U_KK^-T`` and ``Sigma_k = U_kk^-1
    U_kk^-T + G_k Sigma_k+1 G_k^T`` with ``G_k = U_kk^-1 U_k,k+1`` (the Rauch-Tung-Striebel
    recursion). The blocks' inverses are taken for :data:`CHUNK_EPOCHS` epochs at a time; only
    the recursion is a loop over the epochs.
    """
    count, block = system.count, system.block
    keep = block if keep is None else keep
    bandwidth = system.bandwidth
    factor = system.factor(0.0)
    if factor is None:
        raise np.linalg.LinAlgError("the normal matrix is not positive definite")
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


#: Columns of the coupling ``B`` solved at once by :func:`arrow_step` and
#: :func:`arrow_shared_part`: each chunk is a dense (bK, c) array in Fortran order, solved in
#: place, and a C-ordered copy for the sparse product, which streams ``B`` once per chunk. On
#: an hour's survey 16 columns took 0.4 GB more than 4, 4 0.07 GB more than 2; the survey took
#: 161 s at 4 and 185 s at 2 (the same map), when each chunk was three arrays. Three are an
#: LED's coordinates.
ARROW_COLUMNS = 3


def _column_chunks(columns: int):
    return [slice(start, min(start + ARROW_COLUMNS, columns))
            for start in range(0, columns, ARROW_COLUMNS)]


def _dense_columns(coupling, columns: slice) -> NDArray[np.float64]:
    """Columns of ``B`` (dense or sparse) as a dense array (bK, c) in Fortran order (what
    LAPACK solves in place)."""
    part = coupling[:, columns]
    return (part.toarray(order="F") if scipy.sparse.issparse(part)
            else np.array(part, dtype=np.float64, order="F"))


def _solved_in_place(factor: NDArray[np.float64], right: NDArray[np.float64]
                     ) -> NDArray[np.float64]:
    """``A^-1 right`` from the band's upper Cholesky ``factor``, in ``right``'s memory when it
    is a Fortran-ordered float array."""
    return scipy.linalg.cho_solve_banded((factor, False), right, overwrite_b=True,
                                         check_finite=False)


def schur_onto_shared(factor: NDArray[np.float64], coupling,
                      shared: NDArray[np.float64],
                      segments: NDArray[np.int64] | None = None, block: int = 1
                      ) -> NDArray[np.float64]:
    """``shared - B^T A^-1 B`` (S, S), symmetrized, from the band's upper Cholesky ``factor`` and
    the coupling ``B`` (bK, S; dense or sparse), :data:`ARROW_COLUMNS` columns of ``B`` at a
    time (no array of bK x S).

    With ``segments`` (the first epochs of independent blocks of ``block`` unknowns per epoch:
    :attr:`BatchSystem.segments`) ``A^-1`` is block-diagonal and the complement the sum of each
    block's, each solved on its own epochs for only the shared variables it couples to: for
    logs joined in one survey, each log's band for its own LEDs (what a distributed survey's
    part computes, :mod:`~qada_gtsam.smoothing.distributed_survey`), not every LED's columns
    over all the logs' epochs."""
    schur = np.array(shared, dtype=np.float64, copy=True)
    if segments is None or len(segments) < 2 or not scipy.sparse.issparse(coupling):
        for columns in _column_chunks(schur.shape[0]):
            schur[:, columns] -= coupling.T @ np.ascontiguousarray(
                _solved_in_place(factor, _dense_columns(coupling, columns)))
        return 0.5 * (schur + schur.T)
    coupling = coupling.tocsr()
    bounds = np.append(np.asarray(segments, dtype=np.int64) * block, coupling.shape[0])
    for start, stop in itertools.pairwise(bounds.tolist()):
        part = coupling[start:stop]
        touched = np.unique(part.indices)
        if not touched.size:
            continue
        part = part[:, touched].tocsc()
        band = factor[:, start:stop]
        for columns in _column_chunks(touched.size):
            schur[np.ix_(touched, touched[columns])] -= part.T @ np.ascontiguousarray(
                _solved_in_place(band, _dense_columns(part, columns)))
    return 0.5 * (schur + schur.T)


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
    block = poses.block
    factor = poses.factor(damping)
    if factor is None:
        return None

    def solve(right: NDArray[np.float64]) -> NDArray[np.float64]:
        return scipy.linalg.cho_solve_banded((factor, False), right, check_finite=False)

    y = solve(poses.gradient.reshape(-1))
    c = shared.copy()
    diagonal = np.diag(c).copy()
    c[np.diag_indices_from(c)] = diagonal + damping * np.maximum(diagonal, DIAGONAL_FLOOR)
    schur = schur_onto_shared(factor, coupling, c, poses.segments, block)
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

    return damped_loop(start, cost, linearize=linearize, solve=solve, consumes_system=True,
                       retract=lambda current, step: current.retract(step), evaluate=evaluate,
                       largest_step=lambda step: float(max(np.max(np.abs(step[0])),
                                                           np.max(np.abs(step[1]),
                                                                  initial=0.0))),
                       **options)


def _psd_root(covariance: NDArray[np.float64]) -> NDArray[np.float64]:
    """``L`` with ``L L^T = covariance`` (S, S): its Cholesky factor, or for a singular one (the
    data's part of a survey's posterior, zero along the gauge) from its eigen-decomposition."""
    try:
        return np.linalg.cholesky(covariance)
    except np.linalg.LinAlgError:
        values, vectors = np.linalg.eigh(0.5 * (covariance + covariance.T))
        return vectors * np.sqrt(np.clip(values, 0.0, None))


def arrow_shared_part(system, shared_covariance: NDArray[np.float64],
                      keep: int) -> NDArray[np.float64]:
    """The shared variables' part of the epochs' marginal covariances: the leading ``keep``
    x ``keep`` of each epoch's diagonal block of ``X P X^T`` (``X = A^-1 B``, ``P`` the shared
    covariance (S, S)), shape (K, keep, keep), from ``Y = A^-1 (B L)`` with ``L L^T = P``,
    :data:`ARROW_COLUMNS` columns at a time."""
    poses, coupling, _, _ = system
    count, block = poses.count, poses.block
    added = np.zeros((count, keep, keep))
    if not shared_covariance.size:
        return added
    factor = poses.factor(0.0)
    if factor is None:
        raise np.linalg.LinAlgError("the normal matrix is not positive definite")
    root = _psd_root(shared_covariance)
    # column by column into one Fortran-ordered chunk, and each solved column's outer products
    # added a chunk of epochs at a time: the survey's peak memory was this step's copies
    for columns in _column_chunks(root.shape[1]):
        right = np.empty((count * block, columns.stop - columns.start), order="F")
        for index, column in enumerate(range(columns.start, columns.stop)):
            right[:, index] = coupling @ root[:, column]
        solved = _solved_in_place(factor, right)
        for index in range(solved.shape[1]):
            rows = solved[:, index].reshape(count, block)[:, :keep]
            for start in range(0, count, CHUNK_EPOCHS):
                part = rows[start:start + CHUNK_EPOCHS]
                added[start:start + CHUNK_EPOCHS] += part[:, :, None] * part[:, None, :]
    return added
