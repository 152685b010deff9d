"""The fault detection and exclusion of the per-epoch estimator (``--robust``), for many epochs at
once: the one exclusion search of the code.

Every epoch is solved with the robust loss by
:func:`~qada_gtsam.per_epoch.batched_pose.estimate_poses_batched` and tested
(:mod:`~qada_gtsam.assessment.outliers`); the epochs that fail have their subsets of one LED
fewer (:func:`exclusion_subsets`) solved in one more batch, then those of two fewer. At the first
level where an epoch's subsets pass, the one with the smallest sum of ``d^2`` wins, unless
another passing subset's pose lies outside its 99.9% covariance ellipsoid.

Starts: all LEDs from the batch's planar homography, and again from the robust closed form
(RANSAC PnP) where that fails the test, whose solve then stands for the epoch's; every subset
from its own closed form, or the epoch's robust one where it has none. (Until issue 24 a retry
was kept only when it passed or had the smaller sum of ``d^2``, and subsets of more than 6 LEDs
started from the homography: on the office path with 10% reflections the search then took
different exclusions from the sequential one it replaced on 1-3 of 100 epochs, from different
starts. Until issue 25 that sequential search, on one GTSAM graph per subset, ran beside this
one; :mod:`~qada_gtsam.per_epoch.reference_graph` keeps its solve as the tests' reference.)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

import gtsam
import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from qada_gtsam.assessment.outliers import OutlierTest, scale_unknown_noise
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.normdiff import Robust, Weighting
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.spot_model import spot_from_differences
from qada_gtsam.per_epoch.batched_pose import estimate_poses_batched
from qada_gtsam.per_epoch.result import (
    AMBIGUOUS,
    AMBIGUOUS_SUBSETS,
    INCONSISTENT,
    MIN_LEDS_FOR_POSE,
    UNVERIFIABLE,
    PoseEstimate,
    failed_estimate,
)
from qada_gtsam.per_epoch.start import initial_pose

#: The per-epoch estimator's relative tolerance (that of the GTSAM graph's
#: :func:`~qada_gtsam.graphs.solver.levenberg_marquardt`, the reference's).
SOLVER_RELATIVE_TOLERANCE = 1e-12
#: Probability of the covariance ellipsoid outside which two passing subsets disagree.
DISAGREEMENT_PROBABILITY = 0.999
#: Subsets of at most this many LEDs are all tried at an exclusion level (beyond: pruned): among
#: 4 or 5 LEDs an outlier can fit a wrong pose.
EXHAUSTIVE_LEDS = 5
#: Beyond :data:`EXHAUSTIVE_LEDS`, the LEDs tried for exclusion at a level: those with the
#: largest ``d^2`` in the best subset so far.
EXCLUSION_CANDIDATES = 3


def exclusion_subsets(leds: int, excluded_count: int, best_rows: NDArray[np.int64],
                      best_distances: NDArray[np.float64]) -> list[NDArray[np.int64]]:
    """The subsets (rows of the epoch's ``leds`` LEDs) tried at one exclusion level.

    Every subset leaving out ``excluded_count`` LEDs when they keep at most
    :data:`EXHAUSTIVE_LEDS`; beyond, the best subset so far (``best_rows``, with its LEDs' ``d^2``
    in ``best_distances``) without one of its :data:`EXCLUSION_CANDIDATES` LEDs of largest
    ``d^2``. Under the robust loss a reflection among many LEDs keeps one of the largest
    ``d^2``, so 3 subsets are solved where 25 were (25 LEDs; ROBUSTNESS.md has what this changed);
    among few LEDs an outlier can pull a clean LED's ``d^2`` above its own, and every subset is
    tried.
    """
    if leds - excluded_count <= EXHAUSTIVE_LEDS:
        everything = np.arange(leds)
        return [np.delete(everything, list(drop)) for drop in combinations(everything,
                                                                           excluded_count)]
    largest = np.argsort(best_distances)[::-1][:EXCLUSION_CANDIDATES]
    return [np.delete(best_rows, drop) for drop in largest]


@dataclass(frozen=True)
class _Trials:
    """Solves of subsets: ``epoch`` (T,) the epoch each belongs to, ``rows`` its rows in it."""

    epoch: NDArray[np.int64]
    rows: list[NDArray[np.int64]]
    world_R_rx: NDArray[np.float64]
    world_t_rx: NDArray[np.float64]
    covariances: NDArray[np.float64]
    distances: NDArray[np.float64]  # (T, N) d^2, NaN on padding
    passes: NDArray[np.bool_]
    converged: NDArray[np.bool_]
    costs: NDArray[np.float64]
    steps: NDArray[np.int64]
    variance_factors: NDArray[np.float64]
    saturated: NDArray[np.int64]
    reasons: list[str]

    @property
    def statistic(self) -> NDArray[np.float64]:
        return np.nansum(self.distances, axis=1)


def _solve(epochs: Sequence[EpochObservation], owners: NDArray[np.int64],
           rows: list[NDArray[np.int64]], receiver: ReceiverSpec, intrinsics: Intrinsics | None,
           weighting: Weighting, robust: Robust, test: OutlierTest, initial=None,
           fallback: dict[int, gtsam.Pose3] | None = None, max_iterations: int = 50) -> _Trials:
    """Solve the subsets ``rows`` of the epochs ``owners``: from ``initial`` (rotations, positions),
    or with ``fallback`` (epoch -> its robust start) each from its own closed form (the epoch's
    start where it has none), else from the batch's."""
    subsets = [epochs[owner] if len(subset_rows) == len(epochs[owner])
               else epochs[owner].subset(subset_rows)
               for owner, subset_rows in zip(owners, rows, strict=True)]
    if fallback is not None:
        k = (intrinsics or receiver.intrinsics).model_vector()
        # the image points of eq. 29, elementwise: batched over every subset at once
        flat = np.concatenate([subset.t for subset in subsets])
        image = np.split((k[:2] - spot_from_differences(flat, k, receiver.aperture_radius))
                         / k[2], np.cumsum([len(subset) for subset in subsets])[:-1])
        starts = [initial_pose(subset, k, receiver.aperture_radius, image=points)[0]
                  or fallback[int(owner)]
                  for subset, owner, points in zip(subsets, owners, image, strict=True)]
        initial = (np.array([start.rotation().matrix() for start in starts]),
                   np.array([np.asarray(start.translation()) for start in starts]))
    batch = estimate_poses_batched(subsets, receiver, intrinsics=intrinsics, weighting=weighting,
                                   robust=robust, covariances=True, initial=initial,
                                   relative_tolerance=SOLVER_RELATIVE_TOLERANCE,
                                   max_iterations=max_iterations)
    known = np.array([subset.noise_known for subset in subsets], dtype=bool)
    distances = scale_unknown_noise(batch.squared_distances, known)
    passes = batch.ok & test.passes(distances, known)
    return _Trials(owners, rows, batch.world_R_rx, batch.world_t_rx, batch.covariances,
                   distances, passes, batch.ok, batch.costs, batch.steps, batch.variance_factors,
                   batch.saturated, list(batch.reasons))


def _all_leds(solve, epochs, solved: NDArray[np.int64], sizes: NDArray[np.int64],
              receiver: ReceiverSpec, intrinsics: Intrinsics | None
              ) -> tuple[_Trials, dict[int, str], dict[int, gtsam.Pose3]]:
    """Every epoch's LEDs solved with the loss; those that fail the test from the batch's start
    solved again from the robust closed form (RANSAC PnP), and that solve kept: an outlier can
    pull the homography of all LEDs into a basin the loss does not leave. An epoch that fails
    and has no robust closed form is given up (its subsets of 4 LEDs were seen to fit a wrong
    pose 1.7 m off): epoch -> why, in the second return; the third holds the robust starts
    (epoch -> pose) of the epochs solved again."""
    everything = solve(solved, [np.arange(sizes[i]) for i in solved])
    again = np.flatnonzero(~everything.passes & (sizes[solved] > MIN_LEDS_FOR_POSE))
    k = (intrinsics or receiver.intrinsics).model_vector()
    starts = [initial_pose(epochs[solved[i]], k, receiver.aperture_radius, robust=True)
              for i in again]
    given_up = {int(solved[i]): f"initialization failed: {reason}"
                for i, (start, reason) in zip(again, starts, strict=True) if start is None}
    kept = [(i, start) for i, (start, _) in zip(again, starts, strict=True) if start is not None]
    robust_starts = {int(solved[i]): start for i, start in kept}
    if not kept:
        return everything, given_up, robust_starts
    again = np.array([i for i, _ in kept], dtype=np.int64)
    retry = solve(solved[again], [everything.rows[i] for i in again],
                  (np.array([start.rotation().matrix() for _, start in kept]),
                   np.array([start.translation() for _, start in kept])))
    for name in ("world_R_rx", "world_t_rx", "covariances", "passes", "converged", "costs",
                 "steps", "variance_factors", "saturated"):
        getattr(everything, name)[again] = getattr(retry, name)
    for position, index in enumerate(again):
        everything.reasons[index] = retry.reasons[position]
    width = retry.distances.shape[1]
    everything.distances[again, :width] = retry.distances
    everything.distances[again, width:] = np.nan
    return everything, given_up, robust_starts


def _disagree(trials: _Trials, best: int, others: NDArray[np.int64]) -> bool:
    """Whether a passing subset's pose lies beyond the ellipsoid of the best's covariance."""
    limit = chi2.ppf(DISAGREEMENT_PROBABILITY, 6)
    for other in others:
        if other == best:
            continue
        # GTSAM's Pose3.localCoordinates: [Log(R_b^T R_o), R_b^T (t_o - t_b)] (its chart)
        best_R = trials.world_R_rx[best]
        difference = gtsam.Pose3(gtsam.Rot3(best_R), trials.world_t_rx[best]).localCoordinates(
            gtsam.Pose3(gtsam.Rot3(trials.world_R_rx[other]), trials.world_t_rx[other]))
        if difference @ np.linalg.lstsq(trials.covariances[best], difference, rcond=None)[0] > limit:
            return True
    return False


def estimate_poses_robust(epochs: Sequence[EpochObservation], receiver: ReceiverSpec, *,
                          intrinsics: Intrinsics | None = None,
                          weighting: Weighting | str = Weighting.SIGMA,
                          robust: Robust | str = Robust.HUBER,
                          outlier_test: OutlierTest | None = None,
                          max_iterations: int = 50) -> list[PoseEstimate]:
    """The robust per-epoch estimate of every epoch (module docstring).

    Parameters
    ----------
    epochs : sequence of EpochObservation
        Point sources (no luminaire radii).
    receiver : ReceiverSpec
    intrinsics : Intrinsics, optional
    weighting : {"sigma", "unweighted"}
    robust : {"huber", "cauchy"}
    outlier_test : OutlierTest, optional
    max_iterations : int
        Accepted steps of each solve.

    Returns
    -------
    list of PoseEstimate
        One per epoch: the chosen subset's pose, covariance, cost and accepted steps, the
        flags and the excluded LEDs; ``initializer`` is ``"batched"``.
    """
    robust, weighting = Robust(robust), Weighting(weighting)
    if robust is Robust.NONE:
        raise ValueError("estimate_poses_robust needs a robust loss (huber or cauchy)")
    test = outlier_test or OutlierTest()
    sizes = np.array([len(epoch) for epoch in epochs], dtype=np.int64)
    solved = np.flatnonzero(sizes >= MIN_LEDS_FOR_POSE)

    def solve(owners, rows, initial=None, fallback=None):
        return _solve(epochs, owners, rows, receiver, intrinsics, weighting, robust, test,
                      initial, fallback, max_iterations)

    everything, given_up, robust_starts = _all_leds(solve, epochs, solved, sizes, receiver,
                                                    intrinsics)
    chosen: dict[int, tuple[_Trials, int]] = {}  # epoch -> (its trials, the chosen one)
    first = {int(epoch): (everything, trial) for trial, epoch in enumerate(solved)}
    flags = {int(epoch): UNVERIFIABLE for epoch in solved if sizes[epoch] == MIN_LEDS_FOR_POSE}
    best = dict(first)
    for trial, epoch in enumerate(solved):
        if everything.passes[trial] and epoch not in flags:
            chosen[int(epoch)] = (everything, trial)
    for excluded_count in range(1, test.max_excluded + 1):
        searching = [epoch for epoch in best if epoch not in chosen and epoch not in flags
                     and epoch not in given_up and sizes[epoch] - excluded_count >= 4]
        if not searching:
            break
        owners, rows = [], []
        for epoch in searching:
            trials, index = best[epoch]
            for subset in exclusion_subsets(int(sizes[epoch]), excluded_count,
                                            trials.rows[index],
                                            trials.distances[index][:len(trials.rows[index])]):
                owners.append(epoch)
                rows.append(subset)
        level = solve(np.array(owners, dtype=np.int64), rows, fallback=robust_starts)
        statistic = level.statistic
        for epoch in searching:
            mine = np.flatnonzero(level.epoch == epoch)
            passing = mine[level.passes[mine]]
            pool = passing if passing.size else mine
            winner = int(pool[np.argmin(statistic[pool])])
            best[epoch] = (level, winner)
            if passing.size:
                chosen[epoch] = (level, winner)
                if _disagree(level, winner, passing):
                    flags[epoch] = AMBIGUOUS_SUBSETS
    results = [failed_estimate(f"{size} usable LED(s); a pose needs at least "
                               f"{MIN_LEDS_FOR_POSE}", int(size)) for size in sizes]
    for epoch in (int(e) for e in solved):
        if epoch in given_up:
            results[epoch] = failed_estimate(given_up[epoch], int(sizes[epoch]))
            continue
        flag = flags.get(epoch, "")
        trials, index = chosen.get(epoch, first[epoch])
        if epoch not in chosen and not flag:
            flag = INCONSISTENT
        rows = trials.rows[index]
        excluded = (tuple(int(i) for i in np.delete(epochs[epoch].led_ids, rows))
                    if len(rows) < sizes[epoch] and flag != AMBIGUOUS_SUBSETS else ())
        if len(rows) == MIN_LEDS_FOR_POSE and not flag:
            flag = AMBIGUOUS
        pose = gtsam.Pose3(gtsam.Rot3(trials.world_R_rx[index]),
                           trials.world_t_rx[index])
        results[epoch] = PoseEstimate(pose, trials.covariances[index], int(trials.steps[index]),
                                      float(trials.costs[index]), bool(trials.converged[index]),
                                      trials.reasons[index], len(rows),
                                      float(trials.variance_factors[index]), "batched",
                                      int(trials.saturated[index]), excluded, flag)
    return results
