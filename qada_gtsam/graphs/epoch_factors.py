"""The factors one epoch adds to a trajectory graph, shared by the batch smoother
(:mod:`~qada_gtsam.smoothing.trajectory`) and the online trackers
(:mod:`~qada_gtsam.online.graph_tracker`): its QADA factor (normalized differences, or the raw
RSS on shared gain variables) and the motion prior to the previous epoch.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import MotionPrior, pose_key
from qada_gtsam.factors.normdiff import NormDiffModel, Robust, Weighting
from qada_gtsam.factors.normdiff_factors import pose_factor, pose_intrinsics_factor
from qada_gtsam.graphs.rss_graph import RssVariables
from qada_gtsam.intrinsics import ParameterSelection

#: Key of the shared receiver-parameter variable of a trajectory graph.
INTRINSICS_KEY = gtsam.symbol("k", 0)


@dataclass(frozen=True)
class EpochFactors:
    """Builds the factors one epoch adds to a trajectory graph (shared by the batch smoother and
    the online trackers): its QADA factor, when it has usable LEDs, and the motion prior to the
    previous epoch."""

    receiver: ReceiverSpec
    intrinsics: NDArray[np.float64]
    prior: MotionPrior
    weighting: Weighting = Weighting.SIGMA
    robust: Robust = Robust.NONE
    intrinsics_variable: bool = False
    rss: RssVariables | None = None
    selection: ParameterSelection | None = None

    def factors(self, index: int, epoch: EpochObservation, dt_s: float | None,
                weights_mu: NDArray[np.float64] | None = None) -> gtsam.NonlinearFactorGraph:
        """Factors of epoch ``index``; ``dt_s`` since the previous epoch (None for the first).
        With :attr:`rss` the QADA factor is the RSS one on the shared gain variables.
        ``weights_mu`` (N, 2): where the normalized-difference factor evaluates ``Sigma``
        (default: at the measured ``t``; :class:`~qada_gtsam.factors.normdiff.NormDiffModel`)."""
        graph = gtsam.NonlinearFactorGraph()
        if len(epoch) > 0 and self.rss is not None:
            graph.add(self.rss.factor(
                epoch, pose_key(index),
                intrinsics_key=INTRINSICS_KEY if self.intrinsics_variable else None,
                intrinsics=None if self.intrinsics_variable else self.intrinsics))
        elif len(epoch) > 0:
            model = NormDiffModel(epoch, self.receiver.aperture_radius,
                                  self.receiver.noise_correlation, self.weighting, self.robust,
                                  weights_mu=weights_mu)
            graph.add(pose_intrinsics_factor(pose_key(index), INTRINSICS_KEY, model,
                                             self.selection)
                      if self.intrinsics_variable
                      else pose_factor(pose_key(index), model, self.intrinsics))
        graph.push_back(self.prior.factors(index, dt_s))
        return graph

    def initial_values(self, index: int, pose: gtsam.Pose3) -> gtsam.Values:
        """Epoch ``index``'s new variables: its pose, started at ``pose``, and whatever the motion
        prior adds (a velocity)."""
        values = self.prior.initial_values(index)
        values.insert(pose_key(index), pose)
        return values
