"""The per-epoch estimator's reference: one epoch's pose as a GTSAM factor graph (paper section
3.3, eq. 37), one ``Pose3`` and the epoch's normalized-difference factor, solved by the graphs'
Levenberg-Marquardt (:func:`~qada_gtsam.graphs.solver.levenberg_marquardt`).

It is what the tests hold the batched estimator (:mod:`~qada_gtsam.per_epoch.estimate`) against,
as ``--solver graph`` is the smoother's reference, and the yardstick of ``qada bench``'s pose
throughput; no command estimates with it. It solves the LEDs it is given (with a per-LED robust
loss when asked) from a given or closed-form start, and runs no outlier test: the fault
detection and exclusion is the batched estimator's (:mod:`~qada_gtsam.per_epoch.exclusion`).
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.covariance import estimator_covariance
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.normdiff import NormDiffModel, Robust, Weighting
from qada_gtsam.factors.normdiff_factors import pose_factor
from qada_gtsam.graphs.solver import levenberg_marquardt
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.per_epoch.result import (
    AMBIGUOUS,
    MIN_LEDS_FOR_POSE,
    PoseEstimate,
    failed_estimate,
)
from qada_gtsam.per_epoch.start import initial_pose

POSE_KEY = gtsam.symbol("x", 0)


def reference_pose_graph(epoch: EpochObservation, receiver: ReceiverSpec, *,
                         intrinsics: Intrinsics | None = None,
                         weighting: Weighting | str = Weighting.SIGMA,
                         robust: Robust | str = Robust.NONE,
                         initial: gtsam.Pose3 | None = None,
                         max_iterations: int = 50) -> PoseEstimate:
    """``world_T_rx`` of one epoch from its normalized differences, on a GTSAM graph.

    Parameters
    ----------
    epoch : EpochObservation
        Usable LEDs of the epoch (extended luminaires as the factor models them).
    receiver : ReceiverSpec
        Aperture radius and noise correlation; its parameters unless ``intrinsics`` is given.
    intrinsics : Intrinsics, optional
        Known (calibrated, exact or design) parameters.
    weighting : {"sigma", "unweighted"}
        ``sigma`` whitens each LED by eq. 20; ``unweighted`` is the paper's least squares.
    robust : {"none", "huber", "cauchy"}
        Per-LED robust loss of the factor (no outlier test here).
    initial : gtsam.Pose3, optional
        Initial pose; default: the closed-form solution of
        :func:`~qada_gtsam.per_epoch.start.initial_pose` (its robust ranking with ``robust``).
    max_iterations : int

    Returns
    -------
    PoseEstimate
        With the graph's iterations and cost; :data:`~qada_gtsam.per_epoch.result.AMBIGUOUS`
        for 3 LEDs from a closed-form start.
    """
    k = (intrinsics or receiver.intrinsics).model_vector()
    if len(epoch) < MIN_LEDS_FOR_POSE:
        return failed_estimate(f"{len(epoch)} usable LED(s); a pose needs at least "
                               f"{MIN_LEDS_FOR_POSE}", len(epoch))
    robust = Robust(robust)
    source = "given"
    if initial is None:
        initial, source = initial_pose(epoch, k, receiver.aperture_radius,
                                       robust=robust is not Robust.NONE)
        if initial is None:
            return failed_estimate(f"initialization failed: {source}", len(epoch))
    model = NormDiffModel(epoch, receiver.aperture_radius, receiver.noise_correlation,
                          Weighting(weighting), robust)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(pose_factor(POSE_KEY, model, k))
    values = gtsam.Values()
    values.insert(POSE_KEY, initial)
    report = levenberg_marquardt(graph, values, max_iterations=max_iterations)
    pose = report.values.atPose3(POSE_KEY)
    prediction = predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()),
                            epoch.led_positions, k, receiver.aperture_radius,
                            luminaires=epoch.luminaires)
    converged, reason = report.converged, report.reason
    if np.any(prediction.p_rx[:, 2] <= 0):
        converged, reason = False, "diverged: an LED is behind the receiver at the estimate"
    saturated = int(np.count_nonzero(np.any(np.abs(prediction.spots) >= receiver.aperture_radius,
                                            axis=1)))
    covariance, factor = _pose_covariance(graph, report.values, model, prediction.mu)
    flag = AMBIGUOUS if source != "given" and len(epoch) == MIN_LEDS_FOR_POSE else ""
    return PoseEstimate(pose, covariance, report.iterations, report.final_cost, converged,
                        reason, len(epoch), factor, source, saturated, flag=flag)


def _pose_covariance(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                     model: NormDiffModel, mu: NDArray[np.float64]
                     ) -> tuple[NDArray[np.float64], float]:
    """Covariance of the pose estimate for the factor's weighting and the variance factor."""
    jacobian, _ = graph.linearize(values).jacobian()
    covariance, factor, _ = estimator_covariance(jacobian, [model], [mu])
    return covariance, factor
