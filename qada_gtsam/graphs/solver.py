"""Levenberg-Marquardt over a GTSAM factor graph, written as a short loop of
``graph.linearize`` / ``GaussianFactorGraph.optimize`` / ``Values.retract``.

DESIGN section 5: GTSAM's own optimizers hand each Python ``CustomFactor`` a copy of the whole
``Values``, which makes every callback cost time proportional to the number of variables; this loop
gives the same answer without that. Damping is Marquardt's: ``lambda * diag(A^T A)`` per variable
(scale-free between radians, metres and millimetre-sized intrinsics).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

_LAMBDA_START = 1e-4
_LAMBDA_MAX = 1e12
#: Floor of the Marquardt damping diagonal (a variable without information).
DIAGONAL_FLOOR = 1e-12


@dataclass(frozen=True)
class SolveReport:
    """Outcome of :func:`levenberg_marquardt`.

    Attributes
    ----------
    values : gtsam.Values
        The final estimate.
    iterations : int
        Accepted and rejected steps taken.
    initial_cost, final_cost : float
        ``0.5 * sum of squared whitened residuals`` before and after.
    converged : bool
        The relative cost decrease fell below the tolerance, or no step could decrease it further.
    reason : str
        Why it stopped.
    """

    values: gtsam.Values
    iterations: int
    initial_cost: float
    final_cost: float
    converged: bool
    reason: str


def _hessian_diagonal(linear: gtsam.GaussianFactorGraph, dims: dict[int, int]) -> dict[int, np.ndarray]:
    """``diag(A^T A)`` per variable, accumulated factor by factor (no dense system)."""
    diagonal = {key: np.zeros(size) for key, size in dims.items()}
    for index in range(linear.size()):
        factor = linear.at(index)
        if factor is None:
            continue
        matrix, _ = factor.jacobian()
        squares = np.einsum("ij,ij->j", matrix, matrix)
        offset = 0
        for key in factor.keys():
            size = dims[int(key)]
            diagonal[int(key)] += squares[offset:offset + size]
            offset += size
    return diagonal


def _damped(linear: gtsam.GaussianFactorGraph, diagonal: dict[int, np.ndarray],
            damping: float) -> gtsam.GaussianFactorGraph:
    """``linear`` plus ``sqrt(lambda diag(A^T A))`` priors on every variable."""
    damped = gtsam.GaussianFactorGraph()
    damped.push_back(linear)
    for key, values in diagonal.items():
        block = np.diag(np.sqrt(damping * np.maximum(values, DIAGONAL_FLOOR)))
        damped.add(gtsam.JacobianFactor(key, block, np.zeros(values.size),
                                        gtsam.noiseModel.Unit.Create(values.size)))
    return damped


@dataclass(frozen=True)
class LoopOutcome:
    """Where :func:`damped_loop` stopped: the state, steps taken, cost, and why; with
    ``linearizes_on_evaluate``, the system linearized at that state when the loop has it (else
    ``None``)."""

    state: Any
    iterations: int
    cost: float
    converged: bool
    reason: str
    system: Any = None


def damped_loop(state: Any, cost: float, *, linearize: Callable[[Any], Any],
                solve: Callable[[Any, float], Any | None], retract: Callable[[Any, Any], Any],
                evaluate: Callable[[Any], float], largest_step: Callable[[Any], float],
                max_iterations: int = 100, relative_tolerance: float = 1e-12,
                absolute_tolerance: float = 1e-28, step_tolerance: float = 1e-13,
                initial_damping: float = _LAMBDA_START,
                consumes_system: bool = False,
                linearizes_on_evaluate: bool = False) -> LoopOutcome:
    """Levenberg-Marquardt's loop on any problem representation (module docstring's rules).

    ``linearize(state)`` gives the system at ``state``; ``solve(system, damping)`` the damped
    step, or ``None`` when the damped system cannot be solved (more damping);
    ``retract(state, step)`` the candidate; ``evaluate(state)`` its cost; ``largest_step(step)``
    its largest tangent component (rad, m). A candidate is accepted when its cost does not
    increase; damping (from ``initial_damping``) then falls tenfold, else rises tenfold up to
    :data:`_LAMBDA_MAX`. With ``consumes_system`` a solve uses the system up (a factorization
    in place), and every retry with more damping linearizes again. With
    ``linearizes_on_evaluate``, ``evaluate`` gives ``(cost, system)``: the candidate's
    linearization, which an accepted candidate's next step uses (one linearization per accepted
    step instead of a linearization and a cost), and which the outcome carries at the end (the
    marginals' system, no further linearization).
    """
    damping = initial_damping
    system = None  # the linearization at state, when its evaluation made it
    for iteration in range(1, max_iterations + 1):
        if cost <= absolute_tolerance:
            return LoopOutcome(state, iteration - 1, cost, True, "cost at zero", system)
        if system is None:
            system = linearize(state)
        while True:
            step = solve(system, damping)
            if consumes_system:  # used up: released before the candidate's linearization
                system = None
            candidate_system = None
            if step is not None:
                candidate = retract(state, step)
                new_cost = evaluate(candidate)
                if linearizes_on_evaluate:
                    new_cost, candidate_system = new_cost
                if np.isfinite(new_cost) and new_cost <= cost:
                    break
            candidate_system = None
            damping *= 10.0
            if damping > _LAMBDA_MAX:
                return LoopOutcome(state, iteration, cost, True,
                                   "no step decreases the cost further")
            if consumes_system:
                system = linearize(state)
        # the consumed system released before the next linearization: two systems of an
        # hour-long log at once were the banded smoothers' peak memory
        system = candidate_system
        candidate_system = None
        decrease = cost - new_cost
        state, cost = candidate, new_cost
        damping = max(damping / 10.0, 1e-12)
        if decrease <= relative_tolerance * max(cost + decrease, 1e-300):
            return LoopOutcome(state, iteration, cost, True, "relative decrease below tolerance",
                               system)
        if largest_step(step) <= step_tolerance:
            return LoopOutcome(state, iteration, cost, True, "step below tolerance", system)
    return LoopOutcome(state, max_iterations, cost, False,
                       f"no convergence in {max_iterations} iterations", system)


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, *,
                        max_iterations: int = 100, relative_tolerance: float = 1e-12,
                        absolute_tolerance: float = 1e-28, step_tolerance: float = 1e-13) -> SolveReport:
    """Minimize ``graph.error`` from ``initial`` (see the module docstring).

    Parameters
    ----------
    graph : gtsam.NonlinearFactorGraph
    initial : gtsam.Values
    max_iterations : int
        Steps (accepted or rejected) before giving up.
    relative_tolerance : float
        Stop when an accepted step decreases the cost by less than this fraction.
    absolute_tolerance : float
        Stop when the cost is below this (noise-free data).
    step_tolerance : float
        Stop when no tangent component of an accepted step exceeds this (rad, m).

    A damped system that GTSAM finds indeterminate counts as a rejected step (more damping).
    """
    values = gtsam.Values(initial)
    keys = sorted(int(key) for key in values.keys())
    dims = {key: values.atPose3(key).Dim() if _is_pose(values, key) else values.atVector(key).size
            for key in keys}
    cost = graph.error(values)
    if not np.isfinite(cost):
        return SolveReport(values, 0, cost, cost, False, "non-finite cost at the initial estimate")

    def linearize(state: gtsam.Values):
        linear = graph.linearize(state)
        return linear, _hessian_diagonal(linear, dims)

    def solve(system, damping: float) -> gtsam.VectorValues | None:
        try:
            return _damped(*system, damping).optimize()
        except RuntimeError:  # gtsam.IndeterminateSystemException: damp more
            return None

    outcome = damped_loop(
        values, cost, linearize=linearize, solve=solve,
        retract=lambda state, delta: state.retract(delta), evaluate=graph.error,
        largest_step=lambda delta: max(float(np.max(np.abs(delta.at(key)))) for key in keys),
        max_iterations=max_iterations, relative_tolerance=relative_tolerance,
        absolute_tolerance=absolute_tolerance, step_tolerance=step_tolerance)
    return SolveReport(outcome.state, outcome.iterations, cost, outcome.cost, outcome.converged,
                       outcome.reason)


def _is_pose(values: gtsam.Values, key: int) -> bool:
    try:
        values.atPose3(key)
    except RuntimeError:
        return False
    return True
