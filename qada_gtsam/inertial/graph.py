"""The batch smoother with an IMU: GTSAM's preintegrated inertial factors between QADA epochs.

Per QADA epoch ``i`` the graph holds the IMU's navigation state (``world_T_imu`` as ``x_i`` and
its world velocity ``v_i``) and the IMU's bias ``b_i`` (accelerometer, gyroscope). Consecutive
epochs are joined by GTSAM's ``CombinedImuFactor`` over the IMU samples between them
(``PreintegratedCombinedMeasurements``, gravity along world -z, the IMU file's noise densities and
bias random walks): it replaces the motion prior. The QADA factors act on the receiver pose
``world_T_imu * imu_T_rx`` (:func:`~qada_gtsam.factors.normdiff_factors.body_pose_factor`). The biases
start at zero under a prior of the file's initial-bias std; the velocities start from the
per-epoch poses' differences; no static start is assumed, and epochs without LEDs still get a
pose from the IMU. The graph holds GTSAM's own value types (``imuBias.ConstantBias``), so it is
solved by GTSAM's ``LevenbergMarquardtOptimizer``.

The IMU's part of the graph, its samples on the receiver's clock and their integration, are
:mod:`~qada_gtsam.inertial.preintegration`'s.

These trackers average an LED over hundreds of epochs, where two ways in which the noise selects
itself stop averaging out. So they use an LED only when it is clear of the importer's dark rule
at a pose that does not depend on the epoch's noise (:mod:`~qada_gtsam.assessment.dark_rule`),
and they evaluate ``Sigma`` at the ``mu`` predicted there, not at the measured ``t``
(:class:`~qada_gtsam.factors.normdiff.NormDiffModel`): online at the IMU's prediction, in the
smoother at the previous solve's poses (:data:`SOLVES`). At 1 W their NEES went from 20-41 to
5.6-6.4 on 6 dof (REPRODUCTION.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import (
    ParameterUncertainty,
    graph_sensitivities,
    with_consider,
)
from qada_gtsam.assessment.dark_rule import clear_epochs, weights_mu_at
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import ConstantVelocityPrior, pose_key, velocity_key
from qada_gtsam.factors.normdiff import NormDiffModel
from qada_gtsam.factors.normdiff_factors import body_pose_factor, body_pose_intrinsics_factor
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.imu.validation import ImuValidation, validate_imu
from qada_gtsam.inertial.preintegration import (
    MAX_IMU_GAP_SAMPLES,
    ImuIntervals,
    bias_key,
    imu_intervals,
    inertial_factors,
)
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.rss_log import ImuTrack

#: Key of the considered receiver parameters' variable (:mod:`~qada_gtsam.assessment.consider`).
INTRINSICS_KEY = gtsam.symbol("k", 0)
#: Warm-up window of the online trackers with the IMU, s.
WARMUP_S = 2.0
#: Solves of the inertial smoother, each on the LEDs clear of the dark rule
#: (:mod:`~qada_gtsam.assessment.dark_rule`) with ``Sigma`` at the ``mu`` of the last one's
#: poses (the first at the constant-velocity smoother's, centimetres off at 1 W): weights and
#: selection from the measured ``t`` would move with its noise (:class:`NormDiffModel`).
SOLVES = 2
#: Solves of the constant-velocity smoother the inertial smoother starts from: one (weights at
#: the measured ``t``, every LED), since the smoother's own :data:`SOLVES` re-select and re-weigh;
#: the constant-velocity smoother's three took half of the inertial smoother's time on a 300 s
#: log. On 20 s office logs the final poses moved by 1e-8 m (5 W), 7e-7 m (1 W) and up to
#: 0.56 mm (0.5 W, where the first solve's LED selection at the start differs).
START_SOLVES = 1
#: The inertial smoother's solvers (:func:`smooth_inertial`).
SOLVERS = ("auto", "batched", "graph")


@dataclass(frozen=True)
class InertialTrack:
    """Outcome of :func:`smooth_inertial`: receiver poses ``world_T_rx`` and their covariances
    (6x6, tangent ``[omega, v]``), the IMU's world velocities (K, 3) and biases (K, 6:
    accelerometer then gyroscope, m/s^2 and rad/s), the intervals without IMU, and what the IMU
    validation skipped (:mod:`~qada_gtsam.imu.validation`), and the LED observations left out
    as too close to the importer's dark rule (:mod:`~qada_gtsam.assessment.dark_rule`). With
    considered parameters the pose covariances are ``C + S P S^T``, with the ``C`` and the
    sensitivities ``S`` (K, 6, E) beside them (:mod:`~qada_gtsam.assessment.consider`)."""

    poses: list[gtsam.Pose3]
    pose_covariances: list[NDArray[np.float64]] | None
    velocities: NDArray[np.float64]
    biases: NDArray[np.float64]
    iterations: int
    converged: bool
    reason: str
    uncovered_intervals: int
    imu: ImuValidation | None = None
    dark_rule_dropped: int = 0
    conditional_pose_covariances: list[NDArray[np.float64]] | None = None
    parameter_sensitivities: NDArray[np.float64] | None = None


def prepared(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
             receiver: ReceiverSpec, intrinsics: Intrinsics | None,
             motion: ConstantVelocityPrior | None):
    """The checked stamps, the intrinsics and their model vector, the epochs at an absolute
    noise level and the motion prior, as the batch solvers with the IMU take them."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size != len(epochs) or stamps.size < 2 or np.any(np.diff(stamps) <= 0):
        raise ValueError("need at least two epochs with strictly increasing timestamps")
    intrinsics = intrinsics or receiver.intrinsics
    k = intrinsics.model_vector()
    return (stamps, intrinsics, k, absolute_epochs(epochs, receiver, k),
            motion or ConstantVelocityPrior())


def qada_factors(epochs, receiver: ReceiverSpec, k, imu_T_rx: gtsam.Pose3,
                 offset: int = 0, weights_at: Sequence[gtsam.Pose3] | None = None,
                 consider: ParameterUncertainty | None = None) -> gtsam.NonlinearFactorGraph:
    """The QADA factors on the IMU poses of ``epochs`` (keys from index ``offset``), weighted
    at the receiver poses ``weights_at`` (:func:`predicted_model`; default: at the measured
    ``t``); with ``consider`` on the parameters' variable too (:data:`INTRINSICS_KEY`)."""
    graph = gtsam.NonlinearFactorGraph()
    for local, epoch in enumerate(epochs):
        if len(epoch):
            model = predicted_model(epoch, receiver, k,
                                    None if weights_at is None else weights_at[local])
            graph.add(body_pose_factor(pose_key(offset + local), model, k, imu_T_rx)
                      if consider is None else
                      body_pose_intrinsics_factor(pose_key(offset + local), INTRINSICS_KEY,
                                                  model, imu_T_rx, consider.selection))
    return graph


def predicted_model(epoch: EpochObservation, receiver: ReceiverSpec, k,
                    world_T_rx: gtsam.Pose3 | None) -> NormDiffModel:
    """The epoch's factor model with ``Sigma`` at the ``mu`` predicted at ``world_T_rx``, a
    pose that does not depend on this epoch's noise (``None``: at the measured ``t``; see
    :class:`~qada_gtsam.factors.normdiff.NormDiffModel`)."""
    return NormDiffModel(epoch, receiver.aperture_radius, receiver.noise_correlation,
                         weights_mu=weights_mu_at(epoch, world_T_rx, k, receiver.aperture_radius))


def optimize(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, max_iterations: int
             ) -> tuple[gtsam.Values, int, bool, str]:
    """GTSAM's Levenberg-Marquardt (the graph holds its own value types): the estimate, the
    iterations, whether it converged and why not."""
    parameters = gtsam.LevenbergMarquardtParams()
    parameters.setMaxIterations(max_iterations)
    parameters.setRelativeErrorTol(1e-10)
    parameters.setAbsoluteErrorTol(1e-12)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, parameters)
    result = optimizer.optimize()
    iterations = int(optimizer.iterations())
    converged = iterations < max_iterations
    return (result, iterations, converged,
            "converged" if converged else f"no convergence in {max_iterations} iterations")


def batched_path(solver: str, epochs: Sequence[EpochObservation], what: str) -> bool:
    """Whether ``solver`` (:data:`SOLVERS`) takes the banded batch path for ``epochs``: it models
    point sources, so ``auto`` takes GTSAM's graph for a map with luminaire radii and
    ``batched`` refuses it (``what`` names the job in the message)."""
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    point_sources = all(epoch.luminaires is None for epoch in epochs)
    if solver == "batched" and not point_sources:
        raise ValueError(f"the banded {what} models point sources and the map gives luminaire "
                         "radii: use --solver graph (or auto)")
    return solver != "graph" and point_sources


def start_states(epochs, stamps_ns, receiver, intrinsics, rx_T_imu: gtsam.Pose3,
                 count: int, reference_solves: int | None = None
                 ) -> tuple[list[gtsam.Pose3], NDArray[np.float64]]:
    """Where the inertial trackers start: the constant-velocity smoother's poses and velocities
    (the IMU's at the lever arm, to first order the receiver's; biases zero), in
    ``reference_solves`` solves (default its own). From the per-epoch poses instead, 2 of 10
    logs at 1 W converged to a wrong solution (the epochs' closed forms are off by decimetres
    there, and a blackout holds them).

    Returns
    -------
    bodies : list of gtsam.Pose3
        ``world_T_imu`` per epoch.
    velocities : ndarray, shape (K, 3)
        m/s.
    """
    from qada_gtsam.smoothing.trajectory import smooth_trajectory

    options = {} if reference_solves is None else {"reference_solves": reference_solves}
    smoothed = smooth_trajectory(epochs, stamps_ns, receiver, intrinsics=intrinsics,
                                 pose_covariances=False, **options)
    bodies = [pose.compose(rx_T_imu) for pose in smoothed.poses]
    velocities = (np.asarray(smoothed.velocities) if smoothed.velocities is not None
                  else np.zeros((count, 3)))
    return bodies, velocities


def start_values(epochs, stamps_ns, receiver, intrinsics, rx_T_imu: gtsam.Pose3,
                 count: int, reference_solves: int | None = None) -> gtsam.Values:
    """:func:`start_states` as the graph's values, with zero biases."""
    bodies, velocities = start_states(epochs, stamps_ns, receiver, intrinsics, rx_T_imu, count,
                                      reference_solves)
    values = gtsam.Values()
    for index, body in enumerate(bodies):
        values.insert(pose_key(index), body)
        values.insert(velocity_key(index), velocities[index])
        values.insert(bias_key(index), gtsam.imuBias.ConstantBias())
    return values


def smooth_inertial(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                    receiver: ReceiverSpec, imu: ImuTrack, spec: ImuSpec, *,
                    intrinsics: Intrinsics | None = None,
                    motion: ConstantVelocityPrior | None = None, max_iterations: int = 50,
                    pose_covariances: bool = True,
                    intervals: ImuIntervals | None = None,
                    consider: ParameterUncertainty | None = None,
                    solver: str = "auto", level_floor: LevelFloor | None = None) -> InertialTrack:
    """Smooth a log with its IMU (module docstring).

    Parameters
    ----------
    epochs, stamps_ns
        The QADA epochs (normalized differences) and their receiver-clock stamps (ns).
    receiver : ReceiverSpec
    imu : ImuTrack
        The IMU samples (IMU clock, IMU frame), in the bag's order: validated first.
    spec : ImuSpec
        Noise densities, rate, ``T_rx_imu`` and ``time_offset``.
    intrinsics : Intrinsics, optional
        Fixed receiver parameters (default: the receiver file's).
    motion : ConstantVelocityPrior, optional
        For intervals the IMU does not cover.
    max_iterations : int
    pose_covariances : bool
    intervals : ImuIntervals, optional
        :func:`imu_intervals` of the validated stream at ``stamps_ns``, when the caller has them
        (they then replace the validation and its counts).
    consider : ParameterUncertainty, optional
        The receiver file's parameter covariance, carried into the poses' covariances with the
        parameters held at the file's values (``C + S P S^T``, ``S`` from the graph linearized
        with them as a variable: :func:`~qada_gtsam.assessment.consider.graph_sensitivities`).
    solver : {"auto", "batched", "graph"}
        ``batched``: the same problem solved in numpy batches with a banded Cholesky, linear in
        the log (:mod:`~qada_gtsam.inertial.banded`; point sources only); ``graph``: GTSAM's
        graph and optimizer, the reference; ``auto``: batched wherever it applies.
    level_floor : LevelFloor, optional
        A prior on every receiver pose's height (and tilt), on the batched path
        (:mod:`~qada_gtsam.factors.level_floor`).

    Returns
    -------
    InertialTrack
    """
    stamps, intrinsics, k, epochs, motion = prepared(epochs, stamps_ns, receiver, intrinsics,
                                                     motion)
    if consider is not None:
        k = consider.selection.fixed
    rx_T_imu = gtsam.Pose3(spec.rx_T_imu)
    imu_T_rx = rx_T_imu.inverse()
    validation = None
    if intervals is None:
        validation = validate_imu(imu, spec.update_rate, MAX_IMU_GAP_SAMPLES)
        intervals = imu_intervals(validation.track, spec, stamps)
    if batched_path(solver, epochs, "inertial smoother"):
        from qada_gtsam.inertial.banded import smooth_banded
        from qada_gtsam.inertial.preintegrated import preintegrated_intervals

        preintegrated = preintegrated_intervals(intervals, spec)
        intervals = None  # their steps, 280 MB for an hour: what the factors use is kept above
        return smooth_banded(epochs, stamps, receiver, k, preintegrated, spec, motion,
                             start_states(epochs, stamps, receiver, intrinsics, rx_T_imu,
                                          len(epochs), START_SOLVES),
                             max_iterations=max_iterations, pose_covariances=pose_covariances,
                             consider=consider, validation=validation, level_floor=level_floor)
    if level_floor is not None:
        raise ValueError("--height with --imu is solved on the batched path (point sources): "
                         "give --solver auto or batched")
    result = start_values(epochs, stamps, receiver, intrinsics, rx_T_imu, len(epochs),
                          START_SOLVES)
    imu_graph = inertial_factors(intervals, spec, stamps, motion)
    iterations = 0
    for _ in range(SOLVES):  # LEDs and weights at the last solution (or the start)
        at = [result.atPose3(pose_key(i)).compose(imu_T_rx) for i in range(len(epochs))]
        clear, dark_dropped = clear_epochs(epochs, stamps, at, k, receiver.aperture_radius)
        graph = qada_factors(clear, receiver, k, imu_T_rx, weights_at=at)
        graph.push_back(imu_graph)
        result, passed, converged, reason = optimize(graph, result, max_iterations)
        iterations += passed
    poses = [result.atPose3(pose_key(i)).compose(imu_T_rx) for i in range(len(epochs))]
    covariances, conditional, sensitivities = None, None, None
    if pose_covariances:
        marginals = gtsam.Marginals(graph, result)
        adjoint = rx_T_imu.AdjointMap()  # xi_rx = Ad_{rx_T_imu} xi_imu
        covariances = [adjoint @ marginals.marginalCovariance(pose_key(i)) @ adjoint.T
                       for i in range(len(epochs))]
        if consider is not None:  # the same graph with the parameters a variable, linearized
            with_parameters = qada_factors(clear, receiver, k, imu_T_rx, weights_at=at,
                                            consider=consider)
            with_parameters.push_back(imu_graph)
            at_solution = gtsam.Values(result)
            at_solution.insert(INTRINSICS_KEY, consider.selection.start())
            sensitivities = adjoint @ graph_sensitivities(
                with_parameters.linearize(at_solution), INTRINSICS_KEY,
                [pose_key(i) for i in range(len(epochs))], consider.size)
            conditional = covariances
            covariances = with_consider(conditional, sensitivities, consider.covariance)
    velocities = np.array([result.atVector(velocity_key(i)) for i in range(len(epochs))])
    biases = np.array([result.atConstantBias(bias_key(i)).vector() for i in range(len(epochs))])
    return InertialTrack(poses, covariances, velocities, biases, iterations, converged, reason,
                         intervals.uncovered, validation, dark_dropped, conditional,
                         sensitivities)
