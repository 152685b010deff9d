"""Accumulators for Monte Carlo studies: errors, bound variances and counted failures."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

#: The proposed estimators and their factor weighting.
METHODS = {"lsm": "unweighted", "lsm-weighted": "sigma"}


@dataclass(frozen=True)
class StudySettings:
    """Settings every Monte Carlo study shares.

    Attributes
    ----------
    trials : int
        Random draws.
    seed : int
        Every trial draws from its own streams ``[seed, trial, ...]``.
    method : str
        ``lsm`` (the paper's unweighted least squares), ``lsm-weighted`` (eq. 20 whitening) or a
        baseline the study allows (``bas``, ``pnp``).
    moment_draws : int
        Noise draws per observation for the Monte Carlo moments of the exact MCRB.
    exact_bounds : bool
        Compute the exact MCRBs (the costly part) besides the closed-form bounds.
    noise_free : bool
        Noiseless observations: check recovery of the truth instead of computing bounds.
    """

    allowed_methods: ClassVar[tuple[str, ...]] = tuple(METHODS)

    trials: int = 100
    seed: int = 0
    method: str = "lsm-weighted"
    moment_draws: int = 4000
    exact_bounds: bool = True
    noise_free: bool = False

    def __post_init__(self) -> None:
        if self.method not in self.allowed_methods:
            raise ValueError(f"method must be one of {list(self.allowed_methods)}, "
                             f"got {self.method!r}")
        if self.trials < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}")
        if self.moment_draws < 2:
            raise ValueError(f"moment_draws must be >= 2, got {self.moment_draws}")


@dataclass
class ErrorAndBounds:
    """Squared errors of successful trials and bound variances of the same draws for one quantity.

    RMSE is the root of the mean squared error; each bound is reported as the root of the mean
    variance over the draws (``rmcrb``, ``rcrb``, ...).
    """

    squared_errors: list[float] = field(default_factory=list)
    variances: dict[str, list[float]] = field(default_factory=dict)

    def add_bound(self, name: str, variance: float) -> None:
        self.variances.setdefault(name, []).append(float(variance))

    def to_dict(self, with_rmse: bool = True) -> dict[str, float]:
        out: dict[str, float] = {}
        if with_rmse:
            out["rmse"] = (float(np.sqrt(np.mean(self.squared_errors)))
                           if self.squared_errors else float("nan"))
        for name, values in self.variances.items():
            out[f"r{name}"] = float(np.sqrt(np.mean(values)))
        return out


@dataclass
class Failures:
    """Trials or samples without a usable estimate, counted by reason."""

    reasons: Counter = field(default_factory=Counter)

    def add(self, reason: str) -> None:
        self.reasons[reason] += 1

    @property
    def count(self) -> int:
        return int(sum(self.reasons.values()))

    def to_dict(self) -> dict:
        return {"count": self.count, "reasons": dict(self.reasons)}
