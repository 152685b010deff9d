"""The result of smoothing a log (:func:`~qada_gtsam.smoothing.trajectory.smooth_trajectory`):
every epoch's pose with what the solve says of it."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.observability import Observability
from qada_gtsam.graphs.rss_graph import GainEstimate
from qada_gtsam.intrinsics import Intrinsics, ReceiverModel


@dataclass(frozen=True)
class TrajectoryEstimate:
    """Result of :func:`~qada_gtsam.smoothing.trajectory.smooth_trajectory`.

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (K,)
    poses : list of gtsam.Pose3
        ``world_T_rx`` of every epoch (also those without usable LEDs).
    measured : ndarray of bool, shape (K,)
        Epochs with at least one usable LED (a QADA factor).
    iterations : int
    final_cost : float
    converged : bool
    reason : str
    intrinsics : Intrinsics
        The fixed, or the estimated, intrinsics.
    intrinsics_covariance : ndarray, shape (E, E), optional
        Marginal covariance of the estimated parameters (``observability.names``; None when
        fixed).
    observability : Observability, optional
        Diagnostic of the estimated intrinsics (None when fixed).
    velocities : ndarray, shape (K, 3), optional
        World-frame velocities, m/s (constant-velocity prior only).
    pose_covariances : list of ndarray (6, 6), optional
        Marginal covariances of the poses, when asked for (None entries if GTSAM could not
        compute them).
    gains : GainEstimate, optional
        The LED gains (and orders) of an RSS smoother, estimated along the trajectory.
    conditional_pose_covariances : list of ndarray (6, 6), optional
        With free intrinsics and when asked: each pose's marginal with the intrinsics held at
        their estimate, for the fit test's leverage.
    model : str
        ``paper`` or ``as-built``: which parameters an intrinsics variable held.
    dark_rule_dropped : int
        LED observations the last solve left out as too close to the importer's dark rule at
        the previous solve (:data:`REFERENCE_SOLVES`).
    parameter_sensitivities : ndarray, shape (K, 6, E), optional
        With ``consider``: ``S = d(pose) / d(theta)`` of every pose for the uncertain
        parameters (:mod:`~qada_gtsam.assessment.consider`).
    held_out_poses : list of gtsam.Pose3, optional
        When asked of the batched smoother: each pose without its own epoch's measurement
        (:mod:`~qada_gtsam.smoothing.leave_one_out`), from the marginals and each epoch's own
        terms at the solution.
    """

    stamps_ns: NDArray[np.int64]
    poses: list[gtsam.Pose3]
    measured: NDArray[np.bool_]
    iterations: int
    final_cost: float
    converged: bool
    reason: str
    intrinsics: Intrinsics
    intrinsics_covariance: NDArray[np.float64] | None = None
    observability: Observability | None = None
    velocities: NDArray[np.float64] | None = None
    pose_covariances: list[NDArray[np.float64] | None] | None = None
    gains: GainEstimate | None = None
    model: str = ReceiverModel.PAPER.value
    conditional_pose_covariances: list[NDArray[np.float64] | None] | None = None
    parameter_sensitivities: NDArray[np.float64] | None = None
    dark_rule_dropped: int = 0
    held_out_poses: list[gtsam.Pose3] | None = None
