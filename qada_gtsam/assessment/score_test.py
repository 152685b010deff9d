"""The second part of the fit test (:mod:`~qada_gtsam.assessment.fit_test`): the score
(Lagrange-multiplier) test of the receiver parameters a model held at their file's values, every
epoch's pose eliminated, and the tail probabilities both parts share (a chi-square at a stated
noise level, an F distribution at a dark-quadrant estimate of it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2 as chi2_distribution
from scipy.stats import f as f_distribution

from qada_gtsam.epoch import NoiseLevel

#: Asymptotic efficiency of the median absolute deviation as a scale estimate (normal data).
MEDIAN_SCALE_EFFICIENCY = 0.37
#: A direction of the parameters counts as undetermined in the score test when, the poses (and
#: the nuisance parameters) eliminated, it keeps less than this fraction of its information (the
#: rows' sum of squares before elimination; scaled so, parameters of any unit compare). The
#: rounding of the elimination is about 1e-14 of it.
SCORE_RANK_TOLERANCE = 1e-10


def upper_tail(statistic: float, dof: float, level: NoiseLevel, noise_correlation: float) -> float:
    """Upper tail of ``statistic`` (a chi-square at the true level) at ``level``: chi-square for
    a stated level, F with the estimate's degrees of freedom for a dark-quadrant one."""
    if level.readings is None:
        return float(chi2_distribution.sf(statistic, dof))
    effective = MEDIAN_SCALE_EFFICIENCY * level.readings / (1.0 + 3.0 * noise_correlation**2)
    return float(f_distribution.sf(statistic / dof, dof, effective))


@dataclass(frozen=True)
class ModelTest:
    """The score test of parameters held fixed (module docstring).

    Attributes
    ----------
    parameters : list of str
        The parameters tested (the set's names).
    statistic : float
        NaN when the log carries no information on them (``dof`` 0).
    dof : int
        The rank of their information with the nuisance eliminated: ``len(parameters)``
        unless the log leaves directions of them undetermined.
    p_value : float
    """

    parameters: list[str]
    statistic: float
    dof: int
    p_value: float

    @property
    def computable(self) -> bool:
        """Whether the log determines any direction of the tested parameters."""
        return self.dof > 0

    def to_dict(self) -> dict:
        return {"parameters": list(self.parameters), "statistic": self.statistic,
                "dof": self.dof, "p_value": self.p_value}

    def summary(self) -> str:
        """``gain_2, ... as fixed: score S on d dof, p = ...``, with the rank when deficient."""
        held = f"{', '.join(self.parameters)} as fixed"
        if not self.computable:
            return f"{held}: score test not computable (the log carries no information on them)"
        rank = (f" (rank {self.dof} of {len(self.parameters)})"
                if self.dof < len(self.parameters) else "")
        return (f"{held}: score {self.statistic:.1f} on {self.dof} dof{rank}, "
                f"p = {self.p_value:.2g}")


def score_test(pose_rows: NDArray[np.float64], parameter_rows: NDArray[np.float64],
               residual_rows: NDArray[np.float64], bounds: NDArray[np.int64],
               tested: Sequence[int], names: Sequence[str], level: NoiseLevel,
               covariance: NDArray[np.float64] | None = None,
               noise_correlation: float = 0.0) -> ModelTest | None:
    """The score test of the parameter columns ``tested`` with the others as nuisance.

    Parameters
    ----------
    pose_rows, parameter_rows, residual_rows : ndarray, shapes (M, 6), (M, P), (M,)
        The whitened Jacobians and the whitened residual ``t - mu`` of every epoch stacked, all
        at the noise level ``level``; epoch ``e`` holds the rows ``bounds[e]:bounds[e + 1]``.
        Each epoch's pose is eliminated (projected out); epochs with fewer than 4 LEDs carry
        nothing once it is.
    bounds : ndarray of int, shape (E + 1,)
    tested : sequence of int
        Columns of the parameter blocks under test; the other columns are nuisance.
    names : sequence of str
        Names of the tested columns.
    level : NoiseLevel
    covariance : ndarray, shape (T, T), optional
        Covariance ``P`` of the tested parameters' values (a calibration's; default: exact).
    noise_correlation : float
        ``rho``, for the uncertainty of a dark-quadrant level.
    """
    if not tested:
        return None
    sums = score_sums(pose_rows, parameter_rows, residual_rows, bounds)
    if sums is None:
        return None
    information, gradient, reference = sums
    return score_statistic(information, gradient, tested, names, level, covariance,
                           noise_correlation, reference=reference)


def score_sums(pose_rows: NDArray[np.float64], parameter_rows: NDArray[np.float64],
               residual_rows: NDArray[np.float64], bounds: NDArray[np.int64]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
    """The information (P, P) and gradient (P,) of the parameters with each epoch's pose
    eliminated (:func:`score_test`'s arguments), and the information's diagonal before the
    elimination (P,), the scale of its ranks; sums over epochs, so chunks of a log add up."""
    sizes = np.diff(bounds)
    if not np.any(sizes > 6):
        return None
    size = parameter_rows.shape[1]
    rich = np.repeat(sizes > 6, sizes)
    starts = np.concatenate([[0], np.cumsum(sizes[sizes > 6])[:-1]])
    pose, parameters, residual = pose_rows[rich], parameter_rows[rich], residual_rows[rich]
    combined = np.column_stack([parameters, residual])
    pose_information = np.add.reduceat(pose[:, :, None] * pose[:, None, :], starts)
    cross = np.add.reduceat(pose[:, :, None] * combined[:, None, :], starts)  # (E, 6, P + 1)
    singular = np.linalg.matrix_rank(pose_information) < 6
    pose_information[singular], cross[singular] = np.eye(6), 0.0
    projection = np.linalg.solve(pose_information, cross)
    outer = combined.T @ combined
    information = (outer[:size, :size]
                   - np.einsum("eip,eiq->pq", cross[..., :size], projection[..., :size]))
    gradient = outer[:size, size] - np.einsum("eip,ei->p", cross[..., :size], projection[..., size])
    reference = np.diag(outer)[:size].copy()
    if singular.any():  # those epochs carry nothing: take their direct terms out again
        rows = np.isin(np.repeat(np.arange(starts.size), np.diff(np.r_[starts, len(pose)])),
                       np.flatnonzero(singular))
        information -= combined[rows, :size].T @ combined[rows, :size]
        gradient -= combined[rows, :size].T @ combined[rows, size]
        reference -= np.sum(combined[rows, :size] ** 2, axis=0)
    return information, gradient, reference


def score_statistic(information: NDArray[np.float64], gradient: NDArray[np.float64],
                    tested: Sequence[int], names: Sequence[str], level: NoiseLevel,
                    covariance: NDArray[np.float64] | None = None,
                    noise_correlation: float = 0.0, *,
                    reference: NDArray[np.float64] | None = None) -> ModelTest:
    """The score test from :func:`score_sums` (its docstring: :func:`score_test`).

    A singular information (module docstring) is handled through generalized inverses: the
    statistic is then that of the directions the log determines, on their number of degrees of
    freedom; none gives a result with ``dof`` 0 and a NaN statistic, which is not flagged.
    ``reference`` is :func:`score_sums`'s diagonal before elimination, the scale of the ranks
    (default: the information's own diagonal, the largest eigenvalue the reference).
    """
    size = information.shape[0]
    tested = list(tested)
    nuisance = [column for column in range(size) if column not in tested]
    if not (np.all(np.isfinite(information)) and np.all(np.isfinite(gradient))):
        return ModelTest(list(names), float("nan"), 0, float("nan"))
    scale = None if reference is None else np.asarray(reference, dtype=np.float64)
    if nuisance:
        inverse, _ = _generalized_inverse(information[np.ix_(nuisance, nuisance)],
                                          None if scale is None else scale[nuisance])
        cross = information[np.ix_(tested, nuisance)]
        reduced = information[np.ix_(tested, tested)] - cross @ inverse @ cross.T
        score = gradient[tested] - cross @ inverse @ gradient[nuisance]
    else:
        reduced, score = information, gradient
    if covariance is not None:
        reduced = reduced + reduced @ covariance @ reduced
    inverse, rank = _generalized_inverse(reduced, None if scale is None else scale[tested])
    if rank == 0:
        return ModelTest(list(names), float("nan"), 0, float("nan"))
    statistic = float(score @ inverse @ score)
    return ModelTest(list(names), statistic, rank,
                     upper_tail(statistic, rank, level, noise_correlation))


def _generalized_inverse(matrix: NDArray[np.float64],
                         reference: NDArray[np.float64] | None = None
                         ) -> tuple[NDArray[np.float64], int]:
    """A generalized inverse ``G`` (``M G M = M``) of a symmetric positive semi-definite
    ``matrix`` and its rank: the pseudo-inverse of ``M`` scaled by ``reference`` (a diagonal:
    each parameter's information before elimination) to unit scale, scaled back (the inverse
    itself when ``M`` is regular). Directions whose eigenvalue is below
    :data:`SCORE_RANK_TOLERANCE` (of the largest, without a reference: ``M``'s own diagonal
    scales it then), and parameters with no information, are left out."""
    diagonal = np.diag(matrix) if reference is None else np.asarray(reference)
    scale = np.zeros(matrix.shape[0])
    informed = diagonal > 0.0
    scale[informed] = 1.0 / np.sqrt(diagonal[informed])
    scaled = matrix * np.outer(scale, scale)
    values, vectors = np.linalg.eigh(0.5 * (scaled + scaled.T))
    largest = values.max(initial=0.0)
    kept = values > SCORE_RANK_TOLERANCE * (largest if reference is None else 1.0)
    if largest <= 0.0 or not np.any(kept):
        return np.zeros_like(matrix), 0
    inverse = (vectors[:, kept] / values[kept]) @ vectors[:, kept].T
    return inverse * np.outer(scale, scale), int(kept.sum())
