"""Pose of one epoch with known intrinsics (paper section 3.3, eq. 37) on SE(3) with GTSAM."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.estimation.covariance import estimator_covariance
from qada_gtsam.estimation.initialization import initial_pose
from qada_gtsam.estimation.solver import levenberg_marquardt
from qada_gtsam.factors.normdiff import NormDiffModel, Robust, Weighting, pose_factor
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.measurement import predict_mu

POSE_KEY = gtsam.symbol("x", 0)
MIN_LEDS_FOR_POSE = 3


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

    @property
    def ok(self) -> bool:
        """A converged estimate."""
        return self.converged and self.world_T_rx is not None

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
                "saturated_leds": self.saturated_leds}


def _failure(reason: str, leds: int) -> PoseEstimate:
    return PoseEstimate(None, None, 0, float("nan"), False, reason, leds)


def estimate_pose(epoch: EpochObservation, receiver: ReceiverSpec, *,
                  intrinsics: Intrinsics | None = None,
                  weighting: Weighting | str = Weighting.SIGMA,
                  robust: Robust | str = Robust.NONE,
                  initial: gtsam.Pose3 | None = None, max_iterations: int = 50) -> PoseEstimate:
    """Estimate ``world_T_rx`` of one epoch from its normalized differences.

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
        Per-LED robust loss.
    initial : gtsam.Pose3, optional
        Initial pose; default: the closed-form solution of :func:`initial_pose`.
    max_iterations : int

    Returns
    -------
    PoseEstimate
        Never raises for estimation failures: ``converged`` is False and ``reason`` says why.
    """
    k = (intrinsics or receiver.intrinsics).as_vector()
    if len(epoch) < MIN_LEDS_FOR_POSE:
        return _failure(f"{len(epoch)} usable LED(s); a pose needs at least {MIN_LEDS_FOR_POSE}",
                        len(epoch))
    source = "given"
    if initial is None:
        initial, source = initial_pose(epoch, k, receiver.aperture_radius)
        if initial is None:
            return _failure(f"initialization failed: {source}", len(epoch))
    model = NormDiffModel(epoch, receiver.aperture_radius, receiver.noise_correlation,
                          Weighting(weighting), Robust(robust))
    graph = gtsam.NonlinearFactorGraph()
    graph.add(pose_factor(POSE_KEY, model, k))
    values = gtsam.Values()
    values.insert(POSE_KEY, initial)
    report = levenberg_marquardt(graph, values, max_iterations=max_iterations)
    pose = report.values.atPose3(POSE_KEY)
    prediction = predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()),
                            epoch.led_positions, k, receiver.aperture_radius)
    converged, reason = report.converged, report.reason
    if np.any(prediction.p_rx[:, 2] <= 0):
        converged, reason = False, "diverged: an LED is behind the receiver at the estimate"
    saturated = int(np.count_nonzero(np.any(np.abs(prediction.spots) >= receiver.aperture_radius,
                                            axis=1)))
    covariance, factor = _pose_covariance(graph, report.values, model, prediction.mu)
    return PoseEstimate(pose, covariance, report.iterations, report.final_cost, converged, reason,
                        len(epoch), factor, source, saturated)


def _pose_covariance(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                     model: NormDiffModel, mu: NDArray[np.float64]
                     ) -> tuple[NDArray[np.float64], float]:
    """Covariance of the pose estimate for the factor's weighting and the variance factor."""
    jacobian, _ = graph.linearize(values).jacobian()
    covariance, factor, _ = estimator_covariance(jacobian, [model], [mu])
    return covariance, factor
