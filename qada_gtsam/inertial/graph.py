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
    split_joint,
    with_consider,
)
from qada_gtsam.assessment.dark_rule import DarkRuleGuard, clear_epochs, weights_mu_at
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import ConstantVelocityPrior, pose_key, velocity_key
from qada_gtsam.factors.normdiff import NormDiffModel
from qada_gtsam.factors.normdiff_factors import body_pose_factor, body_pose_intrinsics_factor
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.imu.validation import ImuValidation, validate_imu
from qada_gtsam.inertial.preintegration import (
    MAX_IMU_GAP_SAMPLES,
    ImuIntervals,
    bias_key,
    bias_walk,
    imu_intervals,
    inertial_factors,
    preintegration_parameters,
)
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.online.graph_tracker import ONLINE_MODES, OnlineEstimate
from qada_gtsam.online.incremental import ISAM2_HORIZON_S, AnchoredIsam2, FixedLag
from qada_gtsam.online.update_clock import UpdateClock
from qada_gtsam.per_epoch.estimate import tracking_start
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


def _qada_factors(epochs, receiver: ReceiverSpec, k, imu_T_rx: gtsam.Pose3,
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


def start_values(epochs, stamps_ns, receiver, intrinsics, rx_T_imu: gtsam.Pose3,
                  count: int) -> gtsam.Values:
    """Where the inertial graph starts: the constant-velocity smoother's poses and velocities
    (the IMU's at the lever arm, to first order the receiver's), zero biases. From the per-epoch
    poses instead, 2 of 10 logs at 1 W converged to a wrong solution (the epochs' closed forms are
    off by decimetres there, and a blackout holds them)."""
    from qada_gtsam.smoothing.trajectory import smooth_trajectory

    smoothed = smooth_trajectory(epochs, stamps_ns, receiver, intrinsics=intrinsics,
                                 pose_covariances=False)
    bodies = [pose.compose(rx_T_imu) for pose in smoothed.poses]
    velocities = (np.asarray(smoothed.velocities) if smoothed.velocities is not None
                  else np.zeros((count, 3)))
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
                    consider: ParameterUncertainty | None = None) -> InertialTrack:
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
    result = start_values(epochs, stamps, receiver, intrinsics, rx_T_imu, len(epochs))
    imu_graph = inertial_factors(intervals, spec, stamps, motion)
    iterations = 0
    for _ in range(SOLVES):  # LEDs and weights at the last solution (or the start)
        at = [result.atPose3(pose_key(i)).compose(imu_T_rx) for i in range(len(epochs))]
        clear, dark_dropped = clear_epochs(epochs, stamps, at, k, receiver.aperture_radius)
        graph = _qada_factors(clear, receiver, k, imu_T_rx, weights_at=at)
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
            with_parameters = _qada_factors(clear, receiver, k, imu_T_rx, weights_at=at,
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


def _warm_up(solver, epochs, stamps, first: int, last: int, receiver: ReceiverSpec, k,
             all_intervals: ImuIntervals, spec: ImuSpec, motion: ConstantVelocityPrior,
             imu_T_rx: gtsam.Pose3, intrinsics: Intrinsics, guard: DarkRuleGuard,
             consider: ParameterUncertainty | None = None):
    """Start an online solver with the batch solution of epochs ``first..last``: the window's
    graph, every factor linearized at that solution, solved again on the LEDs that ``guard``
    finds clear of the dark rule there; the last epoch's state. With ``consider`` the graph
    holds the parameters as a variable pinned at the file's values (the consider form)."""
    window = list(epochs[first:last + 1])
    window_stamps = stamps[first:last + 1]
    intervals = ImuIntervals(all_intervals.samples[first:last])
    pin = gtsam.NonlinearFactorGraph()
    if consider is not None:
        pin.add(gtsam.PriorFactorVector(INTRINSICS_KEY, consider.selection.start(),
                                        gtsam.noiseModel.Gaussian.Covariance(
                                            consider.pinned_covariance())))
    graph = _qada_factors(window, receiver, k, imu_T_rx, first, consider=consider)
    graph.push_back(inertial_factors(intervals, spec, window_stamps, motion, first))
    graph.push_back(pin)
    local = start_values(window, window_stamps, receiver, intrinsics, imu_T_rx.inverse(),
                         len(window))
    values = gtsam.Values()
    for offset in range(len(window)):
        values.insert(pose_key(first + offset), local.atPose3(pose_key(offset)))
        values.insert(velocity_key(first + offset), local.atVector(velocity_key(offset)))
        values.insert(bias_key(first + offset), local.atConstantBias(bias_key(offset)))
    if consider is not None:
        values.insert(INTRINSICS_KEY, consider.selection.start())
    solution, *_ = optimize(graph, values, 50)
    at = [solution.atPose3(pose_key(first + offset)).compose(imu_T_rx)
          for offset in range(len(window))]
    window = [guard.clear(epoch, stamp * 1e-9, pose)
              for epoch, stamp, pose in zip(window, window_stamps, at, strict=True)]
    graph = _qada_factors(window, receiver, k, imu_T_rx, first, weights_at=at,  # there again
                          consider=consider)
    graph.push_back(inertial_factors(intervals, spec, window_stamps, motion, first))
    graph.push_back(pin)
    solution, *_ = optimize(graph, solution, 50)
    solver.seed(graph, solution, [(index, stamps[index] * 1e-9,
                                   [pose_key(index), velocity_key(index), bias_key(index)])
                                  for index in range(first, last + 1)])
    return (solution.atPose3(pose_key(last)), solution.atVector(velocity_key(last)),
            solution.atConstantBias(bias_key(last)))


def track_online_inertial(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                          receiver: ReceiverSpec, imu: ImuTrack, spec: ImuSpec, *,
                          mode: str = "isam2", lag_s: float = 1.0,
                          intrinsics: Intrinsics | None = None,
                          motion: ConstantVelocityPrior | None = None,
                          covariances: bool = False,
                          intervals: ImuIntervals | None = None,
                          consider: ParameterUncertainty | None = None) -> OnlineEstimate:
    """Track a log epoch by epoch with its IMU: ISAM2 (restarted from an exact anchor, as
    :func:`~qada_gtsam.online.graph_tracker.track_online`) or the fixed-lag smoother, on the graph of
    :func:`smooth_inertial`.

    Each epoch adds its QADA factor, the ``CombinedImuFactor`` from the previous epoch and its
    navigation state and bias, started from the previous estimate propagated by the IMU
    (``PreintegratedCombinedMeasurements.predict``); every factor is linearized once, there.
    Tracking starts at the first epoch with a closed-form pose from 4 or more LEDs, after a
    warm-up of :data:`WARMUP_S`: the batch solution of that window (relinearized to convergence,
    which the online update cannot do) starts the solver, and the window's epochs get their poses
    at its end. From a single closed-form start the tracker kept the start's attitude error in
    its linearization: at 1 W its online error was 3.4 x the constant-velocity tracker's.
    ``intervals`` as for :func:`smooth_inertial`. ``consider`` carries the receiver file's
    parameter covariance into the poses' as :func:`~qada_gtsam.online.graph_tracker.track_online`
    does (the parameters a variable pinned at the file's values).
    """
    if mode not in ONLINE_MODES:
        raise ValueError(f"mode must be one of {ONLINE_MODES}, got {mode!r}")
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size != len(epochs) or np.any(np.diff(stamps) <= 0):
        raise ValueError("need one strictly increasing timestamp per epoch")
    intrinsics = intrinsics or receiver.intrinsics
    k = intrinsics.model_vector() if consider is None else consider.selection.fixed
    epochs = absolute_epochs(epochs, receiver, k, causal=True)
    motion = motion or ConstantVelocityPrior()
    rx_T_imu = gtsam.Pose3(spec.rx_T_imu)
    imu_T_rx = rx_T_imu.inverse()
    adjoint = rx_T_imu.AdjointMap()
    params = preintegration_parameters(spec)
    sensitivities = (np.full((len(epochs), 6, consider.size), np.nan)
                     if consider is not None and covariances else None)

    def covariance_of(key: int, index: int) -> NDArray[np.float64]:
        """The receiver pose's covariance (the consider form with ``consider``)."""
        if sensitivities is None:
            return adjoint @ solver.covariance(key) @ adjoint.T
        conditional, sensitivity = split_joint(solver.joint_covariance([key, INTRINSICS_KEY]))
        sensitivities[index] = adjoint @ sensitivity
        return with_consider([adjoint @ conditional @ adjoint.T], sensitivities[index][None],
                             consider.covariance)[0]

    if intervals is None:
        intervals = imu_intervals(validate_imu(imu, spec.update_rate, MAX_IMU_GAP_SAMPLES).track,
                                  spec, stamps)

    def new_solver():
        return AnchoredIsam2(ISAM2_HORIZON_S) if mode == "isam2" else FixedLag(lag_s)

    solver = new_solver()
    online: list[gtsam.Pose3 | None] = [None] * len(epochs)
    online_cov: list[NDArray[np.float64] | None] = [None] * len(epochs)
    clock = UpdateClock(len(epochs))
    started, restarts, warm_from = None, 0, None
    guard = DarkRuleGuard(k, receiver.aperture_radius)
    state = None  # (world_T_imu, velocity, bias) of the previous epoch
    for index, epoch in enumerate(epochs):
        clock.start()
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        keys = [pose_key(index), velocity_key(index), bias_key(index)]
        if started is None:
            if warm_from is None:
                if tracking_start(epoch, receiver, k) is None:
                    continue
                warm_from = index
            if (stamps[index] - stamps[warm_from]) * 1e-9 < WARMUP_S and index < len(epochs) - 1:
                continue  # collecting the warm-up window
            try:
                state = _warm_up(solver, epochs, stamps, warm_from, index, receiver, k,
                                 intervals, spec, motion, imu_T_rx, intrinsics, guard,
                                 consider)
            except (RuntimeError, ValueError):  # no start in the window: try the next one
                solver, warm_from, restarts = new_solver(), None, restarts + 1
                continue
            for key, value in zip(keys, state, strict=True):
                solver.linearizer.remember(key, value)
            for back in range(warm_from, index + 1):
                online[back] = solver.pose(pose_key(back)).compose(imu_T_rx)
            started = index
            clock.stop(index)
            if covariances:
                online_cov[index] = covariance_of(keys[0], index)
            continue
        else:
            last_body, last_velocity, last_bias = state
            interval = intervals.samples[index - 1]
            dt = (stamps[index] - stamps[index - 1]) * 1e-9
            if interval is None:
                graph.push_back(motion.factors(index, dt))
                graph.add(bias_walk(spec, index - 1, dt))
                body = gtsam.Pose3(last_body.rotation(),
                                   np.asarray(last_body.translation()) + last_velocity * dt)
                velocity = last_velocity
            else:
                measurements = intervals.preintegrate(index - 1, params, last_bias)
                predicted = measurements.predict(gtsam.NavState(last_body, last_velocity),
                                                 last_bias)
                body, velocity = predicted.pose(), predicted.velocity()
                graph.add(gtsam.CombinedImuFactor(pose_key(index - 1), velocity_key(index - 1),
                                                  keys[0], keys[1], bias_key(index - 1),
                                                  keys[2], measurements))
            bias = last_bias
        predicted_rx = body.compose(imu_T_rx)  # LEDs and weights at the prediction
        epoch = guard.clear(epoch, stamps[index] * 1e-9, predicted_rx)
        if len(epoch):
            model = predicted_model(epoch, receiver, k, predicted_rx)
            graph.add(body_pose_factor(keys[0], model, k, imu_T_rx) if consider is None else
                      body_pose_intrinsics_factor(keys[0], INTRINSICS_KEY, model, imu_T_rx,
                                                  consider.selection))
        values.insert(keys[0], body)
        values.insert(keys[1], np.asarray(velocity, dtype=float))
        values.insert(keys[2], bias)
        try:
            solver.update(graph, values, index, stamps[index] * 1e-9, keys)
        except RuntimeError:  # indeterminate: start afresh at the next epoch with a start pose
            solver, started, state, warm_from = new_solver(), None, None, None
            restarts += 1
            continue
        state = (solver.pose(keys[0]), solver.vector(keys[1]), solver.bias(keys[2]))
        for key, value in zip(keys, state, strict=True):
            solver.linearizer.remember(key, value)
        if index > started:
            solver.linearizer.forget([pose_key(index - 1), velocity_key(index - 1),
                                      bias_key(index - 1)])
        online[index] = state[0].compose(imu_T_rx)
        clock.stop(index)
        if covariances:  # not timed, as for the other trackers
            try:
                online_cov[index] = covariance_of(keys[0], index)
            except RuntimeError:
                online_cov[index] = None
    final = None
    if mode == "isam2" and started is not None:
        smoothed = solver.smoothed_poses()
        final = [smoothed[i].compose(imu_T_rx) if i in smoothed else None
                 for i in range(len(epochs))]
    return OnlineEstimate(mode, stamps, online, online_cov, final, clock.wall_ms, None, 0,
                          restarts, dark_rule_dropped=guard.dropped,
                          cpu_ms_per_epoch=clock.cpu_ms, parameter_sensitivities=sensitivities)
