"""The incremental solvers behind the online trackers, at a cost per epoch that stays flat.

Two things made ISAM2 slower with every epoch tracked, and both are removed here:

- GTSAM linearizes a Python ``CustomFactor`` with a copy of all of its variables. Every factor
  now reaches the solver already linearized (:mod:`~qada_gtsam.online.linearized`), and
  relinearization is off: it could no longer change a factor.
- ISAM2 of the gtsam 4.3.0 wheel itself costs more per update as its Bayes tree deepens, and a
  chain of poses makes a tree as deep as the log is long: on C++ factors only (a ``Pose3`` chain
  of between factors and priors), an update took 0.04 ms at 1 000 poses and 1.2 ms at 11 000.

With every factor linearized once, the problem is linear, and marginalizing the past is exact.
:class:`AnchoredIsam2` (``isam2``) keeps a plain ``gtsam.ISAM2`` and, every
:data:`ISAM2_HORIZON_S` seconds, starts a new one from the exact marginal of the state at an
anchor epoch :data:`ISAM2_OVERLAP_S` seconds back (its pose, velocity and the shared variables)
plus the factors since the anchor, replayed. The online estimate of every epoch and its
covariance are then those of ISAM2 over the whole history, to round-off (5e-14 rad/m on a 60 s
office log at 5 W); a pose older than the anchor keeps the estimate it had at the switch, after
at least the overlap of later data: on that log its smoothed poses differed from the whole
history's by a median 1e-12, a 99th percentile 0.05 and at most 0.12 of their standard
deviation. Marginalizing ISAM2's own leaves every epoch kept it flat too, but
corrupted the tree once shared variables were in it. ``horizon_s=None`` keeps the whole
history, at a cost that grows.

``fixed-lag`` is GTSAM's ``IncrementalFixedLagSmoother`` (:class:`FixedLag`), on the same
linearized factors: its constrained reordering of the whole window makes an update cost grow
with the lag (median 0.9, 1.5, 1.9, 2.9 ms per epoch at 1, 3, 5, 10 s on a 50 Hz office log),
not with the log.

The shared variables (intrinsics, LED gains) are never marginalized.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.factors.motion import pose_key
from qada_gtsam.online.linearized import (
    LocalLinearizer,
    dimension_of,
    estimate_of,
    value_at,
)

#: Seconds between the anchored ISAM2's restarts (module docstring).
ISAM2_HORIZON_S = 10.0
#: Seconds of factors replayed into the new ISAM2 at a restart: every pose gets at least this
#: much later data in the smoothed trajectory.
ISAM2_OVERLAP_S = 3.0


def isam2_parameters() -> gtsam.ISAM2Params:
    """ISAM2's settings for tracking: relinearization off, since every factor reaches the solver
    linearized, so that relinearizing would change nothing but cost time."""
    parameters = gtsam.ISAM2Params()
    parameters.enableRelinearization = False
    return parameters


class _Solver:
    """What both online solvers share: the linearizer, the shared keys, the held epochs."""

    def __init__(self, keep_history: bool = True) -> None:
        self.linearizer = LocalLinearizer()
        # (epoch index, stamp s, its own keys) of the epochs held, oldest first
        self.window: deque[tuple[int, float, list[int]]] = deque()
        self.left: dict[int, gtsam.Pose3] = {}  # last estimates of the poses let go
        self.keep_history = keep_history  # whether to fill `left` (grows with the stream)
        self.shared: set[int] = set()  # keys of no epoch (intrinsics, LED gains)
        self.solver: gtsam.ISAM2 | gtsam.IncrementalFixedLagSmoother

    def _linearized(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                    own: list[int]) -> gtsam.NonlinearFactorGraph:
        self.shared |= {int(key) for key in values.keys()} - set(own)
        return self.linearizer.linearized(graph, values, self.solver)

    def seed(self, graph: gtsam.NonlinearFactorGraph, solution: gtsam.Values,
             entries: Sequence[tuple[int, float, list[int]]]) -> None:
        """Start this fresh solver with ``graph`` linearized at ``solution``: the factors of the
        epochs ``entries`` (epoch index, stamp s, its own keys; oldest first) in one update,
        held as if each epoch had been added in turn. Raises as :meth:`FixedLag.update`."""
        last_index, last_stamp, _ = entries[-1]
        self.update(graph, solution, last_index, last_stamp,
                    [key for _, _, keys in entries for key in keys])
        self.window.pop()
        self.window.extend(entries)

    def pose(self, key: int) -> gtsam.Pose3:
        """Current estimate of the pose ``key``."""
        return self.solver.calculateEstimatePose3(key)

    def vector(self, key: int) -> NDArray[np.float64]:
        """Current estimate of the vector variable ``key``."""
        return self.solver.calculateEstimateVector(key)

    def bias(self, key: int) -> gtsam.imuBias.ConstantBias:
        """Current estimate of the IMU bias ``key``."""
        return self.solver.calculateEstimateConstantBias(key)

    def covariance(self, key: int) -> NDArray[np.float64]:
        """Marginal covariance of ``key``."""
        return self.solver.marginalCovariance(key)

    def joint_covariance(self, keys: list[int]) -> NDArray[np.float64]:
        """Joint marginal covariance of ``keys``, blocks in their order."""
        isam = (self.solver.getISAM2() if isinstance(self.solver, gtsam.IncrementalFixedLagSmoother)
                else self.solver)
        marginal = isam.jointMarginalCovariance(keys)
        return np.block([[marginal.at(a, b) for b in keys] for a in keys])

    def smoothed_poses(self) -> dict[int, gtsam.Pose3]:
        """Every pose's latest estimate by epoch index: those still held, smoothed by all the
        data, and the older ones as they were let go (with ``keep_history``)."""
        estimate = self.solver.calculateEstimate()
        held = {index: estimate.atPose3(pose_key(index)) for index, _, _ in self.window}
        return {**self.left, **held}


class FixedLag(_Solver):
    """GTSAM's ``IncrementalFixedLagSmoother`` holding ``lag_s`` seconds (module docstring);
    ``keep_history=False`` keeps no pose it let go (a stream's memory stays bounded)."""

    def __init__(self, lag_s: float, keep_history: bool = True) -> None:
        super().__init__(keep_history)
        self.lag_s = lag_s
        self.solver = gtsam.IncrementalFixedLagSmoother(lag_s, isam2_parameters())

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
        linear = self._linearized(graph, values, own)
        while self.window and self.window[0][1] < stamp_s - self.lag_s + 1e-9:
            old, _, keys = self.window.popleft()  # marginalized by this update: keep its pose
            if self.keep_history:
                self.left[old] = self.solver.calculateEstimatePose3(pose_key(old))
            self.linearizer.forget(keys)
        self.solver.update(linear, values, {key: stamp_s for key in [*own, *self.shared]})
        self.window.append((index, stamp_s, own))


@dataclass(frozen=True)
class _Anchor:
    """The state at an anchor epoch: its keys, their estimates and their joint information."""

    index: int
    stamp_s: float
    keys: list[int]
    values: gtsam.Values
    information: NDArray[np.float64]
    sizes: list[int]


class AnchoredIsam2(_Solver):
    """ISAM2, restarted from the exact marginal of an anchor every ``horizon_s`` seconds
    (``None``: never) (module docstring); ``keep_history`` as :class:`FixedLag`'s."""

    def __init__(self, horizon_s: float | None, overlap_s: float = ISAM2_OVERLAP_S,
                 keep_history: bool = True) -> None:
        super().__init__(keep_history)
        if horizon_s is not None and not horizon_s > 0:
            raise ValueError(f"the horizon must be positive, got {horizon_s} s")
        self.horizon_s = horizon_s
        self.overlap_s = overlap_s if horizon_s is None else min(overlap_s, horizon_s / 2)
        self.solver = gtsam.ISAM2(isam2_parameters())
        self.started_s: float | None = None
        self.anchor: _Anchor | None = None
        self.replay: list[tuple[gtsam.NonlinearFactorGraph, gtsam.Values]] = []

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, index: int,
               stamp_s: float, own_keys: Iterable[int]) -> None:
        """As :meth:`FixedLag.update`."""
        own = [int(key) for key in own_keys]
        linear = self._linearized(graph, values, own)
        self.solver.update(linear, values)
        self.window.append((index, stamp_s, own))
        if self.horizon_s is None:
            return
        self.started_s = stamp_s if self.started_s is None else self.started_s
        if self.anchor is not None:
            self.replay.append((linear, values))
            if stamp_s - self.anchor.stamp_s >= self.overlap_s - 1e-9:
                self._restart()
        elif stamp_s - self.started_s >= self.horizon_s - self.overlap_s - 1e-9:
            self.anchor = self._anchor_at(index, stamp_s, own)

    def _anchor_at(self, index: int, stamp_s: float, own: list[int]) -> _Anchor:
        keys = [*own, *sorted(self.shared)]
        marginal = self.solver.jointMarginalCovariance(keys)
        covariance = np.block([[marginal.at(a, b) for b in keys] for a in keys])
        values = gtsam.Values()
        for key in keys:
            values.insert(key, estimate_of(self.solver, key))
        sizes = [dimension_of(value_at(values, key)) for key in keys]
        return _Anchor(index, stamp_s, keys, values, np.linalg.inv(covariance), sizes)

    def _restart(self) -> None:
        """A new ISAM2 from the anchor's marginal and the factors since, replayed."""
        anchor = self.anchor
        estimate = self.solver.calculateEstimate()
        while self.window and self.window[0][0] < anchor.index:
            old, _, _ = self.window.popleft()
            if self.keep_history:
                self.left[old] = estimate.atPose3(pose_key(old))
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.LinearContainerFactor(_gaussian_prior(anchor), anchor.values))
        values = gtsam.Values(anchor.values)
        for linear, new_values in self.replay:
            graph.push_back(linear)
            values.insert(new_values)
        self.solver = gtsam.ISAM2(isam2_parameters())
        self.solver.update(graph, values)
        self.started_s, self.anchor, self.replay = anchor.stamp_s, None, []


def _gaussian_prior(anchor: _Anchor) -> gtsam.HessianFactor:
    """``0.5 delta^T Lambda delta`` on the anchor's keys (tangent deltas at its estimates), as
    one Hessian factor summed from GTSAM's one- and two-key ones (the wrapper has no many-key
    constructor)."""
    offsets = np.concatenate([[0], np.cumsum(anchor.sizes)])
    block = lambda a, b: anchor.information[offsets[a]:offsets[a + 1],  # noqa: E731
                                            offsets[b]:offsets[b + 1]]
    pieces = gtsam.GaussianFactorGraph()
    for a, key in enumerate(anchor.keys):
        pieces.add(gtsam.HessianFactor(key, block(a, a), np.zeros(anchor.sizes[a]), 0.0))
        for b in range(a + 1, len(anchor.keys)):
            pieces.add(gtsam.HessianFactor(
                key, anchor.keys[b], np.zeros((anchor.sizes[a], anchor.sizes[a])), block(a, b),
                np.zeros(anchor.sizes[a]), np.zeros((anchor.sizes[b], anchor.sizes[b])),
                np.zeros(anchor.sizes[b]), 0.0))
    return gtsam.HessianFactor(pieces)


