"""Pose errors as the paper defines them (section 3.3) and their summaries."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray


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
