"""The consider sensitivities ``S = d(pose) / d(theta)`` of the graph smoother's poses
(:mod:`~qada_gtsam.assessment.consider`), from its solved graph; the batched smoother has its
own (:func:`~qada_gtsam.smoothing.batch_smoother.parameter_sensitivities`)."""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty, graph_sensitivities
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.motion import pose_key
from qada_gtsam.graphs.epoch_factors import INTRINSICS_KEY, EpochFactors


def graph_smoother_sensitivities(factory: EpochFactors, epochs: Sequence[EpochObservation],
                                 stamps: NDArray[np.int64], graph: gtsam.NonlinearFactorGraph,
                                 values: gtsam.Values, consider: ParameterUncertainty,
                                 rss: bool) -> NDArray[np.float64]:
    """``S`` of the graph smoother's poses: its graph rebuilt with the uncertain parameters as
    a variable (``factory``), the other factors (gain priors) kept, linearized at the solution
    and eliminated with the parameters last (:func:`~qada_gtsam.assessment.consider.
    graph_sensitivities`)."""
    if rss and (consider.selection.fixed.size != 3
                or tuple(consider.selection.estimated) != (0, 1, 2)):
        raise ValueError("the RSS smoother carries a 3x3 intrinsics covariance of um, vm, h "
                         "with all three uncertain")
    rebuilt = gtsam.NonlinearFactorGraph()
    for index, epoch in enumerate(epochs):
        dt = (stamps[index] - stamps[index - 1]) * 1e-9 if index > 0 else None
        rebuilt.push_back(factory.factors(index, epoch, dt))
    # the solved graph's first factors are the same ones with the parameters fixed, in order
    for index in range(rebuilt.size(), graph.size()):  # gain priors and the like
        rebuilt.add(graph.at(index))
    at = gtsam.Values(values)
    at.insert(INTRINSICS_KEY, consider.selection.start() if not rss
              else consider.selection.fixed)
    return graph_sensitivities(rebuilt.linearize(at), INTRINSICS_KEY,
                               [pose_key(index) for index in range(len(epochs))],
                               consider.size)
