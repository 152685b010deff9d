"""The per-epoch estimator (paper section 3.3, eq. 37): every epoch's pose from its own LEDs, with
known receiver parameters, in numpy batches; a single epoch is a batch of one.

:func:`estimate_poses` is the one entry: the batched Levenberg-Marquardt
(:func:`~qada_gtsam.per_epoch.batched_pose.estimate_poses_batched`) from each epoch's closed-form
start, and with a robust loss the fault detection and exclusion
(:func:`~qada_gtsam.per_epoch.exclusion.estimate_poses_robust`). ``measurement="rss"`` then
refines each converged estimate with the raw RSS and a gain per LED on a one-pose GTSAM graph
(:func:`~qada_gtsam.graphs.rss_graph.solve_rss_graph`). :func:`tracking_start` and
:func:`tracking_starts` give the trackers and smoothers their start poses.

The GTSAM graph of one epoch (:func:`~qada_gtsam.per_epoch.reference_graph.reference_pose_graph`)
is the reference the tests hold this estimator against: the same cost, weighting and measurement
function, and the same damping rules, reached to 1e-5 (rad, m) or better from the same start.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.outliers import OutlierTest
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.normdiff import Robust, Weighting
from qada_gtsam.graphs.rss_graph import (
    Measurement,
    RssSettings,
    RssVariables,
    noise_std_estimate,
    solve_rss_graph,
)
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.per_epoch.batched_pose import estimate_poses_batched
from qada_gtsam.per_epoch.exclusion import SOLVER_RELATIVE_TOLERANCE, estimate_poses_robust
from qada_gtsam.per_epoch.result import (
    AMBIGUOUS,
    MIN_LEDS_FOR_POSE,
    PoseEstimate,
    failed_estimate,
)
from qada_gtsam.per_epoch.start import initial_pose

#: Every epoch starts from its own closed form (SQPnP, IPPE for coplanar LEDs), as the reference
#: graph does: the batched homography serves the bulk solves (the smoother's starts, the epoch
#: gate), where its speed matters and a second start is not needed.
CLOSED_FORM_FOR_EVERY_EPOCH = np.iinfo(np.int64).max
POSE_KEY = gtsam.symbol("x", 0)


def estimate_poses(epochs: Sequence[EpochObservation], receiver: ReceiverSpec, *,
                   intrinsics: Intrinsics | None = None,
                   weighting: Weighting | str = Weighting.SIGMA,
                   robust: Robust | str = Robust.NONE,
                   outlier_test: OutlierTest | None = None,
                   initial: Sequence[gtsam.Pose3] | None = None, max_iterations: int = 50,
                   measurement: Measurement | str = Measurement.NORMDIFF,
                   rss: RssSettings | None = None,
                   led_map: LedMap | None = None) -> list[PoseEstimate]:
    """Estimate ``world_T_rx`` of every epoch from its normalized differences, or its raw RSS.

    Parameters
    ----------
    epochs : sequence of EpochObservation
        Usable LEDs of each epoch (extended luminaires as the factors model them).
    receiver : ReceiverSpec
        Aperture radius and noise correlation; its parameters unless ``intrinsics`` is given.
    intrinsics : Intrinsics, optional
        Known (calibrated, exact or design) parameters.
    weighting : {"sigma", "unweighted"}
        ``sigma`` whitens each LED by eq. 20; ``unweighted`` is the paper's least squares (its
        covariance the sandwich).
    robust : {"none", "huber", "cauchy"}
        Per-LED robust loss; with one, the outlier test and the exclusion search run too
        (:mod:`~qada_gtsam.per_epoch.exclusion`).
    outlier_test : OutlierTest, optional
        Its probabilities (default :class:`OutlierTest()`); used only with ``robust``.
    initial : sequence of gtsam.Pose3, optional
        One initial pose per epoch (a tracker's prediction; without ``robust``); default: each
        epoch's closed-form solution (:func:`~qada_gtsam.per_epoch.start.initial_pose`).
    max_iterations : int
        Accepted steps per epoch.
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
    list of PoseEstimate
        One per epoch. Never raises for estimation failures: ``converged`` is False and
        ``reason`` says why, or ``flag`` says why a converged estimate is not a good pose
        (3 LEDs from a closed-form start: :data:`~qada_gtsam.per_epoch.result.AMBIGUOUS`).
    """
    robust, weighting = Robust(robust), Weighting(weighting)
    if robust is not Robust.NONE:
        if initial is not None:
            raise ValueError("the robust estimate starts from each epoch's robust closed form: "
                             "give an initial pose without a robust loss")
        results = estimate_poses_robust(epochs, receiver, intrinsics=intrinsics,
                                        weighting=weighting, robust=robust,
                                        outlier_test=outlier_test, max_iterations=max_iterations)
    else:
        results = _plain_estimates(epochs, receiver, intrinsics, weighting, initial,
                                   max_iterations)
    if Measurement(measurement) is Measurement.NORMDIFF:
        return results
    k = (intrinsics or receiver.intrinsics).model_vector()
    variables = RssVariables(rss or RssSettings(), receiver, led_map=led_map)
    refined = []
    for epoch, estimate in zip(epochs, results, strict=True):
        if not estimate.converged:
            refined.append(estimate)
            continue
        if estimate.excluded_led_ids:  # the RSS refines the LEDs the exclusion kept
            epoch = epoch.subset(np.flatnonzero(~np.isin(epoch.led_ids,
                                                         estimate.excluded_led_ids)))
        noise_std = noise_std_estimate([epoch], estimate.variance_factor)
        refined.append(_refine_with_rss(
            estimate, epoch if noise_std is None else epoch.with_noise_std(noise_std),
            receiver, k, variables, max_iterations))
    return refined


def estimate_pose(epoch: EpochObservation, receiver: ReceiverSpec, *,
                  initial: gtsam.Pose3 | None = None, **options) -> PoseEstimate:
    """One epoch's estimate: :func:`estimate_poses` of a batch of one (its ``options``)."""
    return estimate_poses([epoch], receiver, initial=None if initial is None else [initial],
                          **options)[0]


def _plain_estimates(epochs: Sequence[EpochObservation], receiver: ReceiverSpec,
                     intrinsics: Intrinsics | None, weighting: Weighting,
                     initial: Sequence[gtsam.Pose3] | None,
                     max_iterations: int) -> list[PoseEstimate]:
    """:func:`estimate_poses` without a robust loss, from the batch."""
    starts = None
    if initial is not None:
        if len(initial) != len(epochs):
            raise ValueError(f"{len(epochs)} epochs but {len(initial)} initial poses")
        starts = (np.array([pose.rotation().matrix() for pose in initial]).reshape(-1, 3, 3),
                  np.array([np.asarray(pose.translation()) for pose in initial]).reshape(-1, 3))
    batch = estimate_poses_batched(epochs, receiver, intrinsics=intrinsics, weighting=weighting,
                                   covariances=True, initial=starts,
                                   closed_form_below=CLOSED_FORM_FOR_EVERY_EPOCH,
                                   max_iterations=max_iterations,
                                   relative_tolerance=SOLVER_RELATIVE_TOLERANCE)
    results = []
    for row, epoch in enumerate(epochs):
        reason = batch.reasons[row]
        if not batch.initializers[row]:  # never started: no pose
            results.append(failed_estimate(reason, len(epoch)))
            continue
        source = batch.initializers[row]
        flag = AMBIGUOUS if source != "given" and len(epoch) == MIN_LEDS_FOR_POSE else ""
        results.append(PoseEstimate(
            gtsam.Pose3(gtsam.Rot3(batch.world_R_rx[row]), batch.world_t_rx[row]),
            batch.covariances[row], int(batch.steps[row]), float(batch.costs[row]),
            bool(batch.ok[row]), reason, len(epoch), float(batch.variance_factors[row]), source,
            int(batch.saturated[row]), flag=flag))
    return results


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

    Without ``robust`` the closed-form pose (:func:`~qada_gtsam.per_epoch.start.initial_pose`);
    with it, the robust per-epoch estimate when it is a good pose (outliers excluded, not
    flagged): a closed form pulled by a reflection can start a smoother in a wrong basin that
    its robust loss then cannot leave. None for 3 LEDs: P3P may pick a wrong root
    (:data:`~qada_gtsam.per_epoch.result.AMBIGUOUS`), and a smoother started there stayed there
    (30% of the LEDs dark on the office circle at 1 W: 31.8 cm RMSE against the online
    trackers' 8.3 cm, which start from their prediction).
    """
    return tracking_starts([epoch], receiver, k, robust)[0]


def tracking_starts(epochs: Sequence[EpochObservation], receiver: ReceiverSpec,
                    k: NDArray[np.float64],
                    robust: Robust | str = Robust.NONE) -> list[gtsam.Pose3 | None]:
    """:func:`tracking_start` of every epoch, the robust estimates in one batch."""
    rows = [row for row, epoch in enumerate(epochs) if len(epoch) > MIN_LEDS_FOR_POSE]
    found: list[gtsam.Pose3 | None] = [None] * len(epochs)
    if Robust(robust) is Robust.NONE:
        for row in rows:
            found[row] = initial_pose(epochs[row], k, receiver.aperture_radius)[0]
        return found
    if rows:
        results = estimate_poses([epochs[row] for row in rows], receiver,
                                 intrinsics=Intrinsics.from_vector(k), robust=robust)
        for row, result in zip(rows, results, strict=True):
            found[row] = result.world_T_rx if result.ok else None
    return found
