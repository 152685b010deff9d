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
of those parameters at the solution, every epoch's pose eliminated
(:func:`~qada_gtsam.assessment.score_test.score_test`), against
a chi-square with as many degrees of freedom as parameters tested. It needs no second solve and
is the asymptotic equivalent of the likelihood ratio against ``--model as-built``. A log that
does not determine every parameter (a few epochs of 4 LEDs, say) makes ``N`` singular: the
nuisance parameters are then eliminated through a generalized inverse and the tested ones are
tested along the directions the log determines, with as many degrees of freedom as their rank
(:data:`~qada_gtsam.assessment.score_test.SCORE_RANK_TOLERANCE`; the summary states the
rank); with none the test is not computable and says so. The old ``numpy.linalg.solve``
raised ``Singular matrix`` there (an office log at 1 W, with one epoch of four LEDs clear of the
dark rule). Parameters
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

from qada_gtsam.assessment.dark_rule import expected_weakest_quadrant
from qada_gtsam.assessment.score_test import ModelTest, score_statistic, score_sums, upper_tail
from qada_gtsam.epoch import EpochObservation, NoiseLevel
from qada_gtsam.epoch_table import EpochTable, any_luminaires, epoch_sizes, stacked
from qada_gtsam.intrinsics import PARAMETER_NAMES, Intrinsics
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.model.spot_model import differences_of_areas, predict_areas
from qada_gtsam.model.usability import DARK_QUADRANT_NOISE_STDS

#: Significance level of the fit test.
FIT_ALPHA = 1e-3
#: Weakest expected quadrant RSS, in noise std, of an observation the fit test uses: the importer
#: drops an LED with a quadrant below 3 noise std (``DARK_QUADRANT_NOISE_STDS``), which biases
#: the kept readings of a nearly dark quadrant; 5 std above that rule the bias is gone.
FIT_MIN_QUADRANT_NOISE_STDS = DARK_QUADRANT_NOISE_STDS + 5.0
#: What to try when the fit fails, in one line.
FIT_ADVICE = ("try --model as-built (quadrant gains, dead cross), refining the LED map's "
              "positions (qada survey, or --refine-map), its LED radius, or --robust huber "
              "(outliers)")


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
        Its second part (:func:`~qada_gtsam.assessment.score_test.score_test`), already at
        ``level``.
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
    p_value = upper_tail(chi2, dof, level, noise_correlation)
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
    if len(poses) != len(epochs):
        raise ValueError(f"{len(poses)} poses for {len(epochs)} epochs")
    sizes = epoch_sizes(epochs)
    chosen = [index for index, pose in enumerate(poses) if pose is not None and sizes[index] > 0]
    sum_squares, size, leverage = 0.0, 0, float(parameters)
    information, gradient, reference = np.zeros((7, 7)), np.zeros(7), np.zeros(7)
    for start in range(0, len(chosen), FIT_CHUNK_EPOCHS):
        part = chosen[start:start + FIT_CHUNK_EPOCHS]
        chunk = _chunk_terms(epochs.epochs_at(part) if isinstance(epochs, EpochTable)
                             else [epochs[i] for i in part], [poses[i] for i in part],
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
    the leverage, and the score test's sums
    (:func:`~qada_gtsam.assessment.score_test.score_sums`; None when no epoch has more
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
        table = stacked(epochs)  # the columns, without an epoch object each
        sizes = epoch_sizes(epochs)
        rotations = np.repeat(np.array([p.rotation().matrix() for p in poses]), sizes, axis=0)
        positions = np.repeat(np.array([np.asarray(p.translation()) for p in poses]), sizes,
                              axis=0)
        leds = (table.column("led_positions") if table is not None
                else np.concatenate([epoch.led_positions for epoch in epochs]))
        areas = predict_areas(rotations, positions, leds[:, None, :], theta, aperture_radius,
                              jacobians=True)
        columns = [areas.areas[:, 0], areas.d_areas_d_pose[:, 0], areas.d_areas_d_params[:, 0],
                   areas.p_rx[:, 0, 2]]
        bounds = np.concatenate([[0], np.cumsum(sizes)])
        for index in range(len(epochs)) if any_luminaires(epochs) else ():
            epoch = epochs[index]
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
        if table is not None:
            rss = table.column("rss")
            sums = rss.sum(axis=1) if rss is not None else np.full(bounds[-1], np.nan)
            return cls(bounds, table.column("t"), table.column("snr"), sums, *columns)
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
