"""Pose errors as the paper defines them (section 3.3), their summaries, and the consistency of
reported covariances (NEES)."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2


def pose_errors(estimates: list[gtsam.Pose3 | None], world_R_rx: NDArray[np.float64],
                world_t_rx: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position error ``|r_hat - r|`` (m) and orientation error ``|log(R_hat R^T)|`` (rad).

    Entries without an estimate are NaN, so that failures stay visible.
    """
    position = np.full(len(estimates), np.nan)
    orientation = np.full(len(estimates), np.nan)
    for index, estimate in enumerate(estimates):
        if estimate is None:
            continue
        position[index] = np.linalg.norm(np.asarray(estimate.translation()) - world_t_rx[index])
        delta = estimate.rotation().matrix() @ world_R_rx[index].T
        orientation[index] = np.linalg.norm(gtsam.Rot3.Logmap(gtsam.Rot3(delta)))
    return position, orientation


def pose_nees(estimates: list[gtsam.Pose3 | None], covariances: list[NDArray[np.float64] | None],
              world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64]) -> NDArray[np.float64]:
    """Normalized estimation error squared of each pose, shape (K,).

    ``e^T P^-1 e`` with ``e = Log(estimate^-1 truth)`` in GTSAM's tangent ``[omega, v]`` at the
    estimate and ``P`` its 6x6 covariance in the same tangent. NaN where there is no estimate or no
    covariance. For a consistent estimator it follows a chi-square with 6 degrees of freedom.
    """
    nees = np.full(len(estimates), np.nan)
    for index, (pose, covariance) in enumerate(zip(estimates, covariances, strict=True)):
        if pose is None or covariance is None:
            continue
        truth = gtsam.Pose3(gtsam.Rot3(world_R_rx[index]), gtsam.Point3(*world_t_rx[index]))
        error = pose.localCoordinates(truth)
        nees[index] = error @ np.linalg.solve(covariance, error)
    return nees


def nees_in_band(nees: NDArray[np.float64], dof: int = 6, probability: float = 0.95) -> float:
    """Fraction of the finite NEES values inside the central ``probability`` chi-square band."""
    finite = nees[np.isfinite(nees)]
    if finite.size == 0:
        return float("nan")
    tail = (1.0 - probability) / 2.0
    low, high = chi2.ppf(tail, dof), chi2.ppf(1.0 - tail, dof)
    return float(np.mean((finite > low) & (finite < high)))


@dataclass(frozen=True)
class ErrorSummary:
    """RMSE over the successful samples, with the failures counted, never averaged in."""

    rmse: float
    median: float
    samples: int
    failures: int

    @classmethod
    def of(cls, errors: NDArray[np.float64]) -> ErrorSummary:
        ok = np.isfinite(errors)
        values = errors[ok]
        if values.size == 0:
            return cls(float("nan"), float("nan"), 0, int(errors.size))
        return cls(float(np.sqrt(np.mean(values**2))), float(np.median(values)), int(values.size),
                   int(errors.size - values.size))

    def to_dict(self) -> dict:
        return {"rmse": self.rmse, "median": self.median, "samples": self.samples,
                "failures": self.failures}
