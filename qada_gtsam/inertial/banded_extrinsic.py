"""The receiver-IMU extrinsic and time offset on the banded batch path
(:mod:`~qada_gtsam.inertial.extrinsic_calibration`'s graph, solved as
:mod:`~qada_gtsam.inertial.banded` solves the inertial smoother).

The inertial smoother's problem gains two shared variables: the extrinsic ``C = imu_T_rx``
(a ``Pose3``, GTSAM's chart) and the time offset's change ``delta`` (s). An epoch's receiver
pose is ``X Exp(-delta xi) C`` with ``xi = [omega, R^T v]`` the body's twist (the gyro at the
epoch and the IMU's velocity), as
:func:`~qada_gtsam.factors.normdiff_factors.extrinsic_factor` has it: its QADA factor touches
the epoch's pose and velocity and the two shared variables. The normal matrix is block-arrow:
the epochs' block-tridiagonal part, the 7 shared unknowns as its border, eliminated by
:func:`~qada_gtsam.smoothing.banded_algebra.arrow_step`; their joint covariance is the inverse
of the Schur complement. The priors on the two are GTSAM's own factors, evaluated once per
linearization.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.graphs.solver import LoopOutcome
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.inertial.banded import InertialBatchProblem
from qada_gtsam.inertial.preintegrated import STATE, NavigationStates, PreintegratedIntervals
from qada_gtsam.model import se3, so3
from qada_gtsam.smoothing.banded_algebra import INITIAL_DAMPING, arrow_loop, arrow_step

#: Shared unknowns: the extrinsic's tangent (rotation, translation) and the offset's change.
SHARED = 7


@dataclass
class ExtrinsicState(NavigationStates):
    """The IMU's states, the extrinsic ``imu_T_rx`` and the offset's change ``delta`` (s)."""

    extrinsic: gtsam.Pose3 = field(default_factory=gtsam.Pose3)
    delta: float = 0.0

    def retract(self, step) -> ExtrinsicState:
        """``step`` = (the epochs' (K, 15), the shared (7,))."""
        epochs, shared = step
        moved = NavigationStates.retract(self, epochs)
        return ExtrinsicState(moved.rotations, moved.positions, moved.velocities, moved.biases,
                              self.extrinsic.retract(shared[:6]),
                              self.delta + float(shared[6]))


def _pose_adjoint(rotations: NDArray[np.float64],
                  translations: NDArray[np.float64]) -> NDArray[np.float64]:
    """``Ad(T^-1)`` of poses ``T`` (B, 6, 6), tangent ``[omega, v]``."""
    rotations_t = np.swapaxes(rotations, 1, 2)
    adjoint = np.zeros((rotations.shape[0], 6, 6))
    adjoint[:, :3, :3] = adjoint[:, 3:, 3:] = rotations_t
    adjoint[:, 3:, :3] = -rotations_t @ so3.skew(translations)
    return adjoint


class ExtrinsicBatchProblem(InertialBatchProblem):
    """The calibration's problem (module docstring): :class:`InertialBatchProblem` with the
    QADA factors of :func:`~qada_gtsam.factors.normdiff_factors.extrinsic_factor` (weights at
    the measured ``t``, every LED, as the graph's), ``omegas`` (K, 3) the gyro at each epoch
    (rad/s), and GTSAM's priors on the extrinsic (at ``prior_extrinsic``, ``extrinsic_std``
    rad and m) and on ``delta`` (at ``prior_delta``, ``offset_std`` s)."""

    def __init__(self, epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 receiver: ReceiverSpec, k: NDArray[np.float64],
                 intervals: PreintegratedIntervals, spec: ImuSpec,
                 motion: ConstantVelocityPrior, omegas: NDArray[np.float64],
                 extrinsic_prior: gtsam.PriorFactorPose3,
                 offset_prior: gtsam.PriorFactorVector) -> None:
        super().__init__(epochs, stamps_ns, receiver, k, gtsam.Pose3(), intervals, spec,
                         motion)
        self.omegas = np.asarray(omegas, dtype=np.float64)
        self.extrinsic_prior, self.offset_prior = extrinsic_prior, offset_prior

    def measurements(self, state: ExtrinsicState, rows: slice, jacobians: bool):
        """The QADA residuals of epochs ``rows`` (B, N, 2) and with ``jacobians`` their
        derivatives for each epoch's pose and velocity (B, N, 2, 9) and for the shared
        unknowns (B, N, 2, 7)."""
        rotation, position = state.rotations[rows], state.positions[rows]
        velocity = state.velocities[rows]
        twist = np.concatenate([self.omegas[rows],
                                np.einsum("bji,bj->bi", rotation, velocity)], axis=1)
        shift_r, shift_t = se3.exp(-state.delta * twist)
        extrinsic_r = state.extrinsic.rotation().matrix()
        extrinsic_t = np.asarray(state.extrinsic.translation())
        moved_r = shift_r @ extrinsic_r  # Exp(-delta xi) C
        moved_t = shift_t + shift_r @ extrinsic_t
        world_r = rotation @ moved_r
        world_t = position + (rotation @ moved_t[..., None])[..., 0]
        error, d_rx, _ = self.receiver_residuals(world_r, world_t, rows, jacobians)
        if not jacobians:
            return error, None, None
        to_rx = state.extrinsic.inverse().AdjointMap()
        # through the twist: Exp(-delta (xi + d)) = Exp(-delta xi) Exp(-delta J_r d); its body
        # velocity R^T v turns with the attitude, d(R^T v)/d theta = [R^T v]x
        through = (-state.delta * to_rx) @ se3.exp_derivative(-state.delta * twist)  # (B, 6, 6)
        turn = np.zeros_like(through)
        turn[:, 3:, :3] = so3.skew(twist[:, 3:])
        d_body = _pose_adjoint(moved_r, moved_t) + through @ turn  # (B, 6, 6)
        d_velocity = through[:, :, 3:] @ np.swapaxes(rotation, 1, 2)  # (B, 6, 3)
        d_state = np.concatenate([d_rx @ d_body[:, None], d_rx @ d_velocity[:, None]], axis=-1)
        d_shared = np.concatenate([d_rx, -(d_rx @ (to_rx @ twist[..., None])[:, None])],
                                  axis=-1)
        return error, d_state, d_shared

    def _shared_priors(self, state: ExtrinsicState, jacobians: bool):
        """The priors' whitened errors (7,) and with ``jacobians`` their derivative (7, 7),
        from GTSAM's factors linearized at ``state``."""
        values = gtsam.Values()
        values.insert(self.extrinsic_prior.keys()[0], state.extrinsic)
        values.insert(self.offset_prior.keys()[0], np.array([state.delta]))
        errors, derivative = np.zeros(SHARED), np.zeros((SHARED, SHARED))
        for factor, rows in ((self.extrinsic_prior, slice(0, 6)), (self.offset_prior, slice(6, 7))):
            matrix, negative_error = factor.linearize(values).jacobian()
            errors[rows], derivative[rows, rows] = -negative_error, matrix
        return errors, derivative if jacobians else None

    def cost(self, state: ExtrinsicState) -> float:
        errors, _ = self._shared_priors(state, False)
        return InertialBatchProblem.cost(self, state) + 0.5 * float(errors @ errors)

    def linearize_arrow(self, state: ExtrinsicState):
        """The arrow system: the epochs' system, their coupling (15K, 7) to the shared
        unknowns, the shared block (7, 7) and its gradient (7,)."""
        coupling = np.zeros((self.count, STATE, SHARED))
        shared = np.zeros((SHARED, SHARED))
        shared_gradient = np.zeros(SHARED)

        def collect(rows: slice, error, d_state, d_shared) -> None:
            nonlocal shared, shared_gradient
            count = error.shape[0]
            flat_state = d_state.reshape(count, -1, 9)
            flat_shared = d_shared.reshape(count, -1, SHARED)
            flat_error = error.reshape(count, -1)
            coupling[rows, :9] += np.swapaxes(flat_state, 1, 2) @ flat_shared
            shared = shared + np.einsum("bri,brj->ij", flat_shared, flat_shared)
            shared_gradient = shared_gradient + np.einsum("bri,br->i", flat_shared, flat_error)

        system = InertialBatchProblem.linearize(self, state, on_chunk=collect)
        errors, derivative = self._shared_priors(state, True)
        shared += derivative.T @ derivative
        shared_gradient += derivative.T @ errors
        system.cost += 0.5 * float(errors @ errors)
        return system, coupling.reshape(-1, SHARED), shared, shared_gradient


def solve_extrinsic_banded(problem: ExtrinsicBatchProblem, start: ExtrinsicState, *,
                           max_iterations: int = 50
                           ) -> tuple[LoopOutcome, NDArray[np.float64]]:
    """Levenberg-Marquardt on the arrow system from ``start`` (the graph's stopping rules), and
    the shared unknowns' joint covariance (7, 7) at the solution (NaN when the log leaves the
    system indefinite)."""

    outcome = arrow_loop(start, problem.cost(start), problem.linearize_arrow, problem.cost,
                         max_iterations=max_iterations, relative_tolerance=1e-10,
                         absolute_tolerance=1e-12, initial_damping=INITIAL_DAMPING)
    solved = arrow_step(problem.linearize_arrow(outcome.state), 0.0)
    covariance = np.full((SHARED, SHARED), np.nan)
    if solved is not None:
        schur = solved[1]
        eigenvalues = np.linalg.eigvalsh(schur)
        if eigenvalues[0] > 1e-11 * eigenvalues[-1]:  # as GTSAM's indeterminate test, roughly
            covariance = np.linalg.inv(schur)
    return outcome, covariance

