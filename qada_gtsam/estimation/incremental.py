"""The incremental solver behind the online trackers, at a cost per epoch that stays flat.

Two things made ISAM2 slower with every epoch tracked, and both are removed here:

- GTSAM linearizes a Python ``CustomFactor`` with a copy of all of its variables. Every factor
  now reaches the solver already linearized (:mod:`~qada_gtsam.estimation.linearized`), and
  relinearization is off: it could no longer change a factor.
- ISAM2 of the gtsam 4.3.0 wheel itself costs more per update as its Bayes tree deepens, and a
  chain of poses makes a tree as deep as the log is long: on C++ factors only (a ``Pose3`` chain
  of between factors and priors), an update took 0.04 ms at 1 000 poses and 1.2 ms at 11 000;
  marginalizing the oldest pose every update kept it at 0.03 ms.

So ``isam2`` holds :data:`ISAM2_HORIZON_S` seconds of history and marginalizes what is older,
through GTSAM's ``IncrementalFixedLagSmoother`` (which orders the variables so that the oldest are
leaves of the tree; marginalizing ISAM2's leaves by hand corrupted the tree once shared variables
were in it). With every factor linearized once the problem is linear and marginalizing is exact:
the online estimate of every epoch and its covariance are those of ISAM2 over the whole history,
to round-off (1e-13 rad/m on a 30 s office log). Only the smoothed trajectory differs: a pose older
than the horizon keeps the estimate it had when it left; on that log at 5 W the 5 s horizon moved
the smoothed poses by a median 0.003 and at most 0.16 of their filtered standard deviation. The
cost of an update grows with the horizon (median 0.9, 1.5, 1.9, 2.9 ms per epoch at 1, 3, 5,
10 s on a 50 Hz office log), not with the log. ``horizon_s=None`` is a plain ``gtsam.ISAM2`` over the whole
history, at a cost that grows. ``fixed-lag`` is the same solver at its lag.

The shared variables (intrinsics, LED gains) are never marginalized: their timestamps are
refreshed every update.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.estimation.linearized import LocalLinearizer
from qada_gtsam.factors.motion import pose_key

#: Seconds of history ISAM2 keeps in its Bayes tree (module docstring).
ISAM2_HORIZON_S = 5.0


def isam2_parameters() -> gtsam.ISAM2Params:
    """ISAM2's settings for tracking: relinearization off, since every factor reaches the solver
    linearized, so that relinearizing would change nothing but cost time."""
    parameters = gtsam.ISAM2Params()
    parameters.enableRelinearization = False
    return parameters


class IncrementalSolver:
    """ISAM2 over a bounded horizon, or over the whole history (module docstring).

    Parameters
    ----------
    horizon_s : float or None
        Seconds of history kept (``None``: all of it).
    """

    def __init__(self, horizon_s: float | None) -> None:
        self.horizon_s = horizon_s
        self.solver = (gtsam.ISAM2(isam2_parameters()) if horizon_s is None
                       else gtsam.IncrementalFixedLagSmoother(horizon_s, isam2_parameters()))
        self.linearizer = LocalLinearizer()
        # (epoch index, stamp s, its own keys) of the epochs held, oldest first
        self.window: deque[tuple[int, float, list[int]]] = deque()
        self.left: dict[int, gtsam.Pose3] = {}  # last estimates of the marginalized poses
        self.shared: set[int] = set()  # keys of no epoch (intrinsics, LED gains)

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, index: int,
               stamp_s: float, own_keys: Iterable[int]) -> None:
        """Add epoch ``index``'s factors and new variables (``own_keys`` are the epoch's own:
        its pose and velocity; every other new key is a shared variable, never marginalized).

        Raises
        ------
        RuntimeError
            GTSAM's indeterminate-system error (the tracker has lost the receiver).
        """
        own = [int(key) for key in own_keys]
        self.shared |= {int(key) for key in values.keys()} - set(own)
        linear = self.linearizer.linearized(graph, values, self.solver)
        if self.horizon_s is None:
            self.solver.update(linear, values)
        else:
            self._record_leaving(stamp_s)
            self.solver.update(linear, values,
                               {key: stamp_s for key in [*own, *self.shared]})
        self.window.append((index, stamp_s, own))

    def _record_leaving(self, stamp_s: float) -> None:
        """Keep the estimates of the poses that the update at ``stamp_s`` marginalizes."""
        while self.window and self.window[0][1] < stamp_s - self.horizon_s + 1e-9:
            old, _, keys = self.window.popleft()
            self.left[old] = self.solver.calculateEstimatePose3(pose_key(old))
            self.linearizer.forget(keys)

    def pose(self, key: int) -> gtsam.Pose3:
        """Current estimate of the pose ``key``."""
        return self.solver.calculateEstimatePose3(key)

    def vector(self, key: int) -> NDArray[np.float64]:
        """Current estimate of the vector variable ``key``."""
        return self.solver.calculateEstimateVector(key)

    def covariance(self, key: int) -> NDArray[np.float64]:
        """Marginal covariance of ``key``."""
        return self.solver.marginalCovariance(key)

    def smoothed_poses(self) -> dict[int, gtsam.Pose3]:
        """Every pose's latest estimate by epoch index: those still held, smoothed by all the
        data, and the older ones as they left the horizon."""
        estimate = self.solver.calculateEstimate()
        held = {index: estimate.atPose3(pose_key(index)) for index, _, _ in self.window}
        return {**self.left, **held}
