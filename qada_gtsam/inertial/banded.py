"""The inertial smoother on the banded batch path: time and memory linear in the log.

The graph of :mod:`~qada_gtsam.inertial.graph` (per QADA epoch the IMU's pose, world velocity
and bias; GTSAM's ``CombinedImuFactor`` between consecutive epochs, or the constant-velocity
prior and a bias random walk where the IMU does not cover the interval; the QADA factors on the
receiver pose ``world_T_imu * imu_T_rx``; priors on the first velocity and bias) couples each
epoch only to its neighbours: its normal matrix is block-tridiagonal with :data:`STATE` = 15
unknowns per epoch. Here every factor is evaluated for all epochs at once, in chunks: the QADA
factors by :func:`~qada_gtsam.factors.normdiff.whitened_residuals` (the function the GTSAM
factors call), the IMU's by :func:`~qada_gtsam.inertial.preintegrated.imu_errors` (GTSAM's
error with exact Jacobians, on GTSAM's preintegration), the motion prior by
:func:`~qada_gtsam.factors.motion.constant_velocity_errors`. The normal equations are solved by
a banded Cholesky in place (:class:`~qada_gtsam.smoothing.banded_algebra.BatchSystem`) inside
the graphs' Levenberg-Marquardt loop (:func:`~qada_gtsam.graphs.solver.damped_loop`), and the
poses' marginals are the diagonal blocks of the inverse by the Rauch-Tung-Striebel recursion
(:func:`~qada_gtsam.smoothing.banded_algebra.marginal_blocks`).

GTSAM's graph stays the reference (``solver="graph"``); the tests hold the two to the same
poses. This path serves point sources (no luminaire radii); :func:`smooth_inertial` takes the
graph otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty, with_consider
from qada_gtsam.assessment.dark_rule import DARK_RULE_MARGIN_STDS, at_reference
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import (
    ConstantVelocityPrior,
    constant_velocity_errors,
    constant_velocity_jacobians,
)
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.graphs.solver import LoopOutcome, damped_loop
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.imu.validation import ImuValidation
from qada_gtsam.inertial.graph import SOLVES, InertialTrack
from qada_gtsam.inertial.preintegrated import (
    NAV,
    STATE,
    NavigationStates,
    PreintegratedIntervals,
    imu_errors,
)
from qada_gtsam.inertial.preintegration import INITIAL_SPEED_STD
from qada_gtsam.per_epoch.padding import pad_epochs
from qada_gtsam.smoothing.banded_algebra import (
    CHUNK_EPOCHS,
    INITIAL_DAMPING,
    BatchSystem,
    marginal_blocks,
)
from qada_gtsam.smoothing.batch_smoother import (
    StepWhiteners,
    linearized_sensitivities,
    own_measurement_terms,
    padded_residuals,
)


def receiver_poses(state: NavigationStates, imu_T_rx: gtsam.Pose3
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``world_T_rx = world_T_imu imu_T_rx`` of every state: rotations (B, 3, 3) and positions
    (B, 3), m."""
    rotations = state.rotations
    return (rotations @ imu_T_rx.rotation().matrix(),
            state.positions + rotations @ np.asarray(imu_T_rx.translation()))


def bias_walk_sigmas(spec: ImuSpec, dt: NDArray[np.float64]) -> NDArray[np.float64]:
    """The bias random walk's std over intervals ``dt`` (M,) s, shape (M, 6) (accelerometer,
    gyroscope), floored as :func:`~qada_gtsam.inertial.preintegration.bias_walk`'s."""
    walk = np.concatenate([np.full(3, spec.accelerometer_random_walk),
                           np.full(3, spec.gyroscope_random_walk)])
    return np.maximum(np.sqrt(dt)[:, None] * walk, 1e-9)


class InertialBatchProblem:
    """The inertial smoother's problem of one log (module docstring).

    Parameters
    ----------
    epochs : sequence of EpochObservation
        At an absolute noise level, with the LEDs the smoother uses.
    stamps_ns : ndarray of int64, shape (K,)
    receiver : ReceiverSpec
    k : ndarray
        The receiver's model vector (held fixed).
    imu_T_rx : gtsam.Pose3
        The receiver in the IMU's frame.
    intervals : PreintegratedIntervals
        The K - 1 intervals' preintegrated IMU.
    spec : ImuSpec
        Bias priors and random walks.
    motion : ConstantVelocityPrior
        For the intervals the IMU does not cover.
    weights_mu : sequence of ndarray (N_i, 2) or None, optional
        Where each epoch's ``Sigma`` is evaluated (default: at the measured ``t``).
    level_floor : LevelFloor, optional
        A prior on every receiver pose's height (and tilt): a ground robot's
        (:mod:`~qada_gtsam.factors.level_floor`).
    """

    def __init__(self, epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 receiver: ReceiverSpec, k: NDArray[np.float64], imu_T_rx: gtsam.Pose3,
                 intervals: PreintegratedIntervals, spec: ImuSpec,
                 motion: ConstantVelocityPrior,
                 weights_mu: Sequence[NDArray[np.float64] | None] | None = None,
                 level_floor: LevelFloor | None = None) -> None:
        self.count = len(epochs)
        self.level_floor = level_floor
        self.k = k
        self.aperture_radius = receiver.aperture_radius
        self.padded = pad_epochs(epochs, k, receiver, Weighting.SIGMA, weights_mu,
                                 image_points=False)
        self.imu_T_rx = imu_T_rx
        self.adjoint = imu_T_rx.inverse().AdjointMap()  # xi_rx = Ad_{rx_T_imu} xi_imu
        self.intervals = intervals
        dt = np.diff(np.asarray(stamps_ns, dtype=np.int64)) * 1e-9
        self.uncovered = np.flatnonzero(~intervals.covered)
        uncovered_dt = dt[self.uncovered]
        self.step_whiteners = StepWhiteners.of(motion, uncovered_dt)
        self.uncovered_dt = uncovered_dt
        self.walk_whiteners = 1.0 / bias_walk_sigmas(spec, uncovered_dt)
        self.speed_information = 1.0 / INITIAL_SPEED_STD**2
        self.block = STATE
        self.bias_information = 1.0 / np.concatenate(
            [np.full(3, spec.accelerometer_bias_std), np.full(3, spec.gyroscope_bias_std)]) ** 2

    def receiver_residuals(self, world_R_rx: NDArray[np.float64],
                           world_t_rx: NDArray[np.float64], rows: slice, jacobians: bool,
                           led_positions: NDArray[np.float64] | None = None):
        """:func:`~qada_gtsam.smoothing.batch_smoother.padded_residuals` of epochs ``rows`` at
        the receiver poses given (and the LEDs at ``led_positions`` (B, N, 3), default the
        map's)."""
        return padded_residuals(self.padded, rows, world_R_rx, world_t_rx,
                                self.padded.led_positions[rows] if led_positions is None
                                else led_positions, self.k, self.aperture_radius, jacobians)

    def led_positions(self, state: NavigationStates, rows: slice) -> NDArray[np.float64]:
        """The LEDs' world positions in the epochs ``rows``, (B, N, 3) (the map's; a survey
        makes them variables)."""
        return self.padded.led_positions[rows]

    def floor_terms(self, state: NavigationStates, rows: slice, jacobians: bool):
        """The level floor's whitened errors of epochs ``rows`` at their receiver poses (B, r)
        and their derivatives for the IMU poses (B, r, 6) (``None`` without a floor)."""
        if self.level_floor is None:
            return None, None
        rotations, positions = receiver_poses(state.rows(rows), self.imu_T_rx)
        errors, d_rx = self.level_floor.errors(rotations, positions, jacobians)
        return errors, None if d_rx is None else d_rx @ self.adjoint

    def measurements(self, state: NavigationStates, rows: slice, jacobians: bool):
        """The QADA factors' whitened residuals of epochs ``rows`` (B, N, 2), and with
        ``jacobians`` their derivatives for the IMU poses (B, N, 2, 6) and the model vector
        (B, N, 2, P) (:meth:`receiver_residuals` at ``world_T_imu imu_T_rx``)."""
        rotations, positions = receiver_poses(state.rows(rows), self.imu_T_rx)
        error, d_rx, d_k = self.receiver_residuals(rotations, positions, rows, jacobians,
                                                   self.led_positions(state, rows))
        return error, None if d_rx is None else d_rx @ self.adjoint, d_k

    def own_terms(self, state: NavigationStates, rows: slice
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """The QADA factors' terms of the epochs ``rows`` at ``state``: ``J^T J`` (B, 6, 6) and
        ``J^T e`` (B, 6) for the IMU poses, and ``|e|^2`` (as the batch smoother's
        :meth:`~qada_gtsam.smoothing.batch_smoother.BatchProblem.own_terms`)."""
        error, d_pose, _ = self.measurements(state, rows, True)
        return own_measurement_terms(error, d_pose)

    def steps(self, state: NavigationStates, rows: slice, jacobians: bool):
        """The whitened errors of the intervals ``rows`` (from epoch i to i + 1), (B, 15), and
        with ``jacobians`` their derivatives for the states before and after (B, 15, 15): the
        IMU factor where covered, else the constant-velocity prior (first 9) and the bias walk
        (last 6)."""
        intervals = self.intervals
        indices = np.arange(self.count - 1)[rows]
        before, after = state.rows(indices), state.rows(indices + 1)
        solved = imu_errors(before, after, intervals.zeta[rows], intervals.zeta_d_bias[rows],
                            intervals.dt[rows], intervals.gravity, jacobians)
        errors, d_before, d_after = solved if jacobians else (solved, None, None)
        if jacobians:
            errors, d_before, d_after = intervals.whiten(rows, errors, (d_before, d_after))
        else:
            errors = intervals.whiten(rows, errors)[0]
        lo, hi = np.searchsorted(self.uncovered, [indices[0], indices[-1] + 1]) \
            if indices.size else (0, 0)
        if hi > lo:
            self._uncovered_steps(state, slice(lo, hi), indices[0], errors, d_before, d_after)
        return errors, d_before, d_after

    def _uncovered_steps(self, state, which: slice, first: int, errors, d_before, d_after):
        """Fill the uncovered intervals ``self.uncovered[which]`` into a chunk starting at
        interval ``first``: the constant-velocity prior and the bias walk."""
        index = self.uncovered[which]
        local = index - first
        before, after = state.rows(index), state.rows(index + 1)
        dt = self.uncovered_dt[which]
        whitener, walk = self.step_whiteners.of_steps(which), self.walk_whiteners[which]
        motion = constant_velocity_errors(before.rotations, before.positions, before.velocities,
                                          after.rotations, after.positions, after.velocities, dt)
        errors[local, :NAV] = np.einsum("kij,kj->ki", whitener, motion)
        errors[local, NAV:] = walk * (after.biases - before.biases)
        if d_before is None:
            return
        blocks = constant_velocity_jacobians(before.rotations, after.rotations, motion, dt)
        d_before[local], d_after[local] = 0.0, 0.0
        d_before[local, :NAV, :NAV] = whitener @ np.concatenate(blocks[:2], axis=-1)
        d_after[local, :NAV, :NAV] = whitener @ np.concatenate(blocks[2:], axis=-1)
        d_before[local, NAV:, NAV:] = -walk[:, :, None] * np.eye(6)
        d_after[local, NAV:, NAV:] = walk[:, :, None] * np.eye(6)

    def _priors(self, state: NavigationStates) -> float:
        return float(self.speed_information * np.sum(state.velocities[0] ** 2)
                     + np.sum(self.bias_information * state.biases[0] ** 2))

    def cost(self, state: NavigationStates) -> float:
        """``0.5 * sum of squared whitened residuals``, as ``graph.error``."""
        total = self._priors(state)
        for start in range(0, self.count, CHUNK_EPOCHS):
            rows = slice(start, start + CHUNK_EPOCHS)
            error, _, _ = self.measurements(state, rows, False)
            total += float(np.sum(error**2))
            floor, _ = self.floor_terms(state, rows, False)
            total += 0.0 if floor is None else float(np.sum(floor**2))
        for start in range(0, self.count - 1, CHUNK_EPOCHS):
            errors, _, _ = self.steps(state, slice(start, start + CHUNK_EPOCHS), False)
            total += float(np.sum(errors**2))
        return 0.5 * total

    def linearize(self, state: NavigationStates, on_chunk=None) -> BatchSystem:
        """The normal equations at ``state``: blocks (K, 15, 15), (K - 1, 15, 15), gradient
        (K, 15); ``on_chunk(rows, error, d_pose, d_k)`` sees each chunk of QADA residuals
        (:meth:`measurements`: their Jacobians for the first 6, or 9, unknowns of each epoch,
        and for the other variables)."""
        count = self.count
        system = BatchSystem(count, STATE)
        gradient = system.gradient
        total = self._priors(state)
        for start in range(0, count, CHUNK_EPOCHS):
            rows = slice(start, min(start + CHUNK_EPOCHS, count))
            error, d_pose, d_k = self.measurements(state, rows, True)
            if on_chunk is not None:
                on_chunk(rows, error, d_pose, d_k)
            width = d_pose.shape[-1]  # the pose's 6, or with the velocity 9
            flat_j = d_pose.reshape(d_pose.shape[0], -1, width)
            flat_e = error.reshape(error.shape[0], -1)
            flat_t = np.swapaxes(flat_j, 1, 2)
            system.add_diagonal_blocks(rows, flat_t @ flat_j)
            gradient[rows, :width] += (flat_t @ flat_e[..., None])[..., 0]
            total += float(np.sum(flat_e**2))
            floor, d_floor = self.floor_terms(state, rows, True)
            if floor is not None:  # not an epoch's own term
                d_floor_t = np.swapaxes(d_floor, 1, 2)
                system.add_diagonal_blocks(rows, d_floor_t @ d_floor)
                gradient[rows, :6] += (d_floor_t @ floor[..., None])[..., 0]
                total += float(np.sum(floor**2))
        for start in range(0, count - 1, CHUNK_EPOCHS):
            stop = min(start + CHUNK_EPOCHS, count - 1)
            rows, following = slice(start, stop), slice(start + 1, stop + 1)
            errors, before, after = self.steps(state, rows, True)
            before_t, after_t = np.swapaxes(before, 1, 2), np.swapaxes(after, 1, 2)
            system.add_diagonal_blocks(rows, before_t @ before)
            system.add_diagonal_blocks(following, after_t @ after)
            system.set_upper_blocks(rows, before_t @ after)
            gradient[rows] += (before_t @ errors[..., None])[..., 0]
            gradient[following] += (after_t @ errors[..., None])[..., 0]
            total += float(np.sum(errors**2))
        first = system.main_diagonal()[0]
        first[6:9] += self.speed_information
        gradient[0, 6:9] += self.speed_information * state.velocities[0]
        first[9:] += self.bias_information
        gradient[0, 9:] += self.bias_information * state.biases[0]
        system.cost = 0.5 * total
        return system


def solve_banded(problem: InertialBatchProblem, start: NavigationStates, *,
                 max_iterations: int = 50) -> LoopOutcome:
    """Levenberg-Marquardt on the banded problem from ``start``, with the stopping rules of
    GTSAM's optimizer in :func:`~qada_gtsam.inertial.graph.optimize` (relative decrease 1e-10,
    absolute error 1e-12)."""
    return damped_loop(start, problem.cost(start), linearize=problem.linearize,
                       solve=BatchSystem.step, consumes_system=True,
                       retract=lambda current, step: current.retract(step),
                       evaluate=problem.cost,
                       largest_step=lambda step: float(np.max(np.abs(step))),
                       max_iterations=max_iterations, relative_tolerance=1e-10,
                       absolute_tolerance=1e-12, initial_damping=INITIAL_DAMPING)


def banded_pose_covariances(problem: InertialBatchProblem, state: NavigationStates
                            ) -> NDArray[np.float64]:
    """The receiver poses' marginal covariances (K, 6, 6) (tangent ``[omega, v]``) at
    ``state``, from the IMU poses' by the extrinsic's adjoint."""
    blocks = marginal_blocks(problem.linearize(state), keep=6)
    return problem.adjoint @ blocks @ problem.adjoint.T


def banded_sensitivities(problem: InertialBatchProblem, state: NavigationStates,
                         columns: Sequence[int]) -> NDArray[np.float64]:
    """``S = -H_xx^-1 H_x,theta``: how the receiver poses move with the entries ``columns`` of
    the model vector held fixed (:mod:`~qada_gtsam.assessment.consider`), (K, 6, E)."""
    return problem.adjoint @ linearized_sensitivities(problem, state, columns)


def smooth_banded(epochs: Sequence[EpochObservation], stamps: NDArray[np.int64],
                  receiver: ReceiverSpec, k: NDArray[np.float64],
                  preintegrated: PreintegratedIntervals, spec: ImuSpec,
                  motion: ConstantVelocityPrior,
                  start: tuple[Sequence[gtsam.Pose3], NDArray[np.float64]], *,
                  max_iterations: int = 50, pose_covariances: bool = True,
                  consider: ParameterUncertainty | None = None,
                  validation: ImuValidation | None = None,
                  level_floor: LevelFloor | None = None) -> InertialTrack:
    """:func:`~qada_gtsam.inertial.graph.smooth_inertial` on the banded path: the same
    :data:`~qada_gtsam.inertial.graph.SOLVES` solves, each on the LEDs clear of the dark rule
    with ``Sigma`` at the last solve's poses, from ``start`` (IMU poses and velocities, zero
    biases; :func:`~qada_gtsam.inertial.graph.start_states`). ``epochs`` at an absolute noise
    level, ``k`` the model vector held fixed; ``level_floor`` a prior on every receiver pose's
    height (and tilt)."""
    rx_T_imu = gtsam.Pose3(spec.rx_T_imu)
    imu_T_rx = rx_T_imu.inverse()
    bodies, velocities = start
    state = NavigationStates(np.array([body.rotation().matrix() for body in bodies]),
                             np.array([np.asarray(body.translation()) for body in bodies]),
                             np.asarray(velocities, dtype=np.float64).reshape(-1, 3).copy(),
                             np.zeros((len(bodies), 6)))
    iterations, problem = 0, None
    for _ in range(SOLVES):  # LEDs and weights at the last solution (or the start)
        problem = None  # the last solve's arrays, before the next one's
        rotations, positions = receiver_poses(state, imu_T_rx)
        at = [gtsam.Pose3(gtsam.Rot3(rotation), position)
              for rotation, position in zip(rotations, positions, strict=True)]
        clear, weights, dark_dropped = at_reference(epochs, stamps, at, k,
                                                    receiver.aperture_radius, None,
                                                    DARK_RULE_MARGIN_STDS)
        problem = InertialBatchProblem(clear, stamps, receiver, k, imu_T_rx, preintegrated,
                                       spec, motion, weights, level_floor)
        outcome = solve_banded(problem, state, max_iterations=max_iterations)
        state, iterations = outcome.state, iterations + outcome.iterations
    rotations, positions = receiver_poses(state, imu_T_rx)
    poses = [gtsam.Pose3(gtsam.Rot3(rotation), position)
             for rotation, position in zip(rotations, positions, strict=True)]
    covariances = conditional = sensitivities = None
    if pose_covariances:
        if consider is not None:
            sensitivities = banded_sensitivities(problem, state, consider.selection.estimated)
        covariances = list(banded_pose_covariances(problem, state))
        if consider is not None:
            conditional = covariances
            covariances = with_consider(conditional, sensitivities, consider.covariance)
    return InertialTrack(poses, covariances, state.velocities, state.biases, iterations,
                         outcome.converged, outcome.reason,
                         int(np.count_nonzero(~preintegrated.covered)), validation,
                         dark_dropped, conditional, sensitivities)
