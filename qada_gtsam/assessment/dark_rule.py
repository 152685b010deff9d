"""Keeping an estimator's observations clear of the importer's dark rule.

The importer drops an LED whose quadrant reads below :data:`DARK_QUADRANT_NOISE_STDS` noise std
(:mod:`qada_gtsam.rss_log`): a quadrant that the light spot nearly misses reads noise around a
small mean, and the rule keeps the readings that came out high. The kept normalized differences
of such an LED are biased toward zero, by a good part of their noise when the quadrant's mean is
within a few noise std of the rule: a selection the model does not know. One epoch hardly sees
it; a tracker that averages an LED over hundreds of epochs does. On 1 W office logs (the issue
18 study) the IMU trackers' pose NEES was 20-46 on 6 dof from it.

The cure is a selection the noise cannot bias: an LED is used when its weakest quadrant is
*expected* at least :data:`DARK_RULE_MARGIN_STDS` noise std above the rule, at a pose that does
not depend on this epoch's noise (an online tracker's prediction, or a first pass's estimate),
and with the LED's RSS sum from an earlier epoch for the scale (:class:`DarkRuleGuard`): this
epoch's own sum would select its noise again, since the whitened residual moves with it. Three
std above the rule, the rule drops 0.1% of the readings of such a quadrant and shifts the kept
mean by 0.004 std. On 30 s office logs at 1 W a constant pose offset fitted to the residuals at
the true poses was 9.7 and 8.7 of its std along the boresight with every LED kept, 2.5 and 1.9
with this epoch's sum for the scale, and 1.6 and 1.0 with the earlier sum (the same as with the
noise-free sum). The LEDs given up (about 30% at 1 W) were the biased ones: the trackers' error
fell with them.

Without a noise level (a log clipped at zero and no ``noise_std``) there is no rule to keep
clear of, and every LED is kept.

The same reference pose serves the weights: ``Sigma`` of eq. 20 evaluated at the ``mu``
predicted there (:func:`weights_mu_at`) rather than at the measured ``t``
(:class:`~qada_gtsam.factors.normdiff.NormDiffModel`). :func:`at_reference` does both for a
log. Every estimator uses them (issue 24): the online trackers and the EKF at the motion
model's prediction, the smoothers at their previous solve, the per-epoch estimator at its
previous iterate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import gtsam
import numpy as np
from numpy.typing import NDArray
from scipy.special import log_ndtr

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.epoch_table import EpochTable, RaggedRows, stacked
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normalized_differences
from qada_gtsam.model.spot_model import predict_areas

#: Noise std above the importer's dark rule at which an LED's weakest quadrant must be expected
#: for the LED to be used (module docstring).
DARK_RULE_MARGIN_STDS = 3.0
#: The same margin where the guard also takes the rule's selection out of the LEDs it keeps
#: (:func:`truncation_corrected`): on 20 s office logs at 1 W (3 logs, ISAM2 / smoother) dropping
#: below 3 std left a boresight bias of -0.02 / -0.06 of its std at 7.6 / 3.3 cm RMSE; below 1
#: std with the correction, -0.09 / -0.11 at 6.3 / 2.8 cm (every LED kept: -0.29 std at 6.2 cm).
CORRECTED_MARGIN_STDS = 1.0
#: Oldest earlier RSS sum of an LED that :class:`DarkRuleGuard` scales with, s (5 epochs at
#: 50 Hz; an LED's sum changes by a few percent in that time on the office circle).
EARLIER_SUM_MAX_AGE_S = 0.1
#: Slack on that age for the stamps' rounding: at 50 Hz the epoch five back is 0.1 s old, and
#: receiver stamps of 1.7e9 s held in float seconds put it either side (a survey of logs joined
#: at shifted stamps and its distributed parts at their own disagreed on one observation of
#: 80 000, and moved its LED by 9e-4 m).
STAMP_TOLERANCE_S = 1e-6
#: (Epoch, LED) rows predicted at once by :func:`at_reference` (bounds its memory).
CHUNK_ROWS = 1 << 17


def expected_weakest_quadrant(areas: NDArray[np.float64],
                              rss_sums: NDArray[np.float64]) -> NDArray[np.float64]:
    """Expected RSS of each LED's weakest quadrant: its share of the predicted spot times the
    measured RSS sum.

    Parameters
    ----------
    areas : ndarray, shape (N, 4)
        Predicted quadrant areas (or gains times areas), any unit.
    rss_sums : ndarray, shape (N,)
        Measured RSS sums, in the log's unit.

    Returns
    -------
    ndarray, shape (N,)
        In the log's unit.
    """
    shares = areas / areas.sum(axis=1, keepdims=True)
    return np.min(shares * rss_sums[:, None], axis=1)


def expected_quadrants(epoch: EpochObservation, world_T_rx: gtsam.Pose3,
                       theta: NDArray[np.float64], aperture_radius: float,
                       rss_sums: NDArray[np.float64]) -> NDArray[np.float64]:
    """Expected quadrant RSS of each LED at ``world_T_rx``: the predicted spot's shares times
    ``rss_sums``, shape (N, 4), in the log's unit; NaN for an LED behind the pose."""
    expected = np.full((len(epoch), 4), np.nan)
    rotation = world_T_rx.rotation().matrix()
    position = np.asarray(world_T_rx.translation())
    in_front = (epoch.led_positions - position) @ rotation[:, 2] > 0.0
    if in_front.any():
        areas = predict_areas(rotation, position, epoch.led_positions[in_front], theta,
                              aperture_radius, luminaires=None if epoch.luminaires is None
                              else epoch.luminaires.subset(np.flatnonzero(in_front))).areas
        shares = areas / areas.sum(axis=1, keepdims=True)
        expected[in_front] = shares * np.asarray(rss_sums, float)[in_front, None]
    return expected


def truncation_shift(expected: NDArray[np.float64], rule_stds: NDArray[np.float64],
                     sigma: NDArray[np.float64]) -> NDArray[np.float64]:
    """How much higher than ``expected`` (R, 4) the quadrants read on average among the rows a
    rule ``y > rule_stds * sigma`` (R,) kept: ``sigma phi(a) / (1 - Phi(a))`` with
    ``a = (rule_stds sigma - expected) / sigma``, the truncated normal's mean shift; 0 where
    ``expected`` is NaN (no prediction)."""
    sigma = np.asarray(sigma, float)[:, None]
    alpha = (np.asarray(rule_stds, float)[:, None] * sigma
             - np.where(np.isnan(expected), -np.inf, expected)) / sigma
    shift = np.zeros_like(alpha)
    finite = np.isfinite(alpha)
    a = alpha[finite]
    shift[finite] = (np.broadcast_to(sigma, alpha.shape)[finite]
                     * np.exp(-0.5 * a * a - 0.5 * np.log(2 * np.pi) - log_ndtr(-a)))
    return shift


def truncation_corrected(epoch: EpochObservation, expected: NDArray[np.float64],
                         noise_correlation: float) -> tuple[EpochObservation, NDArray[np.bool_]]:
    """``epoch`` with the importer's dark-rule selection taken out of its RSS, to first order.

    The rule keeps an LED only when every quadrant reads at least ``c`` noise std (the
    epoch's :attr:`~qada_gtsam.epoch.RawRss.dark_rule_stds`: the importer's
    :data:`DARK_QUADRANT_NOISE_STDS`, or 0). A quadrant expected at ``m`` (``expected``)
    then reads high on average by ``sigma lambda((c - m) / sigma)`` (``lambda`` the inverse
    Mills ratio of the normal), and through the noise correlation ``rho`` between quadrants the
    other three by ``rho`` times that: both are subtracted (each quadrant's truncation taken on
    its own) and ``t`` moves by the change this makes to the normalized differences.

    Returns
    -------
    epoch : EpochObservation
    lit : ndarray of bool, shape (N,)
        False for an LED whose corrected RSS sum is not positive (expected far below the rule:
        dark at this pose); its RSS and ``t`` are left as read, and it is for the caller to drop.
    """
    if not len(epoch) or epoch.raw is None or epoch.raw.noise_std is None:
        return epoch, np.ones(len(epoch), dtype=bool)
    sigma = epoch.raw.noise_std
    shift = truncation_shift(expected, np.full(len(epoch), epoch.raw.dark_rule_stds),
                             np.full(len(epoch), sigma))
    rss, t, lit = _corrected_rss(epoch.raw.rss, epoch.t, shift, noise_correlation)
    return replace(epoch, t=t, raw=replace(epoch.raw, rss=rss)), lit


def _corrected_rss(rss: NDArray[np.float64], t: NDArray[np.float64], shift: NDArray[np.float64],
                   noise_correlation: float
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """RSS (R, 4) less their truncation ``shift`` (R, 4) and ``rho`` times the other quadrants',
    ``t`` (R, 2) moved by the change, and which rows stay lit (a positive corrected sum); rows
    not lit, or with non-finite RSS, are returned as read."""
    corrected = rss - shift - noise_correlation * (shift.sum(axis=1, keepdims=True) - shift)
    with np.errstate(invalid="ignore"):
        lit = np.all(np.isfinite(rss), axis=1) & (corrected.sum(axis=1) > 0.0)
    corrected = np.where(lit[:, None], corrected, rss)
    moved = t.copy()
    if lit.any():
        moved[lit] += normalized_differences(corrected[lit]) - normalized_differences(rss[lit])
    return corrected, moved, lit


def clear_of_dark_rule(epoch: EpochObservation, world_T_rx: gtsam.Pose3,
                       theta: NDArray[np.float64], aperture_radius: float,
                       margin_stds: float = DARK_RULE_MARGIN_STDS,
                       rss_sums: NDArray[np.float64] | None = None) -> NDArray[np.bool_]:
    """Which LEDs of ``epoch`` have their weakest quadrant expected at least ``margin_stds``
    noise std above the dark rule at ``world_T_rx`` (module docstring).

    Parameters
    ----------
    epoch : EpochObservation
        Needs its raw RSS; without them or without a noise level every LED is kept.
    world_T_rx : gtsam.Pose3
        The pose to expect at: one that does not depend on this epoch's noise.
    theta : ndarray, shape (3,) or (7,)
        The receiver's parameters (as the estimator holds them).
    aperture_radius : float
        ``l``, m.
    margin_stds : float
    rss_sums : ndarray, shape (N,), optional
        The LEDs' RSS sums to scale the shares with (default: this epoch's, which the selection
        then biases a little; :class:`DarkRuleGuard` gives earlier ones).

    Returns
    -------
    ndarray of bool, shape (N,)
    """
    keep = np.ones(len(epoch), dtype=bool)
    if not len(epoch) or epoch.raw is None or epoch.raw.noise_std is None:
        return keep
    rotation = world_T_rx.rotation().matrix()
    position = np.asarray(world_T_rx.translation())
    in_front = (epoch.led_positions - position) @ rotation[:, 2] > 0.0
    if not in_front.any():
        return keep
    areas = predict_areas(rotation, position, epoch.led_positions[in_front], theta,
                          aperture_radius, luminaires=None if epoch.luminaires is None
                          else epoch.luminaires.subset(np.flatnonzero(in_front))).areas
    sums = epoch.raw.rss.sum(axis=1) if rss_sums is None else np.asarray(rss_sums, float)
    weakest = expected_weakest_quadrant(areas, sums[in_front])
    level = (epoch.raw.dark_rule_stds + margin_stds) * epoch.raw.noise_std
    keep[in_front] = weakest >= level
    return keep


class DarkRuleGuard:
    """Selects the LEDs clear of the dark rule, epoch after epoch in time order, each scaled by
    its RSS sum at its latest earlier epoch within :data:`EARLIER_SUM_MAX_AGE_S` (module
    docstring), or by this epoch's when there is none.

    Attributes
    ----------
    dropped : int
        LED observations left out so far.
    """

    @classmethod
    def corrected(cls, theta: NDArray[np.float64], aperture_radius: float,
                  noise_correlation: float) -> DarkRuleGuard:
        """A guard that drops LEDs within :data:`CORRECTED_MARGIN_STDS` of the rule and corrects
        the kept ones for its selection (:func:`truncation_corrected`): the constant-velocity
        trackers, smoothers and the per-epoch estimator. The IMU trackers keep the 3-std drop
        without correction that their study measured (REPRODUCTION.md)."""
        return cls(theta, aperture_radius, CORRECTED_MARGIN_STDS, noise_correlation)

    def __init__(self, theta: NDArray[np.float64], aperture_radius: float,
                 margin_stds: float = DARK_RULE_MARGIN_STDS,
                 noise_correlation: float | None = None) -> None:
        self.theta, self.aperture_radius, self.margin_stds = theta, aperture_radius, margin_stds
        self.noise_correlation = noise_correlation
        self.dropped = 0
        self._earlier: dict[int, tuple[float, float]] = {}  # LED id -> (stamp s, RSS sum)

    def clear(self, epoch: EpochObservation, stamp_s: float,
              world_T_rx: gtsam.Pose3 | None) -> EpochObservation:
        """``epoch`` with only its LEDs clear of the rule at ``world_T_rx`` (``None``: all)."""
        if not len(epoch) or epoch.raw is None:
            return epoch
        current = epoch.raw.rss.sum(axis=1)
        sums = current.copy()
        for row, led in enumerate(epoch.led_ids.tolist()):
            earlier = self._earlier.get(led)
            if (earlier is not None
                    and stamp_s - earlier[0] <= EARLIER_SUM_MAX_AGE_S + STAMP_TOLERANCE_S):
                sums[row] = earlier[1]
            self._earlier[led] = (stamp_s, float(current[row]))
        if world_T_rx is None or epoch.raw.noise_std is None:
            return epoch
        expected = expected_quadrants(epoch, world_T_rx, self.theta, self.aperture_radius, sums)
        level = (epoch.raw.dark_rule_stds + self.margin_stds) * epoch.raw.noise_std
        with np.errstate(invalid="ignore"):
            mask = ~(np.nanmin(np.where(np.isnan(expected), np.inf, expected), axis=1) < level)
        if self.noise_correlation is not None:
            epoch, lit = truncation_corrected(epoch, expected, self.noise_correlation)
            mask &= lit
        self.dropped += int(np.count_nonzero(~mask))
        return epoch if mask.all() else epoch.subset(np.flatnonzero(mask))


def clear_epochs(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 poses: Sequence[gtsam.Pose3 | None], theta: NDArray[np.float64],
                 aperture_radius: float, margin_stds: float = DARK_RULE_MARGIN_STDS,
                 noise_correlation: float | None = None
                 ) -> tuple[list[EpochObservation], int]:
    """Every epoch with only its LEDs clear of the dark rule at its pose (``None``: all kept),
    by a :class:`DarkRuleGuard` in time order.

    Returns
    -------
    epochs : list of EpochObservation
    dropped : int
        LED observations left out.
    """
    guard = DarkRuleGuard(theta, aperture_radius, margin_stds, noise_correlation)
    kept = [guard.clear(epoch, stamp * 1e-9, pose)
            for epoch, stamp, pose in zip(epochs, np.asarray(stamps_ns), poses, strict=True)]
    return kept, guard.dropped


def weights_mu_at(epoch: EpochObservation, world_T_rx: gtsam.Pose3 | None,
                  theta: NDArray[np.float64], aperture_radius: float
                  ) -> NDArray[np.float64] | None:
    """The ``mu`` at which to evaluate an epoch's weights ``Sigma``: predicted at ``world_T_rx``,
    a pose that does not depend on this epoch's noise (module docstring), and the measured ``t``
    for an LED behind that pose (no prediction). ``None`` without a pose or LEDs.

    Returns
    -------
    ndarray, shape (N, 2), or None
    """
    if world_T_rx is None or not len(epoch):
        return None
    rotation, position = world_T_rx.rotation().matrix(), np.asarray(world_T_rx.translation())
    mu = predict_mu(rotation, position, epoch.led_positions, theta, aperture_radius,
                    luminaires=epoch.luminaires).mu
    in_front = (epoch.led_positions - position) @ rotation[:, 2] > 0.0
    return np.where(in_front[:, None], mu, epoch.t)


def at_reference(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 poses: Sequence[gtsam.Pose3 | None], theta: NDArray[np.float64],
                 aperture_radius: float, noise_correlation: float | None,
                 margin_stds: float = CORRECTED_MARGIN_STDS, *, raw: bool = True
                 ) -> tuple[Sequence[EpochObservation], Sequence[NDArray[np.float64] | None], int]:
    """Every epoch with its LEDs clear of the dark rule at its reference pose and corrected for
    the rule's selection (:meth:`DarkRuleGuard.corrected`), and the ``mu`` of its weights there
    (:func:`weights_mu_at`). With ``noise_correlation`` ``None``, uncorrected, as a
    :class:`DarkRuleGuard` without one (the IMU trackers', with ``margin_stds``
    :data:`DARK_RULE_MARGIN_STDS`: :func:`clear_epochs` and :func:`weights_mu_at`). With ``raw``
    ``False`` the epochs returned carry no raw RSS (a smoother reads their ``t`` and the weights:
    70 MB of an hour's columns).

    Returns
    -------
    epochs : sequence of EpochObservation
        An :class:`~qada_gtsam.epoch_table.EpochTable` for point sources of one noise level.
    weights_mu : sequence of ndarray (N_i, 2) or None
        Aligned with the returned epochs' LEDs (a :class:`~qada_gtsam.epoch_table.RaggedRows`
        with a table).
    dropped : int
        LED observations left out.
    """
    table = stacked(epochs)
    if table is not None and table.luminaires is None:
        kept, weights, dropped = _at_reference_batched(table, stamps_ns, poses, theta,
                                                       aperture_radius, noise_correlation,
                                                       margin_stds)
        if not raw:
            kept = replace(kept, rss=None, normals=None, lambertian_orders=None)
        return kept, weights, dropped
    kept, dropped = clear_epochs(epochs, stamps_ns, poses, theta, aperture_radius,
                                 margin_stds, noise_correlation)
    weights = [weights_mu_at(epoch, pose, theta, aperture_radius)
               for epoch, pose in zip(kept, poses, strict=True)]
    if not raw:
        kept = [replace(epoch, raw=None) for epoch in kept]
    return kept, weights, dropped


def weights_mu_of_rows(table: EpochTable, world_R_rx: NDArray[np.float64],
                       world_t_rx: NDArray[np.float64], has_pose: NDArray[np.bool_],
                       theta: NDArray[np.float64], aperture_radius: float
                       ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """:func:`weights_mu_at` for every (epoch, LED) row of a table of point sources at once:
    each row's ``mu`` predicted at its epoch's pose (``world_R_rx`` (E, 3, 3), ``world_t_rx``
    (E, 3) m; ``has_pose`` (E,) where there is one), the measured ``t`` where the epoch has no
    pose or the LED is behind it; and where it was predicted, (R,). :data:`CHUNK_ROWS` rows at
    a time."""
    t = table.column("t")
    rows = np.repeat(np.arange(len(table)), table.sizes())
    positions = table.column("led_positions")
    weights, posed = t.copy(), np.zeros(rows.size, dtype=bool)
    for begin in range(0, rows.size, CHUNK_ROWS):
        part = slice(begin, begin + CHUNK_ROWS)
        rotation, translation = world_R_rx[rows[part]], world_t_rx[rows[part]]
        mu = predict_mu(rotation, translation, positions[part, None, :], theta,
                        aperture_radius).mu[:, 0]
        in_front = np.einsum("mi,mi->m", positions[part] - translation, rotation[:, :, 2]) > 0.0
        posed[part] = has_pose[rows[part]] & in_front
        weights[part] = np.where(posed[part, None], mu, t[part])
    return weights, posed


def _at_reference_batched(table: EpochTable, stamps_ns: NDArray[np.int64],
                          poses: Sequence[gtsam.Pose3 | None], theta: NDArray[np.float64],
                          aperture_radius: float, noise_correlation: float | None,
                          margin_stds: float) -> tuple[EpochTable, RaggedRows, int]:
    """:func:`at_reference` for point sources, vectorized over the table's (epoch, LED) rows:
    the same selection, correction and weights as the :class:`DarkRuleGuard` in time order."""
    sizes = table.sizes()
    has_pose = np.array([pose is not None for pose in poses], dtype=bool) & (sizes > 0)
    t = table.column("t")
    if not sizes.sum():
        return table, RaggedRows(t, table.bounds - table.rows.start, has_pose), 0
    rows = np.repeat(np.arange(len(table)), sizes)
    ids, positions = table.column("led_ids"), table.column("led_positions")
    row_stamps_ns = np.asarray(stamps_ns, dtype=np.int64)[rows]
    rotations = np.tile(np.eye(3), (len(table), 1, 1))
    translations = np.zeros((len(table), 3))
    for index in np.flatnonzero(has_pose):
        rotations[index] = poses[index].rotation().matrix()
        translations[index] = np.asarray(poses[index].translation())
    keep = np.ones(rows.size, dtype=bool)
    corrected_t, corrected_rss = t.copy(), None
    with_rss = table.rss is not None and table.noise_std is not None
    sums = sigma = rule = rss = None
    if with_rss:
        rss = table.column("rss")
        current = rss.sum(axis=1)
        order = np.lexsort((row_stamps_ns, ids))  # by LED, then time: each LED's previous row
        previous = np.full(rows.size, -1)
        same = ids[order][1:] == ids[order][:-1]
        previous[order[1:][same]] = order[:-1][same]
        recent = (previous >= 0) & (row_stamps_ns - row_stamps_ns[np.maximum(previous, 0)]
                                    <= round((EARLIER_SUM_MAX_AGE_S + STAMP_TOLERANCE_S) * 1e9))
        sums = np.where(recent, current[np.maximum(previous, 0)], current)
        sigma = np.full(rows.size, float(table.noise_std))
        rule = np.full(rows.size, float(table.dark_rule_stds))
        if noise_correlation is not None:
            corrected_rss = rss.copy()
    weights_flat, posed_rows = weights_mu_of_rows(table, rotations, translations, has_pose, theta,
                                                  aperture_radius)
    if sums is not None:  # the rule's test and correction, in bounded memory
        for begin in range(0, rows.size, CHUNK_ROWS):
            part = slice(begin, begin + CHUNK_ROWS)
            rotation, translation = rotations[rows[part]], translations[rows[part]]
            posed = posed_rows[part]
            areas = predict_areas(rotation, translation, positions[part, None, :], theta,
                                  aperture_radius).areas[:, 0]
            expected = areas / areas.sum(axis=1, keepdims=True) * sums[part, None]
            expected[~posed] = np.nan
            level = (rule[part] + margin_stds) * sigma[part]
            weakest = np.min(np.where(np.isnan(expected), np.inf, expected), axis=1)
            lit = np.ones(expected.shape[0], dtype=bool)
            if noise_correlation is not None:
                shift = truncation_shift(expected, rule[part], sigma[part])
                corrected_rss[part], corrected_t[part], lit = _corrected_rss(rss[part], t[part], shift,
                                                                             noise_correlation)
            keep[part] = ~(posed & ((weakest < level) | ~lit))
    kept = table.kept(keep, t=corrected_t if corrected_rss is not None else None,
                      rss=corrected_rss)
    return kept, RaggedRows(weights_flat[keep], kept.bounds, has_pose), int(
        np.count_nonzero(~keep))
