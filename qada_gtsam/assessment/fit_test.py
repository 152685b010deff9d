"""Goodness of fit: does the model explain the data at the stated noise level?

The statistic is the normalized residual sum of squares ``chi2 = sum |Sigma_j^-1/2 (t_j - mu_j)|^2``
over every used observation, with ``Sigma`` of eq. 20 at an absolute noise level, against its
degrees of freedom ``dof = 2 J - p_eff``. For a calibration ``p_eff`` counts the poses and the
estimated parameters; for a tracker it is the leverage ``sum_e tr(H_e C_e H_e^T)`` of each
epoch's whitened Jacobian ``H_e`` and posterior covariance ``C_e`` (a motion prior or a filter's
prediction takes part of the fit: the leverage counts what the observations had to absorb).

The noise level comes from the receiver file (``noise_std``: ``chi2`` against a chi-square
distribution) or, when the file has none, from the log's dark quadrants
(:func:`~qada_gtsam.rss_log.dark_quadrant_noise_std`): an estimate from ``n`` readings, so the
ratio ``(chi2 / dof)`` is tested against an F distribution with ``(dof, 0.37 n / (1 + 3 rho^2))``
degrees (0.37: the efficiency of the median absolute value as a scale estimate; ``1 + 3 rho^2``:
the design effect of the dark quadrants of one LED, whose noise is correlated, on an even
statistic).

The chi-square is an omnibus test: over thousands of residuals a systematic misfit of a few
degrees of freedom is diluted (a 40 um dead cross with small gain differences moved chi2/dof of a
200-pose bench by 0.4% only). So a second part tests the receiver parameters that the model holds
at their file's values (the quadrant gains and the dead cross, with km and h as nuisance): the
score (Lagrange-multiplier) test ``S = g^T N^-1 g`` of the gradient ``g`` and information ``N``
of those parameters at the solution, every epoch's pose eliminated (:func:`score_test`), against
a chi-square with as many degrees of freedom as parameters tested. It needs no second solve and
is the asymptotic equivalent of the likelihood ratio against ``--model as-built``. A log that
does not determine every parameter (a few epochs of 4 LEDs, say) makes ``N`` singular: the
nuisance parameters are then eliminated through a generalized inverse and the tested ones are
tested along the directions the log determines, with as many degrees of freedom as their rank
(:data:`SCORE_RANK_TOLERANCE`; the summary states the rank); with none the test is not
computable and says so. The old ``numpy.linalg.solve`` raised ``Singular matrix`` there (an
office log at 1 W, with one epoch of four LEDs clear of the dark rule). Parameters
that a calibration gave with a covariance ``P`` are tested against it: their error moves the
score by ``N delta``, so ``S = g^T (N + N P N)^-1 g`` (a long log resolves a bench calibration's
0.1% gain error, which is no misfit).

Two effects that are no misfit are kept out: the ratio's bias (``t`` is tested against ``E[t] =
mu (1 + 1/xi)``, :func:`expected_differences`), and the importer's selection: an LED with a quadrant
below 3 noise std is dropped as dark, so the kept readings of a nearly dark quadrant read high (an
office log at 5 W gave score statistics of 20-40 on 4 dof from that alone, on an ideal receiver).
Observations whose weakest quadrant is expected below :data:`FIT_MIN_QUADRANT_NOISE_STDS` noise
std do not enter the test (about a fifth of an office log, none of a bench log).

The fit fails when either part fails at the 0.1% level (:data:`FIT_ALPHA`): the receiver, the
map or the outliers are not what the model says.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2 as chi2_distribution
from scipy.stats import f as f_distribution

from qada_gtsam.assessment.dark_rule import expected_weakest_quadrant
from qada_gtsam.epoch import EpochObservation, NoiseLevel
from qada_gtsam.intrinsics import PARAMETER_NAMES, Intrinsics
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.model.spot_model import differences_of_areas, predict_areas
from qada_gtsam.model.usability import DARK_QUADRANT_NOISE_STDS

#: Significance level of the fit test.
FIT_ALPHA = 1e-3
#: Asymptotic efficiency of the median absolute deviation as a scale estimate (normal data).
MEDIAN_SCALE_EFFICIENCY = 0.37
#: Weakest expected quadrant RSS, in noise std, of an observation the fit test uses: the importer
#: drops an LED with a quadrant below 3 noise std (``DARK_QUADRANT_NOISE_STDS``), which biases
#: the kept readings of a nearly dark quadrant; 5 std above that rule the bias is gone.
FIT_MIN_QUADRANT_NOISE_STDS = DARK_QUADRANT_NOISE_STDS + 5.0
#: A direction of the parameters counts as undetermined in the score test when, the poses (and
#: the nuisance parameters) eliminated, it keeps less than this fraction of its information (the
#: rows' sum of squares before elimination; scaled so, parameters of any unit compare). The
#: rounding of the elimination is about 1e-14 of it.
SCORE_RANK_TOLERANCE = 1e-10
#: What to try when the fit fails, in one line.
FIT_ADVICE = ("try --model as-built (quadrant gains, dead cross), refining the LED map's "
              "positions (qada survey, or --refine-map), its LED radius, or --robust huber "
              "(outliers)")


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


@dataclass(frozen=True)
class FitTest:
    """Result of the fit test (module docstring).

    Attributes
    ----------
    chi2 : float
    dof : float
    chi2_per_dof : float
    p_value : float
        Of the chi-square part: the probability of a fit at least this bad if the model were
        right (NaN: no noise level).
    flagged : bool
        Either part fails at :data:`FIT_ALPHA`.
    noise_source : str
        Where the noise level came from (``unknown``: no test).
    model_test : ModelTest, optional
        The score test of the parameters held fixed (``None`` when the run estimated all).
    """

    chi2: float
    dof: float
    chi2_per_dof: float
    p_value: float
    flagged: bool
    noise_source: str
    model_test: ModelTest | None = None

    def to_dict(self) -> dict:
        return {"chi2": self.chi2, "dof": self.dof, "chi2_per_dof": self.chi2_per_dof,
                "p_value": self.p_value, "flagged": self.flagged,
                "noise_source": self.noise_source,
                "model_test": None if self.model_test is None else self.model_test.to_dict()}

    def summary(self) -> str:
        """One line for the terminal: the numbers, and what to try when it fails."""
        if self.noise_source == "unknown":
            return ("fit test: not done (no noise level: state noise_std in the receiver file; "
                    "the log has too few dark-quadrant readings to estimate it)")
        line = (f"fit test: chi2/dof = {self.chi2_per_dof:.3f} ({self.chi2:.0f} / {self.dof:.0f}, "
                f"noise from the {self.noise_source}), p = {self.p_value:.2g}")
        if self.model_test is not None:
            line += f"; {self.model_test.summary()}"
        if self.flagged:
            return (f"WARNING: the model does not explain the data ({line}): the covariance is "
                    f"too optimistic; {FIT_ADVICE}")
        return line


def _p_value(statistic: float, dof: float, level: NoiseLevel, noise_correlation: float) -> float:
    """Upper tail of ``statistic`` (a chi-square at the true level) at ``level``: chi-square for
    a stated level, F with the estimate's degrees of freedom for a dark-quadrant one."""
    if level.readings is None:
        return float(chi2_distribution.sf(statistic, dof))
    effective = MEDIAN_SCALE_EFFICIENCY * level.readings / (1.0 + 3.0 * noise_correlation**2)
    return float(f_distribution.sf(statistic / dof, dof, effective))


def fit_test(whitened_residual: NDArray[np.float64], parameters: float, level: NoiseLevel | None,
             residual_noise_std: float | None, model_test: ModelTest | None = None,
             noise_correlation: float = 0.0) -> FitTest:
    """The fit test of residuals whitened by ``Sigma`` at ``residual_noise_std``.

    Parameters
    ----------
    whitened_residual : ndarray, shape (M,)
        ``Sigma_j^-1/2 (t_j - mu_j)`` stacked, at the level ``residual_noise_std`` (``None``: the
        relative SNR of ``sigma_eta = 1``).
    parameters : float
        Effective number of parameters fitted (``p_eff``).
    level : NoiseLevel, optional
        The level to test at; ``None`` uses ``residual_noise_std`` as stated, if any.
    residual_noise_std : float, optional
    model_test : ModelTest, optional
        Its second part (:func:`score_test`), already at ``level``.
    noise_correlation : float
        ``rho``, for the uncertainty of a dark-quadrant level.
    """
    residual = np.asarray(whitened_residual, dtype=np.float64).reshape(-1)
    return fit_from_sums(float(np.sum(residual**2)), residual.size, parameters, level,
                         residual_noise_std, model_test, noise_correlation)


def fit_from_sums(sum_squares: float, size: int, parameters: float, level: NoiseLevel | None,
                  residual_noise_std: float | None, model_test: ModelTest | None = None,
                  noise_correlation: float = 0.0) -> FitTest:
    """:func:`fit_test` from the residuals' sum of squares and their number (a log summed in
    chunks)."""
    if level is None and residual_noise_std is not None:
        level = NoiseLevel(residual_noise_std, "receiver file")
    dof = float(size - parameters)
    if level is None or dof <= 0.0:
        return FitTest(float("nan"), dof, float("nan"), float("nan"), False, "unknown")
    scale = (1.0 if residual_noise_std is None else residual_noise_std) / level.std
    chi2 = float(sum_squares * scale**2)
    p_value = _p_value(chi2, dof, level, noise_correlation)
    flagged = p_value < FIT_ALPHA or (model_test is not None and model_test.p_value < FIT_ALPHA)
    return FitTest(chi2, dof, chi2 / dof, p_value, flagged, level.source, model_test)


def epoch_noise_std(epochs: Sequence[EpochObservation]) -> float | None:
    """The absolute level the epochs' SNRs were computed at, or ``None`` (relative)."""
    for epoch in epochs:
        if epoch.noise_known and epoch.raw is not None:
            return epoch.raw.noise_std
    return None


def expected_differences(mu: NDArray[np.float64], snr: NDArray[np.float64]) -> NDArray[np.float64]:
    """``E[t]`` to second order in the noise: ``mu (1 + 1/xi)``, shapes (N, 2) and (N,).

    ``t = D y / sum(y)`` is a ratio: with ``Cov(D y, sum y) = 0`` (every row of ``D`` sums to zero
    and the noise is exchangeable) and ``Var(sum y) = sigma_w3^2``, its mean is
    ``mu + mu sigma_w3^2 / m3^2``. The estimators fit ``mu`` (the paper's model; the bias is
    what its MCRB accounts for), but a fit test over tens of thousands of residuals resolves a
    bias of ``mu / xi`` at office SNRs: it tests against ``E[t]``.
    """
    return mu * (1.0 + 1.0 / snr)[:, None]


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
                     _p_value(statistic, rank, level, noise_correlation))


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


def residual_fit(epochs: Sequence[EpochObservation], poses: Sequence[gtsam.Pose3 | None],
                 covariances: Sequence[NDArray[np.float64] | None] | None,
                 intrinsics: Intrinsics, estimated: Sequence[str], aperture_radius: float,
                 noise_correlation: float, level: NoiseLevel | None, *,
                 parameters: float = 0.0,
                 parameter_covariance: NDArray[np.float64] | None = None) -> FitTest:
    """The fit test of poses (one per epoch, ``None`` where there is none) and the receiver's
    ``intrinsics``, both parts (module docstring).

    Parameters
    ----------
    epochs, poses
        The observations and the estimated poses.
    covariances : sequence of ndarray (6, 6) or None, optional
        The poses' posterior covariances (for a self-calibrating smoother: with the shared
        parameters held fixed, and ``parameters`` their number): ``p_eff`` adds each epoch's
        leverage. Without them (a calibration) ``parameters`` counts what was fitted.
    intrinsics : Intrinsics
        The receiver's parameters used.
    estimated : sequence of str
        The parameters the run estimated: the as-built ones not among them are score-tested,
        ``um, vm, h`` always as nuisance.
    aperture_radius, noise_correlation
    level : NoiseLevel, optional
        Default: the epochs' own level, if absolute.
    parameters : float
        Parameters fitted besides the poses' leverage (a self-calibration's shared ones), or in
        all when no covariances are given.
    parameter_covariance : ndarray, shape (7, 7), optional
        Covariance of ``intrinsics`` over ``theta`` (a receiver file's, from an as-built
        calibration): the score test allows for it.

    Notes
    -----
    The leverage whitens at the fit's level; a tracker that estimated its own level from the
    residuals (a log without ``noise_std``) shifts it by the ratio of the two levels, by a few
    percent of 6 per epoch on a receiver that the model describes.
    """
    residual_std = epoch_noise_std(epochs)
    if level is None and residual_std is not None:
        level = NoiseLevel(residual_std, "receiver file")
    scale = 1.0 if level is None else (1.0 if residual_std is None else residual_std) / level.std
    theta = intrinsics.parameter_vector()
    tested = [index for index, name in enumerate(PARAMETER_NAMES)
              if index >= 3 and name not in estimated]
    covariances = covariances if covariances is not None else [None] * len(epochs)
    chosen = [index for index, (epoch, pose) in enumerate(zip(epochs, poses, strict=True))
              if pose is not None and len(epoch) > 0]
    sum_squares, size, leverage = 0.0, 0, float(parameters)
    information, gradient, reference = np.zeros((7, 7)), np.zeros(7), np.zeros(7)
    for start in range(0, len(chosen), FIT_CHUNK_EPOCHS):
        part = chosen[start:start + FIT_CHUNK_EPOCHS]
        chunk = _chunk_terms([epochs[i] for i in part], [poses[i] for i in part],
                             [covariances[i] for i in part], theta, aperture_radius,
                             noise_correlation, level, scale)
        sum_squares += chunk.sum_squares
        size += chunk.size
        leverage += chunk.leverage
        if chunk.score is not None:
            information += chunk.score[0]
            gradient += chunk.score[1]
            reference += chunk.score[2]
    model = (None if level is None or not tested or size == 0 else
             score_statistic(information, gradient, tested,
                             [PARAMETER_NAMES[index] for index in tested], level,
                             None if parameter_covariance is None
                             else np.asarray(parameter_covariance)[np.ix_(tested, tested)],
                             noise_correlation, reference=reference))
    return fit_from_sums(sum_squares, size, leverage, level,
                         None if level is None else level.std, model, noise_correlation)


#: Epochs whose rows are stacked at once by :func:`residual_fit` (bounds its memory: the rows
#: of an hour's log held 3 GB).
FIT_CHUNK_EPOCHS = 8192


@dataclass(frozen=True)
class _ChunkTerms:
    """What a chunk of epochs adds to the fit test: the residuals' sum of squares and number,
    the leverage, and the score test's sums (:func:`score_sums`; None when no epoch has more
    than 3 LEDs)."""

    sum_squares: float
    size: int
    leverage: float
    score: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None


def _chunk_terms(epochs: Sequence[EpochObservation], poses: Sequence[gtsam.Pose3],
                 covariances: Sequence[NDArray[np.float64] | None], theta: NDArray[np.float64],
                 aperture_radius: float, noise_correlation: float, level: NoiseLevel | None,
                 scale: float) -> _ChunkTerms:
    rows = _Rows.of(epochs, poses, theta, aperture_radius)
    if rows is None:
        return _ChunkTerms(0.0, 0, 0.0, None)
    # an epoch with an LED behind its pose is left out; so are LEDs near the dark rule
    behind = np.add.reduceat((rows.depth <= 0.0).astype(int), rows.bounds[:-1]) > 0
    keep = ~np.repeat(behind, np.diff(rows.bounds)) & rows.clear_of_the_dark_rule(level)
    epoch_of_row = np.repeat(np.arange(len(epochs)), np.diff(rows.bounds))[keep]
    mu, (d_pose, d_theta) = differences_of_areas(
        rows.areas[keep], [rows.d_pose[keep], rows.d_params[keep]])
    t, snr = rows.t[keep], rows.snr[keep]
    whitener = scale * normdiff_whitener(t, snr, noise_correlation)
    residual = np.einsum("nij,nj->ni", whitener, t - expected_differences(mu, snr * scale**2))
    per_led = whitener @ d_pose  # (n, 2, 6)
    leverage = 0.0
    with_covariance = np.array([covariances[e] is not None for e in epoch_of_row], dtype=bool)
    if with_covariance.any():
        stacked = np.array([c if c is not None else np.zeros((6, 6)) for c in covariances])
        chosen = per_led[with_covariance]
        leverage = float(np.einsum("nai,nij,naj->", chosen,
                                   stacked[epoch_of_row[with_covariance]], chosen))
    counts = np.bincount(epoch_of_row, minlength=len(epochs))
    bounds = 2 * np.concatenate([[0], np.cumsum(counts)])
    score = (None if level is None else
             score_sums(per_led.reshape(-1, 6), (whitener @ d_theta).reshape(-1, 7),
                        residual.reshape(-1), bounds))
    return _ChunkTerms(float(np.sum(residual**2)), residual.size, leverage, score)


@dataclass(frozen=True)
class _Rows:
    """The LEDs of many epochs stacked, with their predicted areas at the epochs' poses.

    Epoch ``e`` holds the rows ``bounds[e]:bounds[e + 1]``. Point sources are predicted in one
    batch; an epoch with luminaires on its own (their quadrature points differ per LED).
    """

    bounds: NDArray[np.int64]
    t: NDArray[np.float64]
    snr: NDArray[np.float64]
    rss_sums: NDArray[np.float64]  # NaN without raw RSS
    areas: NDArray[np.float64]
    d_pose: NDArray[np.float64]
    d_params: NDArray[np.float64]
    depth: NDArray[np.float64]

    @classmethod
    def of(cls, epochs: Sequence[EpochObservation], poses: Sequence[gtsam.Pose3],
           theta: NDArray[np.float64], aperture_radius: float) -> _Rows | None:
        if not epochs:
            return None
        sizes = np.array([len(epoch) for epoch in epochs])
        rotations = np.repeat(np.array([p.rotation().matrix() for p in poses]), sizes, axis=0)
        positions = np.repeat(np.array([np.asarray(p.translation()) for p in poses]), sizes,
                              axis=0)
        leds = np.concatenate([epoch.led_positions for epoch in epochs])
        areas = predict_areas(rotations, positions, leds[:, None, :], theta, aperture_radius,
                              jacobians=True)
        columns = [areas.areas[:, 0], areas.d_areas_d_pose[:, 0], areas.d_areas_d_params[:, 0],
                   areas.p_rx[:, 0, 2]]
        bounds = np.concatenate([[0], np.cumsum(sizes)])
        for index, epoch in enumerate(epochs):
            if epoch.luminaires is None:
                continue
            pose = poses[index]
            extended = predict_areas(pose.rotation().matrix(), np.asarray(pose.translation()),
                                     epoch.led_positions, theta, aperture_radius,
                                     luminaires=epoch.luminaires, jacobians=True)
            rows = slice(bounds[index], bounds[index + 1])
            for column, value in zip(columns, (extended.areas, extended.d_areas_d_pose,
                                               extended.d_areas_d_params, extended.p_rx[:, 2]),
                                     strict=True):
                column[rows] = value
        sums = np.concatenate([epoch.raw.rss.sum(axis=1) if epoch.raw is not None
                               else np.full(len(epoch), np.nan) for epoch in epochs])
        return cls(bounds, np.concatenate([e.t for e in epochs]),
                   np.concatenate([e.snr for e in epochs]), sums, *columns)

    def clear_of_the_dark_rule(self, level: NoiseLevel | None) -> NDArray[np.bool_]:
        """The LEDs whose weakest quadrant is expected at least
        :data:`FIT_MIN_QUADRANT_NOISE_STDS` noise std above zero (module docstring); all of them
        without raw RSS or level."""
        if level is None:
            return np.ones(self.t.shape[0], dtype=bool)
        weakest = expected_weakest_quadrant(self.areas, self.rss_sums)
        return np.isnan(self.rss_sums) | (weakest >= FIT_MIN_QUADRANT_NOISE_STDS * level.std)
