"""The per-epoch estimator as ``qada track --mode epoch`` reports it: reweighted at its own
estimate, and gated so that no pose is reported outside the covariance that comes with it.

1. **No self-selected noise.** The batched estimator
   (:func:`~qada_gtsam.per_epoch.batched_pose.estimate_poses_batched`) solves every epoch with
   the importer's LEDs and ``Sigma`` at the measured ``t``; then :data:`REWEIGHTED_SOLVES` more
   solves, each from the previous estimate, on the LEDs clear of the dark rule there and with
   ``Sigma`` at the ``mu`` predicted there (:func:`~qada_gtsam.assessment.dark_rule.at_reference`).
2. **The consistency test.** An epoch whose sum of squared whitened residuals at the estimate
   exceeds the chi-square quantile ``1 - consistency_alpha`` with ``2 N - 6`` degrees of freedom
   (:class:`~qada_gtsam.assessment.outliers.OutlierTest`) is withheld (``None``), counted. It
   needs an absolute noise level (the receiver file's ``noise_std`` or the log's dark quadrants);
   without one no epoch is tested. An epoch whose covariance is singular (a rank-deficient
   information) is withheld too, counted with them.
3. **A second minimum.** LEDs on one plane (a ceiling) admit a second pose that explains them
   (the planar flip; OpenCV's IPPE returns both, P3P's solutions of three LEDs where IPPE
   cannot). Each epoch is solved again from every closed-form candidate that lies beyond the
   estimate's 99.9% ellipsoid; where one converges there, passes the consistency test and stays
   beyond the ellipsoid, the epoch is ambiguous, counted: the pose with the smaller cost is
   reported, with the second moment of its error under the two minima's posterior
   (:func:`two_minima_covariance`: ``p1 C1 + p2 (C2 + d d^T)``, each minimum's mass by Laplace's
   approximation, ``d`` their difference in the tangent).
4. **Second order.** Every reported estimate is moved by its Box bias and its covariance grown
   by the second-order term's (:mod:`~qada_gtsam.per_epoch.second_order_bias`: at 1 W the
   estimates lay 0.14 of a std too far along the boresight otherwise); an epoch whose bias
   exceeds a std is withheld, counted (``curved``). The consistency test is taken at the
   least-squares estimate.
5. **The likelihood region.** Where the cost is not quadratic over the region its noise allows
   (four LEDs at low power), the covariance is grown to cover the likelihood-ratio 95% region
   of the least-squares estimate (:mod:`~qada_gtsam.per_epoch.likelihood_region`; on 20 s
   office logs at 1 W the share of epochs in the NEES band went from 0.90 to 0.95), never
   below step 4's; an epoch whose region reaches 10 of its stds is withheld, counted with
   ``curved``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import gtsam
import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from qada_gtsam.assessment.dark_rule import at_reference, weights_mu_at
from qada_gtsam.assessment.outliers import OutlierTest
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.per_epoch.batched_pose import BatchedPoses, estimate_poses_batched
from qada_gtsam.per_epoch.likelihood_region import at_least, likelihood_region_covariances
from qada_gtsam.per_epoch.second_order_bias import (
    MAX_BIAS_STDS,
    bias_removed,
    second_order_moments,
)
from qada_gtsam.per_epoch.start import (
    is_coplanar,
    normalized_image_points,
    solve_pnp_candidates,
)

#: Solves after the first, each with the LEDs and weights at the previous estimate. On 20 s
#: office logs at 1 W (8 logs) the first solve's boresight error averaged (see REPRODUCTION.md,
#: "Honest covariances").
REWEIGHTED_SOLVES = 2
#: Fewest LEDs of a reported pose: 3 LEDs fit up to four poses exactly (P3P) and leave nothing
#: to test.
MIN_TESTED_LEDS = 4
#: Residual in ``t`` (unitless) below which an epoch is explained to rounding and convergence
#: tolerance whatever its SNR (a 60 dB LED reads ``t`` to 1e-3):
#: a (nearly) noise-free log would otherwise fail the chi-square test on rounding alone.
ROUNDING_RESIDUAL = 1e-7
#: Largest tangent difference (rad, m) of two solves that reach one minimum to their
#: tolerances: at an SNR without noise their ellipsoid would tell them apart.
SAME_MINIMUM_TANGENT = 1e-6
#: Probability of the ellipsoid beyond which a second minimum counts as another pose.
SECOND_MINIMUM_PROBABILITY = 0.999
#: Most LEDs of an epoch whose second-minimum search also starts from the P3P solutions of every
#: three LEDs. IPPE's two planar poses come from a homography, which four LEDs with three on one
#: line (a T or an L of a ceiling grid) do not determine: OpenCV returns NaN, and a flipped pose
#: that explained the four LEDs better than the true one was reported with a 7 mm covariance
#: (self-calibration study, as-built, seed 2031, log 6: NEES 58 000 at one epoch). With four
#: LEDs the consistency test has two degrees of freedom to see a flip with; from six on it has
#: six.
P3P_MAX_LEDS = 5
#: Largest tangent difference (rad, m) of two P3P solutions taken as one candidate.
SAME_CANDIDATE_TANGENT = 1e-3


@dataclass(frozen=True)
class GatedPoses:
    """Result of :func:`gated_epoch_poses`, aligned with the epochs.

    Attributes
    ----------
    poses : list of gtsam.Pose3 or None
    covariances : list of ndarray (6, 6) or None
        GTSAM's tangent ``[omega, v]`` at each pose.
    withheld : int
        Epochs with a converged estimate that failed the consistency test, or whose covariance
        is singular (a rank-deficient information: no claim of zero uncertainty is reported).
    ambiguous : int
        Epochs with a second minimum, reported with a covariance that covers it.
    dark_rule_dropped : int
        LED observations the last solve left out as too close to the dark rule.
    curved : int
        Of ``withheld``, the epochs whose second-order bias exceeds
        :data:`~qada_gtsam.per_epoch.second_order_bias.MAX_BIAS_STDS` of their std, or whose
        likelihood region is unbounded (step 5 of the module docstring).
    """

    poses: list[gtsam.Pose3 | None]
    covariances: list[NDArray[np.float64] | None]
    withheld: int = 0
    ambiguous: int = 0
    dark_rule_dropped: int = 0
    curved: int = 0


def _pose(batch: BatchedPoses, row: int) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(batch.world_R_rx[row]), batch.world_t_rx[row])


def _statistics(epochs: Sequence[EpochObservation], batch: BatchedPoses,
                k: NDArray[np.float64], receiver: ReceiverSpec) -> NDArray[np.float64]:
    """Sum of squared residuals whitened by ``Sigma`` at each estimate's ``mu``, shape (B,)
    (NaN without an estimate)."""
    statistic = np.full(len(epochs), np.nan)
    for row, epoch in enumerate(epochs):
        if not batch.ok[row] or not len(epoch):
            continue
        mu = predict_mu(batch.world_R_rx[row], batch.world_t_rx[row], epoch.led_positions, k,
                        receiver.aperture_radius, luminaires=epoch.luminaires).mu
        residual = epoch.t - mu
        if np.max(np.abs(residual)) <= ROUNDING_RESIDUAL:  # explained to rounding: consistent
            statistic[row] = 0.0
            continue
        whitened = np.einsum("nij,nj->ni", normdiff_whitener(mu, epoch.snr,
                                                             receiver.noise_correlation),
                             residual)
        statistic[row] = float(np.sum(whitened**2))
    return statistic


def consistency_limits(sizes: NDArray[np.int64],
                       test: OutlierTest | None = None) -> NDArray[np.float64]:
    """The chi-square quantile ``1 - consistency_alpha`` with ``2 N - 6`` degrees of freedom
    per epoch of ``sizes`` LEDs (inf where there is no redundancy)."""
    test = test or OutlierTest()
    degrees = 2 * np.asarray(sizes) - 6
    limits = np.full(degrees.shape, np.inf)
    tested = degrees > 0
    limits[tested] = chi2.ppf(1.0 - test.consistency_alpha, degrees[tested])
    return limits


def closed_form_candidates(epoch: EpochObservation, image: NDArray[np.float64]) -> list[gtsam.Pose3]:
    """Every closed-form pose of the epoch from its normalized image points (N, 2): SQPnP's;
    for coplanar LEDs both of IPPE's; and for at most :data:`P3P_MAX_LEDS` LEDs every P3P
    solution of every three of them (:func:`p3p_candidates`)."""
    found = solve_pnp_candidates(epoch.led_positions, image, cv2.SOLVEPNP_SQPNP)
    if len(epoch) >= 4 and is_coplanar(epoch.led_positions):
        found += solve_pnp_candidates(epoch.led_positions, image, cv2.SOLVEPNP_IPPE)
    if 4 <= len(epoch) <= P3P_MAX_LEDS:
        found += p3p_candidates(epoch.led_positions, image)
    return [pose for pose in found if np.all(np.isfinite(pose.matrix()))]


def p3p_candidates(led_positions: NDArray[np.float64], image: NDArray[np.float64]
                   ) -> list[gtsam.Pose3]:
    """The P3P solutions (up to four) of every three LEDs (N, 3) with their normalized image
    points (N, 2), OpenCV's ``SOLVEPNP_P3P`` (which takes a fourth point and returns the
    first three's solutions), duplicates within :data:`SAME_CANDIDATE_TANGENT` dropped."""
    count = len(led_positions)
    found: list[gtsam.Pose3] = []
    for triple in itertools.combinations(range(count), 3):
        fourth = next(row for row in range(count) if row not in triple)
        rows = [*triple, fourth]
        for pose in solve_pnp_candidates(led_positions[rows], image[rows], cv2.SOLVEPNP_P3P):
            if not np.all(np.isfinite(pose.matrix())):
                continue
            if all(np.max(np.abs(pose.localCoordinates(other))) > SAME_CANDIDATE_TANGENT
                   for other in found):
                found.append(pose)
    return found


def normalized_image_points_of(epochs: Sequence[EpochObservation], k: NDArray[np.float64],
                               aperture_radius: float) -> NDArray[np.float64]:
    """:func:`~qada_gtsam.per_epoch.start.normalized_image_points` of every LED of
    ``epochs``, stacked, shape (sum N_i, 2): one vectorized inversion."""
    stacked = np.concatenate([epoch.t for epoch in epochs])
    return normalized_image_points(EpochObservation(np.zeros(len(stacked), np.int64),
                                                    np.zeros((len(stacked), 3)), stacked,
                                                    np.ones(len(stacked)), False), k,
                                   aperture_radius)


def gated_epoch_poses(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                      receiver: ReceiverSpec, intrinsics: Intrinsics | None = None, *,
                      solves: int = REWEIGHTED_SOLVES,
                      test: OutlierTest | None = None,
                      bias_correction: bool = True, region: bool = True) -> GatedPoses:
    """Poses and covariances of every epoch (module docstring).

    Parameters
    ----------
    epochs : sequence of EpochObservation
        In time order (the dark-rule guard scales by each LED's earlier RSS sum).
    stamps_ns : ndarray of int64, shape (K,)
    receiver : ReceiverSpec
    intrinsics : Intrinsics, optional
        Default: the receiver's.
    solves : int
        Reweighted solves after the first (:data:`REWEIGHTED_SOLVES`).
    test : OutlierTest, optional
        Its ``consistency_alpha`` (default :class:`OutlierTest()`).
    bias_correction : bool
        Remove each reported estimate's second-order bias, add the second-order covariance, and
        withhold the epochs whose bias exceeds a std (step 4 of the module docstring).
    region : bool
        Grow each covariance to the likelihood-ratio region (step 5).

    Returns
    -------
    GatedPoses
    """
    intrinsics = intrinsics or receiver.intrinsics
    k = intrinsics.model_vector()
    count = len(epochs)
    batch = estimate_poses_batched(epochs, receiver, intrinsics=intrinsics)
    used, dropped = list(epochs), 0
    sizes = np.array([len(epoch) for epoch in epochs])
    for _ in range(solves):
        reference = [_pose(batch, row) if batch.ok[row] and sizes[row] >= MIN_TESTED_LEDS
                     else None for row in range(count)]
        used, weights_mu, dropped = at_reference(epochs, stamps_ns, reference, k,
                                                 receiver.aperture_radius,
                                                 receiver.noise_correlation)
        started = np.array([pose is not None for pose in reference])
        previous = batch
        batch = estimate_poses_batched(used, receiver, intrinsics=intrinsics,
                                       initial=(previous.world_R_rx, previous.world_t_rx),
                                       weights_mu=weights_mu)
        batch = BatchedPoses(batch.world_R_rx, batch.world_t_rx, batch.ok & started,
                             batch.iterations)
        sizes = np.array([len(epoch) for epoch in used])
    reference = [_pose(batch, row) if batch.ok[row] else None for row in range(count)]
    weights_mu = [weights_mu_at(epoch, pose, k, receiver.aperture_radius)
                  for epoch, pose in zip(used, reference, strict=True)]
    final = estimate_poses_batched(used, receiver, intrinsics=intrinsics, covariances=True,
                                   initial=(batch.world_R_rx, batch.world_t_rx),
                                   weights_mu=weights_mu, max_iterations=0)
    ok = batch.ok & (sizes >= MIN_TESTED_LEDS)
    statistic = _statistics(used, batch, k, receiver)
    noise_known = np.array([epoch.noise_known for epoch in used], dtype=bool)
    limits = consistency_limits(sizes, test)
    inconsistent = ok & noise_known & ~(statistic <= limits)
    poses: list[gtsam.Pose3 | None] = [None] * count
    covariances: list[NDArray[np.float64] | None] = [None] * count
    withheld = int(np.count_nonzero(inconsistent))
    definite = np.array([row for row in np.flatnonzero(ok & ~inconsistent)
                         if _positive_definite(final.covariances[row])], dtype=np.int64)
    withheld += int(np.count_nonzero(ok & ~inconsistent)) - definite.size  # no zero-std claims
    rotations, translations = batch.world_R_rx[definite], batch.world_t_rx[definite]
    curved = 0
    if bias_correction and definite.size:
        moments = second_order_moments([used[row] for row in definite],
                                       [weights_mu[row] for row in definite],
                                       rotations, translations, receiver, k)
        straight = moments.bias_stds <= MAX_BIAS_STDS
        curved = int(np.count_nonzero(~straight))
        definite, increases = definite[straight], moments.covariance_increase[straight]
        rotations, translations = bias_removed(rotations[straight], translations[straight],
                                               moments.bias[straight])
    else:
        increases = np.zeros((definite.size, 6, 6))
    reported = final.covariances[definite] + increases
    local = dict(zip(definite.tolist(), reported, strict=True))  # the second minima's test
    if region and definite.size:
        covering = likelihood_region_covariances(
            [used[row] for row in definite], [weights_mu[row] for row in definite],
            batch.world_R_rx[definite], batch.world_t_rx[definite], final.covariances[definite],
            receiver, k, final.variance_factors[definite])
        reported = at_least(covering.covariances, reported)
        unbounded = int(np.count_nonzero(~covering.bounded))
        curved += unbounded
        definite, reported = definite[covering.bounded], reported[covering.bounded]
        rotations, translations = rotations[covering.bounded], translations[covering.bounded]
    for row, rotation, translation, covariance in zip(definite, rotations, translations,
                                                      reported, strict=True):
        poses[row] = gtsam.Pose3(gtsam.Rot3(rotation), translation)
        covariances[row] = covariance
    ambiguous = _second_minima(used, weights_mu, poses, covariances, statistic, limits,
                               noise_known, k, receiver, intrinsics, local)
    return GatedPoses(poses, covariances, withheld + curved, ambiguous, dropped, curved)


#: Smallest ratio of a reported covariance's eigenvalues to its largest (a condition number of
#: 1e12; a rank-deficient information gives about 1e-16).
MIN_EIGENVALUE_RATIO = 1e-12


def _positive_definite(covariance: NDArray[np.float64]) -> bool:
    """Whether a 6x6 covariance is finite and positive definite to round-off. A rank-deficient
    Fisher information gives a singular pseudo-inverse, whose smallest eigenvalue is zero to
    round-off (-5.6e-22 against 1.1e-5 on one 5 W epoch: Cholesky passed it, inversion failed)."""
    if not np.all(np.isfinite(covariance)):
        return False
    eigenvalues = np.linalg.eigvalsh(0.5 * (covariance + covariance.T))
    return bool(eigenvalues[0] > MIN_EIGENVALUE_RATIO * eigenvalues[-1] > 0.0)


def distinct_minimum(pose: gtsam.Pose3, information: NDArray[np.float64],
                     other: gtsam.Pose3) -> bool:
    """Whether ``other`` lies beyond ``pose``'s :data:`SECOND_MINIMUM_PROBABILITY` ellipsoid
    (``information`` its inverse covariance, tangent ``[omega, v]``) and is not the same
    minimum to the solver's tolerance (:data:`SAME_MINIMUM_TANGENT`)."""
    difference = pose.localCoordinates(other)
    return bool(difference @ information @ difference > chi2.ppf(SECOND_MINIMUM_PROBABILITY, 6)
                and np.max(np.abs(difference)) > SAME_MINIMUM_TANGENT)


def _second_minima(epochs, weights_mu, poses, covariances, statistic, limits, noise_known, k,
                   receiver: ReceiverSpec, intrinsics: Intrinsics,
                   local_covariances: dict | None = None) -> int:
    """Look for a second minimum of every reported epoch; where one is found, report the better
    of the two with a covariance covering the other (module docstring). Updates ``poses`` and
    ``covariances`` in place; the number of ambiguous epochs. Whether a minimum is another one
    is judged by ``local_covariances`` (row: the covariance of the estimate's own basin, before
    the likelihood region grew it), else by ``covariances``: the region covers the basin's
    valley, not another basin beyond a ridge (a planar flip), and grown by it the 99.9%
    ellipsoid hid such flips (seed 2027 at 1 W, 860943b: 9 epochs ambiguous, against 65)."""
    rows, starts = [], []
    reported = [row for row, pose in enumerate(poses) if pose is not None]
    if not reported:
        return 0
    images = np.split(normalized_image_points_of([epochs[row] for row in reported], k,
                                                 receiver.aperture_radius),
                      np.cumsum([len(epochs[row]) for row in reported])[:-1])
    local_covariances = local_covariances or {}
    informations = {row: np.linalg.inv(local_covariances.get(row, covariances[row]))
                    for row in reported}
    for row, image in zip(reported, images, strict=True):
        for candidate in closed_form_candidates(epochs[row], image):
            if distinct_minimum(poses[row], informations[row], candidate):
                rows.append(row)
                starts.append(candidate)
    if not rows:
        return 0
    subset = [epochs[row] for row in rows]
    others = estimate_poses_batched(
        subset, receiver, intrinsics=intrinsics, covariances=True,
        initial=(np.array([p.rotation().matrix() for p in starts]),
                 np.array([np.asarray(p.translation()) for p in starts])),
        weights_mu=[weights_mu[row] for row in rows])
    other_statistic = _statistics(subset, others, k, receiver)
    ambiguous: set[int] = set()
    for position, row in enumerate(rows):
        if not others.ok[position] or row in ambiguous:
            continue
        if noise_known[row] and not other_statistic[position] <= limits[row]:
            continue
        other = _pose(others, position)
        if not distinct_minimum(poses[row], informations[row], other):
            continue  # the same minimum
        ambiguous.add(row)
        here = (poses[row], covariances[row], local_covariances.get(row, covariances[row]),
                float(statistic[row]))
        there = (other, others.covariances[position], others.covariances[position],
                 float(other_statistic[position]))
        if there[3] < here[3]:  # report the better one
            here, there = there, here
        poses[row] = here[0]
        covariances[row] = two_minima_covariance(here[1], there[1],
                                                 here[0].localCoordinates(there[0]),
                                                 (here[3], there[3]), (here[2], there[2]))
    return len(ambiguous)


def two_minima_covariance(reported: NDArray[np.float64], other: NDArray[np.float64],
                          difference: NDArray[np.float64], costs: tuple[float, float],
                          basins: tuple[NDArray[np.float64], NDArray[np.float64]]
                          ) -> NDArray[np.float64]:
    """The second moment about the reported minimum of a pose whose posterior has two minima:
    ``p1 C1 + p2 (C2 + d d^T)``.

    Each minimum's mass is Laplace's approximation, ``exp(-cost / 2) sqrt(det B)`` with its cost
    (sum of squared whitened residuals) and its basin's covariance ``B``; ``C1`` and ``C2`` are
    the covariances reported for each. ``C1 + d d^T`` (the bound when the other minimum is as
    likely) put the error of an epoch reported at the wrong minimum at ``d^T (C + d d^T)^-1 d <
    1``, below the chi-square band, and over-covered the others.

    Parameters
    ----------
    reported, other : ndarray, shape (6, 6)
        ``C1`` and ``C2`` (tangent ``[omega, v]``).
    difference : ndarray, shape (6,)
        ``d``: the other minimum in the reported one's tangent.
    costs : tuple of float
        The two minima's costs.
    basins : tuple of ndarray (6, 6)
        The covariances of their basins for the masses.
    """
    log_mass = np.array([-0.5 * cost + 0.5 * np.linalg.slogdet(basin)[1]
                         for cost, basin in zip(costs, basins, strict=True)])
    weight = np.exp(log_mass - log_mass.max())
    weight /= weight.sum()
    return weight[0] * reported + weight[1] * (other + np.outer(difference, difference))
