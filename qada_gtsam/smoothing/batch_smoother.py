"""The batch smoother linearized in numpy batches: time and memory linear in the log.

The trajectory graph of :func:`~qada_gtsam.smoothing.trajectory.smooth_trajectory` (one
``Pose3`` and one velocity per epoch, the QADA factors and the constant-velocity prior) makes a
block-tridiagonal normal system: 9 unknowns per epoch (the pose's tangent ``[omega, v]`` and the
velocity), coupled only to the neighbouring epochs. Through GTSAM, every linearization calls a
Python factor twice per epoch, and that dominates (9 ms per epoch for a 60 s office log at 50 Hz).
Here the same factors are evaluated for all epochs at once by the functions the GTSAM factors call
(:func:`~qada_gtsam.factors.normdiff.whitened_residuals`,
:func:`~qada_gtsam.factors.motion.constant_velocity_errors` and its Jacobians), the normal
equations are assembled in LAPACK's banded storage and solved by a banded Cholesky in place
(:class:`~qada_gtsam.smoothing.banded_algebra.BatchSystem`: linear in the epochs). The
Levenberg-Marquardt loop is the graph's own (:func:`~qada_gtsam.graphs.solver.damped_loop`:
Marquardt damping, the same stopping rules),
and the poses' marginal covariances are the diagonal blocks of the inverse, from the
forward Schur complements and a backward pass (the Rauch-Tung-Striebel recursion), also linear.

The GTSAM graph stays the model and the reference: the tests compare the two on the same log.
This path serves the common case (normalized differences, fixed intrinsics, constant velocity,
no robust loss, point sources); :func:`batchable` says when, and everything else goes through
the graph.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.epoch_table import epoch_sizes
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import (
    ConstantVelocityPrior,
    constant_velocity_errors,
    constant_velocity_jacobians,
)
from qada_gtsam.factors.normdiff import Weighting, whitened_residuals
from qada_gtsam.graphs.solver import damped_loop
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model import so3
from qada_gtsam.per_epoch.batched_pose import BatchedPoses, estimate_poses_batched
from qada_gtsam.per_epoch.padding import PaddedEpochs, pad_epochs
from qada_gtsam.per_epoch.result import MIN_LEDS_FOR_POSE
from qada_gtsam.smoothing.banded_algebra import (
    CHUNK_EPOCHS,
    INITIAL_DAMPING,
    BatchSystem,
    marginal_blocks,
)
from qada_gtsam.smoothing.leave_one_out import held_out_poses

#: Unknowns per epoch: the pose's tangent ``[omega, v]`` and the world velocity.
BLOCK = 9


def padded_residuals(padded: PaddedEpochs, rows: slice, world_R_rx: NDArray[np.float64],
                     world_t_rx: NDArray[np.float64], led_positions: NDArray[np.float64],
                     k: NDArray[np.float64], aperture_radius: float, jacobians: bool,
                     model_jacobian: bool = True):
    """The QADA factors' whitened residuals of the padded epochs ``rows`` at the receiver poses
    given (B, 3, 3) and (B, 3) m, with the LEDs at ``led_positions`` (B, N, 3): (B, N, 2), and
    with ``jacobians`` their derivatives for the poses (B, N, 2, 6) and the model vector
    (B, N, 2, P; ``None`` without ``model_jacobian``); padding gives zeros (an LED behind the
    receiver, the factors' constant residual)."""
    error, d_pose, d_k, _, _ = whitened_residuals(
        world_R_rx, world_t_rx, led_positions, padded.t[rows], padded.whiteners[rows], k,
        aperture_radius, jacobians=jacobians, model_jacobian=model_jacobian)
    mask = padded.mask[rows]
    error[~mask] = 0.0
    if d_pose is not None:
        d_pose[~mask] = 0.0
    if d_k is not None:
        d_k[~mask] = 0.0
    return error, d_pose, d_k


@dataclass(frozen=True)
class StepWhiteners:
    """The motion prior's whitening ``L^-1`` (``L L^T`` the step covariance) of every step, kept
    once per distinct step length: ``unique`` (U, 9, 9) and each step's row in it (K - 1,)."""

    unique: NDArray[np.float64]
    index: NDArray[np.int64]

    @classmethod
    def of(cls, prior: ConstantVelocityPrior, dt: NDArray[np.float64]) -> StepWhiteners:
        """For steps of ``dt`` (K - 1,) s."""
        lengths, index = np.unique(dt, return_inverse=True)
        covariances = np.array([prior.covariance(length) for length in lengths]).reshape(-1, 9, 9)
        return cls(np.linalg.inv(np.linalg.cholesky(covariances)), index.reshape(-1))

    def of_steps(self, rows) -> NDArray[np.float64]:
        """The whiteners of the steps ``rows``, (B, 9, 9)."""
        return self.unique[self.index[rows]]


@dataclass
class BatchState:
    """Poses ``world_T_rx`` and velocities of every epoch: (K, 3, 3), (K, 3) m, (K, 3) m/s."""

    rotations: NDArray[np.float64]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]

    def retract(self, step: NDArray[np.float64]) -> BatchState:
        """``T * Exp([omega, v])`` (first order in ``v``, as the factors' Jacobians) and
        ``velocity + delta`` for a step of shape (K, 9)."""
        return BatchState(self.rotations @ so3.exp(step[:, :3]),
                      self.positions + (self.rotations @ step[:, 3:6, None])[..., 0],
                      self.velocities + step[:, 6:9])


class BatchProblem:
    """The trajectory problem of one log (module docstring)."""

    #: Unknowns per epoch.
    block = BLOCK

    def __init__(self, epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 receiver: ReceiverSpec, k: NDArray[np.float64], prior: ConstantVelocityPrior,
                 weighting: Weighting,
                 weights_mu: Sequence[NDArray[np.float64] | None] | None = None,
                 level_floor: LevelFloor | None = None) -> None:
        self.k = k
        self.level_floor = level_floor
        self.aperture_radius = receiver.aperture_radius
        self.padded: PaddedEpochs = pad_epochs(epochs, k, receiver, weighting, weights_mu,
                                                image_points=False)
        self.dt = np.diff(np.asarray(stamps_ns, dtype=np.int64)) * 1e-9
        self.step_whiteners = StepWhiteners.of(prior, self.dt)
        self.speed_information = 1.0 / prior.initial_speed_std**2
        #: The epochs whose velocity has the weak first-velocity prior: each log's first (a
        #: survey of several logs joins them in one problem).
        self.log_starts = np.zeros(1, dtype=np.int64)
        #: The first epochs of independent blocks of the band (set with the joins' steps
        #: removed, by :meth:`join_logs`).
        self.segments = np.zeros(1, dtype=np.int64)
        self.count = len(epochs)

    def join_logs(self, log_starts: Sequence[int]) -> None:
        """Make the epochs ``log_starts`` each begin a log of their own (logs joined in one
        survey): each first velocity gets the weak first-velocity prior, and the steps into them
        no motion prior at all, so that no term joins two logs (the band's blocks and its
        factor's are then independent: :attr:`~qada_gtsam.smoothing.banded_algebra.BatchSystem.
        segments`)."""
        self.log_starts = np.asarray(log_starts, dtype=np.int64)
        joins = self.log_starts[self.log_starts > 0] - 1
        if joins.size:
            whiteners = self.step_whiteners
            index = whiteners.index.copy()
            index[joins] = whiteners.unique.shape[0]
            self.step_whiteners = StepWhiteners(
                np.concatenate([whiteners.unique, np.zeros((1, 9, 9))]), index)
        self.segments = self.log_starts.copy()

    def led_positions(self, state: BatchState, rows: slice) -> NDArray[np.float64]:
        """The LEDs' world positions in the epochs ``rows``, (B, N, 3) (the map's; a survey
        makes them variables)."""
        return self.padded.led_positions[rows]

    def model_vector(self, state: BatchState) -> NDArray[np.float64]:
        """The receiver's model vector (fixed here; a self-calibrating survey estimates it)."""
        return self.k

    def _measurements(self, state: BatchState, rows: slice, jacobians: bool,
                      model_jacobian: bool = True):
        return padded_residuals(self.padded, rows, state.rotations[rows], state.positions[rows],
                                self.led_positions(state, rows), self.model_vector(state),
                                self.aperture_radius, jacobians, model_jacobian)

    def _steps(self, state: BatchState, rows: slice, jacobians: bool):
        """The motion prior's whitened errors of the steps ``rows`` (from epoch i to i + 1),
        (B, 9), and with ``jacobians`` their derivatives for the states before and after,
        (B, 9, 9) each."""
        previous = slice(rows.start, rows.stop)
        current = slice(rows.start + 1, rows.stop + 1)
        dt = self.dt[rows]
        errors = constant_velocity_errors(
            state.rotations[previous], state.positions[previous], state.velocities[previous],
            state.rotations[current], state.positions[current], state.velocities[current], dt)
        whiteners = self.step_whiteners.of_steps(rows)
        whitened = (whiteners @ errors[..., None])[..., 0]
        if not jacobians:
            return whitened, None, None
        blocks = constant_velocity_jacobians(state.rotations[previous], state.rotations[current],
                                             errors, dt)
        before = whiteners @ np.concatenate(blocks[:2], axis=-1)
        after = whiteners @ np.concatenate(blocks[2:], axis=-1)
        return whitened, before, after

    def step_chunks(self):
        """The steps in chunks of :data:`CHUNK_EPOCHS`, as slices."""
        steps = self.count - 1
        return [slice(start, min(start + CHUNK_EPOCHS, steps))
                for start in range(0, steps, CHUNK_EPOCHS)]

    def cost(self, state: BatchState) -> float:
        """``0.5 * sum of squared whitened residuals``, as ``graph.error``."""
        total = 0.0
        for start in range(0, self.count, CHUNK_EPOCHS):
            error, _, _ = self._measurements(state, slice(start, start + CHUNK_EPOCHS), False)
            total += float(np.sum(error**2))
        if self.level_floor is not None:
            floor, _ = self.level_floor.errors(state.rotations, state.positions, False)
            total += float(np.sum(floor**2))
        for rows in self.step_chunks():
            steps, _, _ = self._steps(state, rows, False)
            total += float(np.sum(steps**2))
        total += self.speed_information * float(np.sum(state.velocities[self.log_starts] ** 2))
        return 0.5 * total

    def own_terms(self, state: BatchState, rows: slice
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """The QADA factors' terms of the epochs ``rows`` at ``state``: ``J^T J`` (B, 6, 6) and
        ``J^T e`` (B, 6) for the poses, and ``|e|^2``."""
        error, d_pose, _ = self._measurements(state, rows, True, model_jacobian=False)
        return own_measurement_terms(error, d_pose)

    def linearize(self, state: BatchState, on_chunk=None,
                  model_jacobian: bool | None = None) -> BatchSystem:
        """The normal equations at ``state``; ``on_chunk(rows, error, d_pose, d_k)`` sees each
        chunk's whitened measurement residuals (B, N, 2) and their Jacobians for the poses
        (B, N, 2, 6) and the model vector (B, N, 2, P; with ``model_jacobian``, by default when
        there is an ``on_chunk``, else ``None``)."""
        if model_jacobian is None:
            model_jacobian = on_chunk is not None
        system = BatchSystem(self.count, BLOCK)
        gradient = system.gradient
        total = 0.0
        for start in range(0, self.count, CHUNK_EPOCHS):
            rows = slice(start, min(start + CHUNK_EPOCHS, self.count))
            # the model's Jacobian only for a caller that uses it (a survey's calibration)
            error, d_pose, d_k = self._measurements(state, rows, True, model_jacobian)
            if on_chunk is not None:
                on_chunk(rows, error, d_pose, d_k)
            information, own_gradient, squares = own_measurement_terms(error, d_pose)
            system.add_diagonal_blocks(rows, information)
            gradient[rows, :6] += own_gradient
            total += squares
            if self.level_floor is not None:  # not an epoch's own term (leave-one-out keeps it)
                floor, d_floor = self.level_floor.errors(state.rotations[rows],
                                                         state.positions[rows])
                d_floor_t = np.swapaxes(d_floor, 1, 2)
                system.add_diagonal_blocks(rows, d_floor_t @ d_floor)
                gradient[rows, :6] += (d_floor_t @ floor[..., None])[..., 0]
                total += float(np.sum(floor**2))
        for rows in self.step_chunks():
            following = slice(rows.start + 1, rows.stop + 1)
            steps, before, after = self._steps(state, rows, True)
            before_t, after_t = np.swapaxes(before, 1, 2), np.swapaxes(after, 1, 2)
            system.add_diagonal_blocks(rows, before_t @ before)
            system.add_diagonal_blocks(following, after_t @ after)
            system.set_upper_blocks(rows, before_t @ after)
            gradient[rows] += (before_t @ steps[..., None])[..., 0]
            gradient[following] += (after_t @ steps[..., None])[..., 0]
            total += float(np.sum(steps**2))
        system.main_diagonal()[self.log_starts, 6:] += self.speed_information
        gradient[self.log_starts, 6:] += self.speed_information * state.velocities[self.log_starts]
        total += self.speed_information * float(np.sum(state.velocities[self.log_starts] ** 2))
        system.cost = 0.5 * total
        system.segments = self.segments
        return system


def own_measurement_terms(error: NDArray[np.float64], d_pose: NDArray[np.float64]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """``J^T J`` (B, 6, 6), ``J^T e`` (B, 6) and ``|e|^2`` of whitened residuals (B, N, 2) and
    their pose Jacobians (B, N, 2, 6)."""
    flat_j = d_pose.reshape(d_pose.shape[0], -1, 6)
    flat_e = error.reshape(error.shape[0], -1)
    flat_t = np.swapaxes(flat_j, 1, 2)
    return flat_t @ flat_j, (flat_t @ flat_e[..., None])[..., 0], float(np.sum(flat_e**2))


@dataclass(frozen=True)
class BatchSolution:
    """Outcome of :func:`solve_batched` (what :class:`TrajectoryEstimate` needs)."""

    poses: list[gtsam.Pose3]
    velocities: NDArray[np.float64]
    iterations: int
    final_cost: float
    converged: bool
    reason: str
    pose_covariances: NDArray[np.float64] | None  # (K, 6, 6)
    held_out_poses: list[gtsam.Pose3] | None = None  # each without its own measurement


#: Probability of the chi-square(6) quantile within which a start pose must agree with the
#: per-epoch pose of an adjacent epoch to be used (:func:`batch_start`).
START_AGREEMENT_PROBABILITY = 0.999
#: Speed (m/s) and rotation rate (rad/s) the agreement of adjacent start poses allows for.
START_MOTION = (2.0, 2.0)


def _agrees_with_a_neighbour(estimate, usable: NDArray[np.bool_],
                             stamps_ns: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Whether each usable per-epoch pose agrees, within its and its neighbour's covariance
    and :data:`START_MOTION` over the interval, with the usable pose of the epoch before or
    after it. A pose in a wrong minimum (4 LEDs at 0.5 W explain a mirror pose) seldom agrees
    with the next epoch's; from such starts the smoother converged 1e7 m away on one 20 s log."""
    rows = np.flatnonzero(usable)
    agrees = np.zeros(usable.size, dtype=bool)
    if rows.size < 2:
        return usable.copy()
    rotation, position = estimate.world_R_rx[rows], estimate.world_t_rx[rows]
    angle = so3.log(np.swapaxes(rotation[:-1], 1, 2) @ rotation[1:])
    offset = np.einsum("bji,bj->bi", rotation[:-1], position[1:] - position[:-1])
    difference = np.concatenate([angle, offset], axis=1)
    dt = np.diff(stamps_ns[rows]) * 1e-9
    total = estimate.covariances[rows[:-1]] + estimate.covariances[rows[1:]]
    total[:, :3, :3] += (START_MOTION[1] * dt)[:, None, None] ** 2 * np.eye(3)
    total[:, 3:, 3:] += (START_MOTION[0] * dt)[:, None, None] ** 2 * np.eye(3)
    distance = np.einsum("bi,bi->b", difference,
                         np.linalg.solve(total, difference[..., None])[..., 0])
    pair = distance <= chi2.ppf(START_AGREEMENT_PROBABILITY, 6)
    agrees[rows[:-1][pair]] = True
    agrees[rows[1:][pair]] = True
    return agrees if agrees.any() else usable.copy()


def _chunked_estimates(epochs: Sequence[EpochObservation], receiver: ReceiverSpec,
                       intrinsics: Intrinsics, covariances: bool = True,
                       relative_tolerance: float = 1e-10) -> BatchedPoses:
    """The batched per-epoch estimates (with covariances), :data:`CHUNK_EPOCHS` epochs at a
    time (the epochs are independent; at once, the batch's arrays took 9 KB per epoch of an
    hour)."""
    parts = [estimate_poses_batched(epochs[start:start + CHUNK_EPOCHS], receiver,
                                    intrinsics=intrinsics, covariances=covariances,
                                    relative_tolerance=relative_tolerance)
             for start in range(0, len(epochs), CHUNK_EPOCHS)]
    return BatchedPoses(np.concatenate([part.world_R_rx for part in parts]),
                        np.concatenate([part.world_t_rx for part in parts]),
                        np.concatenate([part.ok for part in parts]),
                        max(part.iterations for part in parts),
                        covariances=np.concatenate([part.covariances for part in parts])
                        if covariances else None)


def batch_start(epochs: Sequence[EpochObservation], receiver: ReceiverSpec,
                intrinsics: Intrinsics,
                stamps_ns: NDArray[np.int64] | None = None,
                relative_tolerance: float = 1e-10) -> list[gtsam.Pose3]:
    """Start poses: the batched per-epoch estimate of every epoch with more than
    :data:`~qada_gtsam.per_epoch.result.MIN_LEDS_FOR_POSE` LEDs (as the graph smoother's closed
    form, whose fewer-LED epochs are ambiguous) that agrees with an adjacent epoch's
    (:func:`_agrees_with_a_neighbour`; with ``stamps_ns``), held from the nearest earlier (or
    later) one. ``relative_tolerance`` is the per-epoch solves'
    (:func:`~qada_gtsam.per_epoch.batched_pose.estimate_poses_batched`)."""
    # the covariances serve the agreement test only
    estimate = _chunked_estimates(epochs, receiver, intrinsics, covariances=stamps_ns is not None,
                                  relative_tolerance=relative_tolerance)
    usable = estimate.ok & (epoch_sizes(epochs) > MIN_LEDS_FOR_POSE)
    if stamps_ns is not None:
        usable &= _agrees_with_a_neighbour(estimate, usable, np.asarray(stamps_ns))
    if not usable.any():
        raise ValueError("no epoch of the log has a closed-form pose (3 or more usable LEDs): "
                         "nothing to start the smoother from")
    indices = np.where(usable, np.arange(len(epochs)), -1)
    held = np.maximum.accumulate(indices)
    held[held < 0] = np.flatnonzero(usable)[0]
    return [gtsam.Pose3(gtsam.Rot3(estimate.world_R_rx[i]), estimate.world_t_rx[i]) for i in held]


def solve_batched(problem: BatchProblem, starts: Sequence[gtsam.Pose3] | BatchState, *,
                  max_iterations: int = 50, relative_tolerance: float = 1e-12,
                  absolute_tolerance: float = 1e-28, step_tolerance: float = 1e-13,
                  covariances: bool = False,
                  velocities: NDArray[np.float64] | None = None,
                  held_out: bool = False) -> BatchSolution:
    """Levenberg-Marquardt on the batched problem from ``starts`` (poses and ``velocities``,
    (K, 3) m/s, default from rest; or a whole :class:`BatchState`), with the stopping rules of
    :func:`~qada_gtsam.graphs.solver.levenberg_marquardt`. With ``covariances`` the poses'
    marginals, and with ``held_out`` also each pose without its own epoch's measurement
    (:func:`~qada_gtsam.smoothing.leave_one_out.held_out_poses`), from each epoch's own terms at
    the solution, computed again chunk by chunk once the band is released (kept from the last
    linearization, they were 60 MB more at an hour's peak)."""
    if isinstance(starts, BatchState):
        state = starts
    else:
        state = BatchState(np.array([pose.rotation().matrix() for pose in starts]),
                           np.array([np.asarray(pose.translation()) for pose in starts]),
                           np.zeros((len(starts), 3)) if velocities is None
                           else np.array(velocities, dtype=float).reshape(len(starts), 3))

    def evaluate(candidate: BatchState) -> tuple[float, BatchSystem]:
        system = problem.linearize(candidate)  # the next step's system, if it is accepted
        return system.cost, system

    outcome = damped_loop(state, problem.cost(state), linearize=problem.linearize,
                          solve=BatchSystem.step, consumes_system=True,
                          linearizes_on_evaluate=True,
                          retract=lambda current, step: current.retract(step),
                          evaluate=evaluate,
                          largest_step=lambda step: float(np.max(np.abs(step))),
                          max_iterations=max_iterations, relative_tolerance=relative_tolerance,
                          absolute_tolerance=absolute_tolerance, step_tolerance=step_tolerance,
                          initial_damping=INITIAL_DAMPING)
    state, system = outcome.state, outcome.system
    report = (outcome.iterations, outcome.cost, outcome.converged, outcome.reason)
    outcome = None
    marginals = held = None
    if covariances:  # the loop's last linearization is at the solution
        marginals = marginal_blocks(system if system is not None else problem.linearize(state),
                                    keep=6)  # (K, 6, 6), no list
    system = None  # the band released before the poses' objects are made (35 MB an hour)
    poses = [gtsam.Pose3(gtsam.Rot3(rotation), position)
             for rotation, position in zip(state.rotations, state.positions, strict=True)]
    if held_out and marginals is not None:  # each chunk's own terms after the band is gone
        held = []
        for start in range(0, len(poses), CHUNK_EPOCHS):
            rows = slice(start, min(start + CHUNK_EPOCHS, len(poses)))
            information, gradient, _ = problem.own_terms(state, rows)
            # the deletion's r = W (t - mu) is -e
            held += held_out_poses(poses[rows], marginals[rows], information, -gradient)
    return BatchSolution(poses, state.velocities, *report, marginals, held)


def parameter_sensitivities(problem: BatchProblem, poses: Sequence[gtsam.Pose3],
                            velocities: NDArray[np.float64],
                            columns: Sequence[int]) -> NDArray[np.float64]:
    """``S = -H_xx^-1 H_x,theta``: how the smoothed poses move with the entries ``columns`` of
    the model vector ``problem.k`` (held fixed by the smoother), at the solution ``poses``,
    ``velocities`` (K, 3). The same banded normal matrix as the solve, undamped, with one
    right-hand side per entry (:mod:`~qada_gtsam.assessment.consider`); linear in the epochs.

    Returns
    -------
    ndarray, shape (K, 6, len(columns))
        Per pose, in its tangent ``[omega, v]`` per unit of each entry.
    """
    state = BatchState(np.array([pose.rotation().matrix() for pose in poses]),
                   np.array([np.asarray(pose.translation()) for pose in poses]),
                   np.asarray(velocities, dtype=np.float64).reshape(-1, 3))
    return linearized_sensitivities(problem, state, columns)


def linearized_sensitivities(problem, state, columns: Sequence[int]) -> NDArray[np.float64]:
    """``S = -H_xx^-1 H_x,theta`` of a banded problem (``problem.count`` epochs of
    ``problem.block`` unknowns, ``problem.linearize(state, on_chunk)``) at ``state``, for the
    model vector's entries ``columns``: the first 6 unknowns of each epoch (its pose's tangent)
    per unit of each entry, (K, 6, E)."""
    columns = list(columns)
    coupling = np.zeros((problem.count, problem.block, len(columns)))

    def collect(rows: slice, error, d_pose, d_k) -> None:
        pose_rows = d_pose.reshape(d_pose.shape[0], -1, 6)
        parameter_rows = d_k[..., columns].reshape(d_k.shape[0], -1, len(columns))
        coupling[rows, :6] += np.einsum("bri,brj->bij", pose_rows, parameter_rows)

    system = problem.linearize(state, on_chunk=collect)
    solved = system.solve(-coupling.reshape(-1, len(columns)))
    if solved is None:
        raise np.linalg.LinAlgError("the normal matrix is not positive definite")
    return solved.reshape(problem.count, problem.block, len(columns))[:, :6].copy()
