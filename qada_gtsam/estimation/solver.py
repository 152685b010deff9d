"""Levenberg-Marquardt over a GTSAM factor graph, written as a short loop of
``graph.linearize`` / ``GaussianFactorGraph.optimize`` / ``Values.retract``.

DESIGN section 5: GTSAM's own optimizers hand each Python ``CustomFactor`` a copy of the whole
``Values``, which makes every callback cost time proportional to the number of variables; this loop
gives the same answer without that. Damping is Marquardt's: ``lambda * diag(A^T A)`` per variable
(scale-free between radians, metres and millimetre-sized intrinsics).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

_LAMBDA_START = 1e-4
_LAMBDA_MAX = 1e12
_DIAGONAL_FLOOR = 1e-12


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
        block = np.diag(np.sqrt(damping * np.maximum(values, _DIAGONAL_FLOOR)))
        damped.add(gtsam.JacobianFactor(key, block, np.zeros(values.size),
                                        gtsam.noiseModel.Unit.Create(values.size)))
    return damped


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
    start = cost
    if not np.isfinite(cost):
        return SolveReport(values, 0, start, cost, False, "non-finite cost at the initial estimate")
    damping = _LAMBDA_START
    for iteration in range(1, max_iterations + 1):
        if cost <= absolute_tolerance:
            return SolveReport(values, iteration - 1, start, cost, True, "cost at zero")
        linear = graph.linearize(values)
        diagonal = _hessian_diagonal(linear, dims)
        while True:
            try:
                delta = _damped(linear, diagonal, damping).optimize()
            except RuntimeError:  # gtsam.IndeterminateSystemException: damp more
                delta = None
            if delta is not None:
                candidate = values.retract(delta)
                new_cost = graph.error(candidate)
                if np.isfinite(new_cost) and new_cost <= cost:
                    break
            damping *= 10.0
            if damping > _LAMBDA_MAX:
                return SolveReport(values, iteration, start, cost, True,
                                   "no step decreases the cost further")
        decrease = cost - new_cost
        values, cost = candidate, new_cost
        damping = max(damping / 10.0, 1e-12)
        if decrease <= relative_tolerance * max(cost + decrease, 1e-300):
            return SolveReport(values, iteration, start, cost, True, "relative decrease below tolerance")
        if max(float(np.max(np.abs(delta.at(key)))) for key in keys) <= step_tolerance:
            return SolveReport(values, iteration, start, cost, True, "step below tolerance")
    return SolveReport(values, max_iterations, start, cost, False,
                       f"no convergence in {max_iterations} iterations")


def _is_pose(values: gtsam.Values, key: int) -> bool:
    try:
        values.atPose3(key)
    except RuntimeError:
        return False
    return True
