"""The first second of an online track, relinearized to convergence.

The online solvers linearize each factor once, at the prediction
(:mod:`~qada_gtsam.online.graph_tracker`). That is exact enough once the state is known to well
within the model's curvature, and not before: at 0.5 W a start from 3-4 LEDs may be a metre off
with a metre of standard deviation, and a factor linearized there keeps its error for good.
Measured on an independently seeded 0.5 W office log (the consistency study's seed 2027, log 7):
ISAM2 and the fixed-lag smoother stayed 1.4-1.7 m from the truth with a reported std of 8-15 cm
(mean NEES 181), while the EKF from the same start converged.

So for :data:`SETTLE_S` seconds after a start, the 1st, 2nd, 3rd, 5th, 9th, 17th, 33rd epoch
since it and the first one past that second also solve the factors since the start as a batch
(Levenberg-Marquardt from the previous such solution and the predictions since) and start the
solver afresh there, every factor linearized at that solution: the pose reported at these
epochs is the causal maximum a posteriori estimate, not its one-step linearization, and the
epochs between are linearized next to it. On seed 100's 0.5 W log 2 this took ISAM2's mean NEES
from 10.5 to 6.2 (RMSE 25.1 -> 20.8 cm). Solving at every epoch of that second cost 34 s on a
4 s log at 1 W (1.5 s without); the doubling schedule costs about twice its last solve. After it
the tracker runs as before, at a flat cost per epoch. The inertial trackers do the same once, at
the end of their warm-up window (:mod:`~qada_gtsam.inertial.graph`).
"""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np

from qada_gtsam.graphs.solver import levenberg_marquardt
from qada_gtsam.online.incremental import AnchoredIsam2, FixedLag
from qada_gtsam.online.linearized import value_at

#: Seconds after a start during which the online trackers relinearize (module docstring).
SETTLE_S = 1.0
#: Levenberg-Marquardt steps per settling solve (each starts next to its solution).
SETTLE_ITERATIONS = 10
#: Relative decrease of the cost below which a settling solve stops (a warm start converges in
#: a few steps; the default 1e-12 of the batch solves took 9 per epoch here).
SETTLE_TOLERANCE = 1e-6


class Settling:
    """The factors and the batch solution since a start (module docstring).

    Parameters
    ----------
    started_s : float
        Stamp of the start epoch, s.
    """

    def __init__(self, started_s: float) -> None:
        self.started_s = started_s
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.entries: list[tuple[int, float, list[int]]] = []

    def done(self, stamp_s: float) -> bool:
        """Whether an epoch at ``stamp_s`` is past the settling time."""
        return stamp_s - self.started_s >= SETTLE_S - 1e-9

    def settled(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, index: int,
                stamp_s: float, own_keys: list[int],
                new_solver: Callable[[], AnchoredIsam2 | FixedLag]
                ) -> AnchoredIsam2 | FixedLag | None:
        """Add epoch ``index``'s factors and new variables (as given to the solver's update);
        on the 1st, 2nd, 3rd, 5th, 9th, 17th, ... epoch since the start and on the first past
        :data:`SETTLE_S`, solve everything since the start and return a fresh solver seeded
        there. ``None`` otherwise, or when the solve does not reach a finite cost: the caller
        makes its one-step update. A solve costs the epochs since the start, so all of them
        together cost about twice the last.

        Raises
        ------
        RuntimeError
            GTSAM found the seeded system indeterminate (as the solver's own update).
        """
        self.graph.push_back(graph)
        for key in values.keys():
            if not self.values.exists(key):
                self.values.insert(key, value_at(values, key))
        self.entries.append((index, stamp_s, [int(key) for key in own_keys]))
        solved = len(self.entries) - 1
        if not ((solved & (solved - 1)) == 0 or self.done(stamp_s)):
            return None
        report = levenberg_marquardt(self.graph, self.values, max_iterations=SETTLE_ITERATIONS,
                                     relative_tolerance=SETTLE_TOLERANCE)
        if not np.isfinite(report.final_cost):
            return None
        self.values = report.values
        solver = new_solver()
        solver.seed(self.graph, self.values, self.entries)
        return solver
