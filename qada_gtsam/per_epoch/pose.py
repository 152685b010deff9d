"""Pose of one epoch with known intrinsics (paper section 3.3, eq. 37) on SE(3) with GTSAM."""

from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import combinations
from typing import NamedTuple

import gtsam
import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from qada_gtsam.assessment.covariance import estimator_covariance
from qada_gtsam.assessment.outliers import OutlierTest, led_distances
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.normdiff import NormDiffModel, Robust, Weighting, pose_factor
from qada_gtsam.graphs.rss_graph import (
    Measurement,
    RssSettings,
    RssVariables,
    noise_std_estimate,
    solve_rss_graph,
)
from qada_gtsam.graphs.solver import levenberg_marquardt
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.per_epoch.start import initial_pose

POSE_KEY = gtsam.symbol("x", 0)
MIN_LEDS_FOR_POSE = 3
#: The flag of an estimate that failed the consistency check.
INCONSISTENT = "flagged inconsistent: no subset of the LEDs passes the outlier test"
#: Subsets of at most this many LEDs are all tried at an exclusion level (beyond: pruned): among
#: 4 or 5 LEDs an outlier can fit a wrong pose.
EXHAUSTIVE_LEDS = 5
#: Beyond :data:`EXHAUSTIVE_LEDS`, the LEDs tried for exclusion at a level: those with the
#: largest ``d^2`` in the best subset so far.
EXCLUSION_CANDIDATES = 3
#: The flag of a closed-form start from 3 LEDs: P3P has up to four exact solutions.
AMBIGUOUS = ("flagged ambiguous: up to four poses explain 3 LEDs exactly (P3P); "
             "give an initial pose (a tracker) or more LEDs")
#: The flag of a robust estimate where two subsets of the LEDs pass the outlier test with poses
#: that disagree (an outlier among 4 or 5 LEDs can fit a wrong pose).
AMBIGUOUS_SUBSETS = "flagged ambiguous: two subsets of the LEDs pass the outlier test with different poses"
#: The flag of a robust estimate without redundancy (3 LEDs fit any pose exactly).
UNVERIFIABLE = "flagged unverifiable: 3 LEDs leave no redundancy for the outlier test"


@dataclass(frozen=True)
class PoseEstimate:
    """Result of :func:`estimate_pose`.

    Attributes
    ----------
    world_T_rx : gtsam.Pose3 or None
        The estimate (``None`` when it failed before solving).
    covariance : ndarray, shape (6, 6), or None
        In GTSAM's tangent ``[omega (rad), v (m)]`` at the estimate.
    iterations : int
    final_cost : float
        ``0.5 * sum of squared whitened residuals``.
    converged : bool
    reason : str
        Why it stopped or failed.
    leds_used : int
    variance_factor : float
        A-posteriori variance factor applied to ``covariance`` (1 when the noise level is known).
    initializer : str
        Where the initial pose came from.
    saturated_leds : int
        LEDs whose predicted spot leaves ``|s_j| < l`` at the estimate (their ``mu`` saturates and
        they no longer inform the pose; typically observations at the edge pushed out by noise).
    excluded_led_ids : tuple of int
        LEDs the outlier test removed (robust estimation only).
    flag : str
        Why a converged estimate is still not a good pose (empty when it is): 3 LEDs and a
        closed-form start (:data:`AMBIGUOUS`), or, with a robust loss, no subset of the LEDs
        passed the outlier test (:data:`INCONSISTENT`, :mod:`~qada_gtsam.assessment.outliers`).
    """

    world_T_rx: gtsam.Pose3 | None
    covariance: NDArray[np.float64] | None
    iterations: int
    final_cost: float
    converged: bool
    reason: str
    leds_used: int
    variance_factor: float = 1.0
    initializer: str = ""
    saturated_leds: int = 0
    excluded_led_ids: tuple[int, ...] = ()
    flag: str = ""

    @property
    def ok(self) -> bool:
        """A converged estimate that no check flagged."""
        return self.converged and self.world_T_rx is not None and not self.flag

    @property
    def status(self) -> str:
        """``ok``, or why not: the flag, or the solver's reason."""
        return "ok" if self.ok else (self.flag or self.reason)

    def to_dict(self) -> dict:
        """Plain data for JSON/YAML (pose as translation and quaternion ``[x, y, z, w]``)."""
        pose = None
        if self.world_T_rx is not None:
            q = self.world_T_rx.rotation().toQuaternion()
            pose = {"translation_m": [float(v) for v in self.world_T_rx.translation()],
                    "quaternion_xyzw": [q.x(), q.y(), q.z(), q.w()]}
        return {"pose": pose,
                "covariance": None if self.covariance is None else self.covariance.tolist(),
                "iterations": self.iterations, "final_cost": self.final_cost,
                "converged": self.converged, "reason": self.reason, "leds_used": self.leds_used,
                "variance_factor": self.variance_factor, "initializer": self.initializer,
                "saturated_leds": self.saturated_leds,
                "excluded_led_ids": list(self.excluded_led_ids), "flag": self.flag}


def _failure(reason: str, leds: int) -> PoseEstimate:
    return PoseEstimate(None, None, 0, float("nan"), False, reason, leds)


def estimate_pose(epoch: EpochObservation, receiver: ReceiverSpec, *,
                  intrinsics: Intrinsics | None = None,
                  weighting: Weighting | str = Weighting.SIGMA,
                  robust: Robust | str = Robust.NONE,
                  outlier_test: OutlierTest | None = None,
                  initial: gtsam.Pose3 | None = None, max_iterations: int = 50,
                  measurement: Measurement | str = Measurement.NORMDIFF,
                  rss: RssSettings | None = None, led_map: LedMap | None = None) -> PoseEstimate:
    """Estimate ``world_T_rx`` of one epoch from its normalized differences, or its raw RSS.

    Parameters
    ----------
    epoch : EpochObservation
        Usable LEDs of the epoch.
    receiver : ReceiverSpec
        Aperture radius and noise correlation; its intrinsics unless ``intrinsics`` is given.
    intrinsics : Intrinsics, optional
        Known (calibrated, exact or design) intrinsics.
    weighting : {"sigma", "unweighted"}
        ``sigma`` whitens each LED by eq. 20; ``unweighted`` is the paper's least squares.
    robust : {"none", "huber", "cauchy"}
        Per-LED robust loss; with one, the outlier test and the consistency check run too
        (:mod:`~qada_gtsam.assessment.outliers`).
    outlier_test : OutlierTest, optional
        Its probabilities (default :class:`OutlierTest()`); used only with ``robust``.
    initial : gtsam.Pose3, optional
        Initial pose; default: the closed-form solution of :func:`initial_pose`.
    max_iterations : int
    measurement : {"normdiff", "rss"}
        ``rss`` refines the normalized-difference estimate (after any outlier exclusion) with the
        RSS factor and one gain variable per LED (free, or with ``rss.gain_prior`` around the
        map's); one epoch alone leaves each LED's RSS sum to its gain, so without a prior the gain
        is the third difference's only gain over the normalized differences.
    rss : RssSettings, optional
    led_map : LedMap, optional
        For a gain prior.

    Returns
    -------
    PoseEstimate
        Never raises for estimation failures: ``converged`` is False and ``reason`` says why, or
        ``flag`` says why a converged estimate is not a good pose.
    """
    k = (intrinsics or receiver.intrinsics).model_vector()
    if len(epoch) < MIN_LEDS_FOR_POSE:
        return _failure(f"{len(epoch)} usable LED(s); a pose needs at least {MIN_LEDS_FOR_POSE}",
                        len(epoch))
    robust = Robust(robust)
    source = "given"
    if initial is None:
        initial, source = initial_pose(epoch, k, receiver.aperture_radius,
                                       robust=robust is not Robust.NONE)
        if initial is None:
            return _failure(f"initialization failed: {source}", len(epoch))
    solve = _Solve(receiver, k, Weighting(weighting), robust, max_iterations)
    if robust is Robust.NONE:
        graph, report, prediction = solve(epoch, initial)
        excluded, flag = (), ""
    else:
        graph, report, prediction, epoch, excluded, flag = _exclude_outliers(
            solve, epoch, initial, outlier_test or OutlierTest())
    if source != "given" and len(epoch) == MIN_LEDS_FOR_POSE:
        flag = flag or AMBIGUOUS
    pose = report.values.atPose3(POSE_KEY)
    converged, reason = report.converged, report.reason
    if np.any(prediction.p_rx[:, 2] <= 0):
        converged, reason = False, "diverged: an LED is behind the receiver at the estimate"
    saturated = int(np.count_nonzero(np.any(np.abs(prediction.spots) >= receiver.aperture_radius,
                                            axis=1)))
    covariance, factor = _pose_covariance(graph, report.values, solve.model(epoch), prediction.mu)
    estimate = PoseEstimate(pose, covariance, report.iterations, report.final_cost, converged,
                            reason, len(epoch), factor, source, saturated, excluded, flag)
    if Measurement(measurement) is Measurement.NORMDIFF or not converged:
        return estimate
    noise_std = noise_std_estimate([epoch], estimate.variance_factor)
    return _refine_with_rss(estimate, epoch if noise_std is None else epoch.with_noise_std(noise_std),
                            receiver, k, RssVariables(rss or RssSettings(), receiver,
                                                      led_map=led_map), max_iterations)


def _refine_with_rss(start: PoseEstimate, epoch: EpochObservation, receiver: ReceiverSpec,
                     k: NDArray[np.float64], variables: RssVariables,
                     max_iterations: int) -> PoseEstimate:
    """The RSS estimate of one epoch from the normalized-difference one (its pose, LEDs, flags)."""
    graph = gtsam.NonlinearFactorGraph()
    graph.add(variables.factor(epoch, POSE_KEY, intrinsics=k))
    values = gtsam.Values()
    values.insert(POSE_KEY, start.world_T_rx)
    solution = solve_rss_graph(variables, graph, values, [epoch], [start.world_T_rx], k,
                               max_iterations)
    report, factor, marginals = solution.report, solution.variance_factor, solution.marginals
    covariance = None if marginals is None else factor * marginals.marginalCovariance(POSE_KEY)
    pose = report.values.atPose3(POSE_KEY)
    converged, reason = report.converged, report.reason
    p_rx = pose.transformTo(epoch.led_positions.T).T
    if np.any(p_rx[:, 2] <= 0):
        converged, reason = False, "diverged: an LED is behind the receiver at the estimate"
    return replace(start, world_T_rx=pose, covariance=covariance,
                   iterations=start.iterations + report.iterations,
                   final_cost=report.final_cost, converged=converged, reason=reason,
                   variance_factor=factor)


def tracking_start(epoch: EpochObservation, receiver: ReceiverSpec, k: NDArray[np.float64],
                   robust: Robust | str = Robust.NONE) -> gtsam.Pose3 | None:
    """A pose to start a tracker or smoother from at one epoch, or ``None``.

    Without ``robust`` the closed-form pose (:func:`initial_pose`); with it, the robust per-epoch
    estimate when it is a good pose (outliers excluded, not flagged): a closed form pulled by a
    reflection can start a smoother in a wrong basin that its robust loss then cannot leave.
    None for 3 LEDs: P3P may pick a wrong root (:data:`AMBIGUOUS`), and a smoother started there
    stayed there (30% of the LEDs dark on the office circle at 1 W: 31.8 cm RMSE against the
    online trackers' 8.3 cm, which start from their prediction).
    """
    if len(epoch) <= MIN_LEDS_FOR_POSE:
        return None
    if Robust(robust) is Robust.NONE:
        return initial_pose(epoch, k, receiver.aperture_radius)[0]
    result = estimate_pose(epoch, receiver, intrinsics=Intrinsics.from_vector(k), robust=robust)
    return result.world_T_rx if result.ok else None


@dataclass(frozen=True)
class _Solve:
    """One Levenberg-Marquardt solve of an epoch's pose factor from an initial pose."""

    receiver: ReceiverSpec
    k: NDArray[np.float64]
    weighting: Weighting
    robust: Robust
    max_iterations: int

    def model(self, epoch: EpochObservation) -> NormDiffModel:
        return NormDiffModel(epoch, self.receiver.aperture_radius,
                             self.receiver.noise_correlation, self.weighting, self.robust)

    def __call__(self, epoch: EpochObservation, initial: gtsam.Pose3):
        graph = gtsam.NonlinearFactorGraph()
        graph.add(pose_factor(POSE_KEY, self.model(epoch), self.k))
        values = gtsam.Values()
        values.insert(POSE_KEY, initial)
        report = levenberg_marquardt(graph, values, max_iterations=self.max_iterations)
        pose = report.values.atPose3(POSE_KEY)
        prediction = predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()),
                                epoch.led_positions, self.k, self.receiver.aperture_radius,
                                luminaires=epoch.luminaires)
        return graph, report, prediction


class _Attempt(NamedTuple):
    """One subset's solve and whether it passes the outlier test."""

    passes: bool
    statistic: float  # sum of d^2
    rows: NDArray[np.int64]  # the subset's rows in the epoch
    distances: NDArray[np.float64]  # d^2 of those rows
    solved: tuple  # (graph, report, prediction, subset epoch)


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


def _exclude_outliers(solve: _Solve, epoch: EpochObservation, initial: gtsam.Pose3,
                      test: OutlierTest):
    """Fault detection and exclusion (:mod:`~qada_gtsam.assessment.outliers`).

    All LEDs are solved from ``initial``; while they fail the test (and 4 LEDs would remain, up to
    ``test.max_excluded`` LEDs), subsets leaving out one more LED are solved, each from its own
    closed-form pose (the start of all LEDs may carry the outliers' pull): every such subset when
    they keep at most :data:`EXHAUSTIVE_LEDS` LEDs, else the best subset so far without one
    of its :data:`EXCLUSION_CANDIDATES` LEDs of largest ``d^2`` (:func:`exclusion_subsets`). At
    the first level where some pass, the one with the smallest sum of ``d^2`` wins, unless another
    passing subset's pose disagrees with it (:data:`AMBIGUOUS_SUBSETS`).

    Returns
    -------
    graph, report, prediction, epoch
        The solve of the chosen subset (of all LEDs when none passes).
    excluded : tuple of int
        LED ids left out.
    flag : str
        Empty, :data:`INCONSISTENT`, :data:`AMBIGUOUS_SUBSETS` or :data:`UNVERIFIABLE`.
    """
    def attempt(rows: NDArray[np.int64]) -> _Attempt:
        subset = epoch.subset(rows)
        start = initial
        if len(rows) < len(epoch):  # without the suspects, the subset's own closed form
            start = initial_pose(subset, solve.k, solve.receiver.aperture_radius)[0] or initial
        graph, report, prediction = solve(subset, start)
        distances = led_distances(subset, prediction.mu, solve.receiver.noise_correlation)
        passes = report.converged and bool(test.passes(distances[None], subset.noise_known)[0])
        return _Attempt(passes, float(distances.sum()), rows, distances,
                        (graph, report, prediction, subset))

    everything = attempt(np.arange(len(epoch)))
    if len(epoch) == MIN_LEDS_FOR_POSE:  # nothing to test
        return (*everything.solved, (), UNVERIFIABLE)
    best, passing = everything, []
    for excluded_count in range(1, test.max_excluded + 1):
        if best.passes or len(epoch) - excluded_count < 4:
            break
        trials = [attempt(subset) for subset in exclusion_subsets(len(epoch), excluded_count,
                                                                  best.rows, best.distances)]
        passing = [trial for trial in trials if trial.passes]
        best = min(passing or trials, key=lambda trial: trial.statistic)
    if not best.passes:
        return (*everything.solved, (), INCONSISTENT)
    if _disagree(best, passing, solve):
        return (*best.solved, (), AMBIGUOUS_SUBSETS)
    left_out = np.setdiff1d(np.arange(len(epoch)), best.rows)
    return (*best.solved, tuple(int(led_id) for led_id in epoch.led_ids[left_out]), "")


def _disagree(best: _Attempt, passing: list[_Attempt], solve: _Solve) -> bool:
    """Whether another passing subset's pose lies beyond the 99.9% ellipsoid of the best's."""
    if len(passing) < 2:
        return False
    graph, report, prediction, subset = best.solved
    covariance, _ = _pose_covariance(graph, report.values, solve.model(subset), prediction.mu)
    pose = report.values.atPose3(POSE_KEY)
    limit = chi2.ppf(0.999, 6)
    for other in passing:
        if other is not best:
            difference = pose.localCoordinates(other.solved[1].values.atPose3(POSE_KEY))
            if difference @ np.linalg.solve(covariance, difference) > limit:
                return True
    return False


def _pose_covariance(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                     model: NormDiffModel, mu: NDArray[np.float64]
                     ) -> tuple[NDArray[np.float64], float]:
    """Covariance of the pose estimate for the factor's weighting and the variance factor."""
    jacobian, _ = graph.linearize(values).jacobian()
    covariance, factor, _ = estimator_covariance(jacobian, [model], [mu])
    return covariance, factor
