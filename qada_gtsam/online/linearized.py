"""Python factors linearized outside GTSAM's incremental solvers, so that their cost stays flat.

ISAM2 and the fixed-lag smoother linearize a factor with their whole ``Values``; a Python
``CustomFactor`` then receives a copy of every variable of the log (DESIGN, "Measured on the
gtsam 4.3.0 wheel"), and its cost grows with the log: 0.6 ms per epoch in the first 12 s of an
office log, 12 ms after 2 minutes (measured with ISAM2 and the constant-velocity prior).

:class:`LocalLinearizer` linearizes each new factor itself, at a ``Values`` that holds only the
factor's own variables (the start of the new ones, the latest estimate of the others), and hands
the solver GTSAM's ``LinearContainerFactor`` of the result: a nonlinear factor that GTSAM
evaluates in C++ without calling Python again. The factor is linearized once, at the prediction,
as ISAM2 did before with its default relinearization threshold (0.1 rad or m, which the pose of a
tracked epoch does not move by; the velocities of the first second did, the only difference from
the tracks of before, BENCHMARKS section 6).
"""

from __future__ import annotations

from collections.abc import Iterable

import gtsam
import numpy as np

_POSE_SYMBOL = ord("x")
_BIAS_SYMBOL = ord("b")


def is_pose_key(key: int) -> bool:
    """Whether ``key`` is a pose (``Pose3``) key."""
    return gtsam.Symbol(key).chr() == _POSE_SYMBOL


def is_bias_key(key: int) -> bool:
    """Whether ``key`` is an IMU bias (``imuBias.ConstantBias``) key; every variable that is
    neither a pose nor a bias is a vector."""
    return gtsam.Symbol(key).chr() == _BIAS_SYMBOL


def value_at(values: gtsam.Values, key: int):
    """The value of ``key`` in ``values``, of its kind (pose, bias or vector)."""
    if is_pose_key(key):
        return values.atPose3(key)
    if is_bias_key(key):
        return values.atConstantBias(key)
    return values.atVector(key)


def estimate_of(solver, key: int):
    """The solver's (ISAM2's or the fixed-lag smoother's) estimate of ``key``, of its kind."""
    if is_pose_key(key):
        return solver.calculateEstimatePose3(key)
    if is_bias_key(key):
        return solver.calculateEstimateConstantBias(key)
    return solver.calculateEstimateVector(key)


def dimension_of(value) -> int:
    """Tangent dimension of a pose (6), a bias (6) or a vector (its size)."""
    if isinstance(value, gtsam.Pose3 | gtsam.imuBias.ConstantBias):
        return 6
    return int(np.asarray(value).size)


class LocalLinearizer:
    """Turns factor graphs into ``LinearContainerFactor`` graphs (module docstring).

    The latest estimate of every variable a new factor may touch is remembered with
    :meth:`remember`; a key not remembered is read from the solver.
    """

    def __init__(self) -> None:
        self.latest: dict[int, gtsam.Pose3 | np.ndarray] = {}

    def remember(self, key: int, value: gtsam.Pose3 | np.ndarray) -> None:
        """Record the latest estimate of ``key``."""
        self.latest[int(key)] = value

    def forget(self, keys: Iterable[int]) -> None:
        """Drop ``keys`` (variables no later factor touches)."""
        for key in keys:
            self.latest.pop(int(key), None)

    def linearized(self, graph: gtsam.NonlinearFactorGraph, new_values: gtsam.Values,
                   solver: object | None = None) -> gtsam.NonlinearFactorGraph:
        """``graph`` with each factor replaced by its linearization at its own variables.

        Parameters
        ----------
        graph : gtsam.NonlinearFactorGraph
        new_values : gtsam.Values
            Start values of the variables the solver does not hold yet.
        solver : gtsam.ISAM2 or gtsam.IncrementalFixedLagSmoother, optional
            Where to read an old variable that was not remembered.
        """
        out = gtsam.NonlinearFactorGraph()
        for index in range(graph.size()):
            factor = graph.at(index)
            local = gtsam.Values()
            for key in factor.keys():
                value = (value_at(new_values, key) if new_values.exists(key)
                         else self._current(key, solver))
                local.insert(key, value)
            out.add(gtsam.LinearContainerFactor(factor.linearize(local), local))
        return out

    def _current(self, key: int, solver: object | None) -> gtsam.Pose3 | np.ndarray:
        if key in self.latest:
            return self.latest[key]
        if solver is None:
            raise KeyError(f"no estimate of {gtsam.DefaultKeyFormatter(key)} to linearize at")
        return estimate_of(solver, key)
