"""Gaussian priors on the receiver's parameters in a calibration (a datasheet's tolerance).

A prior names parameters of the set (:data:`~qada_gtsam.intrinsics.PARAMETER_NAMES`) with a mean
and a standard deviation; the estimated parameters it does not name stay unconstrained (a
standard deviation of :data:`UNCONSTRAINED_STD` in units of their scale).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import gtsam
import numpy as np

from qada_gtsam.intrinsics import PARAMETER_NAMES, ParameterSelection

#: Standard deviation (in metres or gain units) standing for "no prior" on an entry.
UNCONSTRAINED_STD = 1.0e3


@dataclass(frozen=True)
class ParameterPrior:
    """Means and standard deviations of named parameters.

    Attributes
    ----------
    mean : dict of str to float
        Prior means (unit of each parameter); a parameter absent here centres on its start.
    std : dict of str to float
        Prior standard deviations (> 0).
    """

    std: Mapping[str, float]
    mean: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        unknown = sorted(set(self.std) - set(PARAMETER_NAMES))
        if unknown:
            raise ValueError(f"no receiver parameter named {unknown}; known: "
                             f"{', '.join(PARAMETER_NAMES)}")
        if any(not value > 0.0 for value in self.std.values()):
            raise ValueError("a prior standard deviation must be > 0")

    def factor(self, key: int, selection: ParameterSelection) -> gtsam.PriorFactorVector:
        """The prior on the intrinsics variable ``key`` of ``selection``; raises when it names a
        parameter that the selection does not estimate."""
        names = selection.names
        missing = sorted(set(self.std) - set(names))
        if missing:
            raise ValueError(f"a prior on {missing}, which this calibration does not estimate "
                             "(use --model as-built)")
        start = selection.start()
        mean = np.array([self.mean.get(name, value) for name, value in zip(names, start,
                                                                            strict=True)])
        sigmas = np.array([self.std.get(name, UNCONSTRAINED_STD) for name in names])
        return gtsam.PriorFactorVector(key, mean, gtsam.noiseModel.Diagonal.Sigmas(sigmas))
