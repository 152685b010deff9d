"""ISAM2 and the fixed-lag smoother on the inertial graph, between epochs, for the streaming
tracker (:class:`~qada_gtsam.online.streaming.StreamingTracker`): the method of
:func:`~qada_gtsam.inertial.online.track_online_inertial` (which documents it and is a loop over
this engine) as an :class:`~qada_gtsam.online.engine.ImuEngine`.

IMU samples are kept and buffered as for the inertial EKF
(:class:`~qada_gtsam.inertial.ekf_engine.ImuBuffer`); each interval's integration steps are taken
from the buffer when its second epoch is updated
(:func:`~qada_gtsam.inertial.preintegration.interval_steps`, the function that plans a finished
log's intervals), so that a stream released in time order integrates the samples a finished log
does.

**The warm-up.** From the first epoch with a closed-form start
(:class:`~qada_gtsam.inertial.ekf_engine.ClosedFormStart`) the engine holds the epochs of
:data:`~qada_gtsam.inertial.graph.WARMUP_S` (and the IMU samples since the first of them): their
updates say ``held``. The epoch that closes the window gets the batch solution of the window
(relinearized to convergence), and its update releases the poses of the held epochs
(:attr:`~qada_gtsam.online.engine.EngineUpdate.released`, without covariances); the window's
last epoch has a pose, a covariance and a latency. At the end of a stream a window not yet
closed is solved with the epochs it holds (:meth:`InertialGraphEngine.flush`). So nothing is
published for the first 2 s of tracking, and then the window's poses at once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from itertools import pairwise

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty, split_joint, with_consider
from qada_gtsam.assessment.dark_rule import DarkRuleGuard
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import ConstantVelocityPrior, pose_key, velocity_key
from qada_gtsam.factors.normdiff_factors import body_pose_factor, body_pose_intrinsics_factor
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.inertial.ekf_engine import ClosedFormStart, ImuBuffer, ImuIntake
from qada_gtsam.inertial.graph import (
    INTRINSICS_KEY,
    WARMUP_S,
    optimize,
    predicted_model,
    qada_factors,
    start_values,
)
from qada_gtsam.inertial.preintegration import (
    ImuIntervals,
    bias_key,
    bias_walk,
    inertial_factors,
    interval_steps,
    preintegration_parameters,
)
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.online.engine import EngineUpdate
from qada_gtsam.online.graph_engine import ONLINE_MODES
from qada_gtsam.online.incremental import ISAM2_HORIZON_S, AnchoredIsam2, FixedLag
from qada_gtsam.per_epoch.start_gate import StartCandidate


class InertialGraphEngine(ImuIntake):
    """ISAM2 (``isam2``) or the fixed-lag smoother (``fixed-lag``) on the inertial graph between
    epochs (module docstring).

    Parameters
    ----------
    receiver : ReceiverSpec
    spec : ImuSpec
    mode : str
        One of :data:`~qada_gtsam.online.graph_engine.ONLINE_MODES`.
    lag_s : float
        The fixed-lag smoother's window, s.
    intrinsics : Intrinsics, optional
        Default: the receiver's.
    motion : ConstantVelocityPrior, optional
        The prior of an interval the IMU does not cover.
    consider : ParameterUncertainty, optional
        The receiver file's parameters held at its values, their covariance carried into the
        poses' (a variable pinned at the file's values).
    keep_history : bool
        Keep every pose the solver lets go, for :meth:`final_poses`.

    Attributes
    ----------
    uncovered : int
        Intervals the IMU samples did not cover (the constant-velocity prior took them).
    restarts : int
        Times the solver was started afresh (a warm-up without a solution or an indeterminate
        update).
    """

    def __init__(self, receiver: ReceiverSpec, spec: ImuSpec, mode: str = "isam2", *,
                 lag_s: float = 1.0, intrinsics: Intrinsics | None = None,
                 motion: ConstantVelocityPrior | None = None,
                 consider: ParameterUncertainty | None = None,
                 keep_history: bool = False) -> None:
        if mode not in ONLINE_MODES:
            raise ValueError(f"mode must be one of {ONLINE_MODES}, got {mode!r}")
        if mode == "fixed-lag" and not lag_s > 0:
            raise ValueError(f"the lag must be positive, got {lag_s} s")
        self.receiver, self.spec, self.mode, self.lag_s = receiver, spec, mode, lag_s
        self.consider, self.keep_history = consider, keep_history
        self.intrinsics_used = intrinsics or receiver.intrinsics
        self.k = (self.intrinsics_used.model_vector() if consider is None
                  else consider.selection.fixed)
        self.motion = motion or ConstantVelocityPrior()
        self.gate = ClosedFormStart(receiver, self.k)
        self.guard = DarkRuleGuard(self.k, receiver.aperture_radius)
        self.imu = ImuBuffer(spec)
        rx_T_imu = gtsam.Pose3(spec.rx_T_imu)
        self.imu_T_rx = rx_T_imu.inverse()
        self.adjoint = rx_T_imu.AdjointMap()
        self.params = preintegration_parameters(spec)
        self.solver = self._new_solver()
        self.window: list[tuple[int, int, EpochObservation]] = []  # the warm-up's epochs
        self.started: int | None = None
        self.state: tuple[gtsam.Pose3, NDArray[np.float64], gtsam.imuBias.ConstantBias] | None
        self.state = None  # world_T_imu, velocity, bias of the last epoch
        self.previous_ns: int | None = None
        self.uncovered = self.restarts = 0

    @property
    def tracking(self) -> bool:
        """Whether it holds a start (a warm-up window or a started solver)."""
        return bool(self.window) or self.started is not None

    def _new_solver(self) -> AnchoredIsam2 | FixedLag:
        if self.mode == "isam2":
            return AnchoredIsam2(ISAM2_HORIZON_S, keep_history=self.keep_history)
        return FixedLag(self.lag_s, keep_history=self.keep_history)

    def _steps(self, start_ns: int, stop_ns: int):
        """The buffered samples' integration steps over ``[start_ns, stop_ns)`` (or ``None``)."""
        times, forces, rates = self.imu.arrays()
        return interval_steps(times, forces, rates, start_ns, stop_ns, self.spec)

    def update(self, index: int, stamp_ns: int, dt_s: float | None, epoch: EpochObservation,
               start: StartCandidate | None) -> EngineUpdate:
        """Hold the epoch for the warm-up, close the warm-up with it, or add it to the solver
        (the IMU's prediction from the last epoch, its factors linearized there)."""
        if self.started is None:
            if not self.window:
                self.imu.trim(stamp_ns)  # the window's first interval starts here
            self.window.append((index, stamp_ns, epoch))
            if (stamp_ns - self.window[0][1]) * 1e-9 < WARMUP_S:
                return EngineUpdate(held=True)
            return self._warm_up()
        return self._update(index, stamp_ns, epoch)

    def flush(self) -> tuple[int, EngineUpdate] | None:
        """The end of the stream: the warm-up solved with the epochs it holds; the last held
        epoch's index and update (``None`` without a window)."""
        if not self.window:
            return None
        index = self.window[-1][0]
        return index, self._warm_up()

    def _warm_up(self) -> EngineUpdate:
        """Start the solver with the batch solution of the window (:func:`warm_up`); release
        the held epochs' poses. Without a solution the window is dropped (its poses ``None``)
        and the next epoch with a start opens another."""
        window, self.window = self.window, []
        indices = [index for index, _, _ in window]
        stamps = np.array([stamp for _, stamp, _ in window], dtype=np.int64)
        samples = self.imu.arrays()  # once for the window's intervals
        intervals = ImuIntervals([interval_steps(*samples, a, b, self.spec)
                                  for a, b in pairwise(stamps.tolist())])
        self.uncovered += intervals.uncovered
        try:
            self.state = warm_up(self.solver, [epoch for _, _, epoch in window], stamps,
                                 indices[0], self.receiver, self.k, intervals, self.spec,
                                 self.motion, self.imu_T_rx, self.intrinsics_used, self.guard,
                                 self.consider)
        except (RuntimeError, ValueError):  # no start in the window: try the next one
            self.solver, self.restarts = self._new_solver(), self.restarts + 1
            return EngineUpdate(restarted=True, released=tuple((index, EngineUpdate())
                                                               for index in indices[:-1]))
        last = indices[-1]
        keys = (pose_key(last), velocity_key(last), bias_key(last))
        for key, value in zip(keys, self.state, strict=True):
            self.solver.linearizer.remember(key, value)
        self.started, self.previous_ns = last, int(stamps[-1])
        self.imu.trim(self.previous_ns)
        released = tuple((index, self._solved(index)) for index in indices[:-1])
        return dataclasses.replace(self._solved(last), timed=True, released=released)

    def _update(self, index: int, stamp_ns: int, epoch: EpochObservation) -> EngineUpdate:
        """One epoch after the warm-up (:func:`~qada_gtsam.inertial.online.
        track_online_inertial`'s update)."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        keys = [pose_key(index), velocity_key(index), bias_key(index)]
        last_body, last_velocity, last_bias = self.state
        steps = self._steps(self.previous_ns, stamp_ns)
        dt = (stamp_ns - self.previous_ns) * 1e-9
        if steps is None:
            self.uncovered += 1
            graph.push_back(self.motion.factors(index, dt))
            graph.add(bias_walk(self.spec, index - 1, dt))
            body = gtsam.Pose3(last_body.rotation(),
                               np.asarray(last_body.translation()) + last_velocity * dt)
            velocity = last_velocity
        else:
            measurements = ImuIntervals([steps]).preintegrate(0, self.params, last_bias)
            predicted = measurements.predict(gtsam.NavState(last_body, last_velocity), last_bias)
            body, velocity = predicted.pose(), predicted.velocity()
            graph.add(gtsam.CombinedImuFactor(pose_key(index - 1), velocity_key(index - 1),
                                              keys[0], keys[1], bias_key(index - 1), keys[2],
                                              measurements))
        self.previous_ns = stamp_ns
        self.imu.trim(stamp_ns)
        predicted_rx = body.compose(self.imu_T_rx)  # LEDs and weights at the prediction
        epoch = self.guard.clear(epoch, stamp_ns * 1e-9, predicted_rx)
        if len(epoch):
            model = predicted_model(epoch, self.receiver, self.k, predicted_rx)
            graph.add(body_pose_factor(keys[0], model, self.k, self.imu_T_rx)
                      if self.consider is None else
                      body_pose_intrinsics_factor(keys[0], INTRINSICS_KEY, model, self.imu_T_rx,
                                                  self.consider.selection))
        values.insert(keys[0], body)
        values.insert(keys[1], np.asarray(velocity, dtype=float))
        values.insert(keys[2], last_bias)
        try:
            self.solver.update(graph, values, index, stamp_ns * 1e-9, keys)
        except RuntimeError:  # indeterminate: start afresh at the next epoch with a start pose
            self.solver, self.started, self.state = self._new_solver(), None, None
            self.restarts += 1
            return EngineUpdate(restarted=True)
        solver = self.solver
        self.state = (solver.pose(keys[0]), solver.vector(keys[1]), solver.bias(keys[2]))
        for key, value in zip(keys, self.state, strict=True):
            solver.linearizer.remember(key, value)
        if index > self.started:
            solver.linearizer.forget([pose_key(index - 1), velocity_key(index - 1),
                                      bias_key(index - 1)])
        return self._estimate()

    def _estimate(self) -> EngineUpdate:
        """The last epoch's update, from the state."""
        body, velocity, bias = self.state
        return EngineUpdate(body.compose(self.imu_T_rx), np.asarray(velocity, dtype=float),
                            timed=True, imu_biases=np.asarray(bias.vector(), dtype=float))

    def _solved(self, index: int) -> EngineUpdate:
        """Epoch ``index``'s pose, velocity and biases as the solver holds them (untimed)."""
        solver = self.solver
        return EngineUpdate(solver.pose(pose_key(index)).compose(self.imu_T_rx),
                            np.asarray(solver.vector(velocity_key(index)), dtype=float),
                            imu_biases=np.asarray(solver.bias(bias_key(index)).vector(),
                                                  dtype=float))

    def covariance(self, index: int
                   ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """The receiver pose's covariance (6x6; the consider form ``C + S P S^T`` with
        ``consider``) and its ``S`` (6xE); ``None`` where GTSAM finds it indeterminate."""
        key = pose_key(index)
        try:
            if self.consider is None:
                return self.adjoint @ self.solver.covariance(key) @ self.adjoint.T, None
            conditional, sensitivity = split_joint(
                self.solver.joint_covariance([key, INTRINSICS_KEY]))
        except RuntimeError:
            return None, None
        sensitivity = self.adjoint @ sensitivity
        return with_consider([self.adjoint @ conditional @ self.adjoint.T], sensitivity[None],
                             self.consider.covariance)[0], sensitivity

    def final_poses(self, epochs: int) -> list[gtsam.Pose3 | None] | None:
        """ISAM2's smoothed receiver poses over epochs ``0 .. epochs - 1`` (``None`` where it
        holds none); ``None`` for the fixed-lag smoother or before a start. Whole only with
        ``keep_history``."""
        if self.mode != "isam2" or self.started is None:
            return None
        smoothed = self.solver.smoothed_poses()
        return [smoothed[i].compose(self.imu_T_rx) if i in smoothed else None
                for i in range(epochs)]

    def intrinsics(self) -> Intrinsics | None:
        """``None``: the parameters are held, never estimated along."""
        return None


def warm_up(solver, window: Sequence[EpochObservation], stamps: NDArray[np.int64], first: int,
            receiver: ReceiverSpec, k, intervals: ImuIntervals, spec: ImuSpec,
            motion: ConstantVelocityPrior, imu_T_rx: gtsam.Pose3, intrinsics: Intrinsics,
            guard: DarkRuleGuard, consider: ParameterUncertainty | None = None):
    """Start an online solver with the batch solution of the epochs ``window`` (at ``stamps``,
    keys from index ``first``; ``intervals`` between them): the window's graph, every factor
    linearized at that solution, solved again on the LEDs that ``guard`` finds clear of the
    dark rule there; the last epoch's state. With ``consider`` the graph holds the parameters as
    a variable pinned at the file's values (the consider form).

    Raises
    ------
    RuntimeError, ValueError
        When the window has no start or GTSAM finds its system indeterminate.
    """
    window = list(window)
    pin = gtsam.NonlinearFactorGraph()
    if consider is not None:
        pin.add(gtsam.PriorFactorVector(INTRINSICS_KEY, consider.selection.start(),
                                        gtsam.noiseModel.Gaussian.Covariance(
                                            consider.pinned_covariance())))
    graph = qada_factors(window, receiver, k, imu_T_rx, first, consider=consider)
    graph.push_back(inertial_factors(intervals, spec, stamps, motion, first))
    graph.push_back(pin)
    local = start_values(window, stamps, receiver, intrinsics, imu_T_rx.inverse(), len(window))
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
              for epoch, stamp, pose in zip(window, stamps, at, strict=True)]
    graph = qada_factors(window, receiver, k, imu_T_rx, first, weights_at=at,  # there again
                          consider=consider)
    graph.push_back(inertial_factors(intervals, spec, stamps, motion, first))
    graph.push_back(pin)
    solution, *_ = optimize(graph, solution, 50)
    solver.seed(graph, solution, [(first + offset, stamps[offset] * 1e-9,
                                   [pose_key(first + offset), velocity_key(first + offset),
                                    bias_key(first + offset)])
                                  for offset in range(len(window))])
    last = first + len(window) - 1
    return (solution.atPose3(pose_key(last)), solution.atVector(velocity_key(last)),
            solution.atConstantBias(bias_key(last)))
