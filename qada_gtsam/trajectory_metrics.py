"""Absolute and relative pose errors of a timed trajectory against ground truth, as evo computes
them (``evo_ape`` / ``evo_rpe`` with ``--align``, ``-r trans_part`` or ``-r angle_rad``, RPE with
``--delta 1 --delta_unit f``).

Poses are associated by nearest timestamp within ``max_difference_s`` (evo's default 0.01 s).
Alignment (optional) is Umeyama's least-squares SE(3) fit of the estimated positions to the true
ones (no scale). APE of pose ``i``: ``E_i = Q_i^-1 P_i``; RPE between ``i`` and ``i + 1``:
``E_i = (Q_i^-1 Q_{i+1})^-1 (P_i^-1 P_{i+1})``; ``trans_part`` is ``|t(E_i)|`` (m), ``angle`` is the
rotation angle of ``E_i`` (rad).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.rss_log import PoseTrack


@dataclass(frozen=True)
class ErrorStatistics:
    """evo's statistics of an error series (m or rad)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    count: int

    @classmethod
    def of(cls, errors: NDArray[np.float64]) -> ErrorStatistics:
        errors = np.asarray(errors, dtype=np.float64)
        if errors.size == 0:
            raise ValueError("no associated poses: nothing to evaluate")
        return cls(float(np.sqrt(np.mean(errors**2))), float(np.mean(errors)),
                   float(np.median(errors)), float(np.std(errors)), float(np.min(errors)),
                   float(np.max(errors)), float(np.sum(errors**2)), int(errors.size))

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class TrajectoryEvaluation:
    """APE and RPE (position and orientation parts) and how the poses were matched."""

    ape_position: ErrorStatistics
    ape_orientation: ErrorStatistics
    rpe_position: ErrorStatistics
    rpe_orientation: ErrorStatistics
    associated: int
    unmatched: int
    aligned: bool
    alignment: dict | None

    def to_dict(self) -> dict:
        return {"ape": {"position_m": self.ape_position.to_dict(),
                        "orientation_rad": self.ape_orientation.to_dict()},
                "rpe": {"position_m": self.rpe_position.to_dict(),
                        "orientation_rad": self.rpe_orientation.to_dict()},
                "associated_poses": self.associated, "unmatched_estimates": self.unmatched,
                "aligned": self.aligned, "alignment": self.alignment}


def associate(estimate_ns: NDArray[np.int64], truth_ns: NDArray[np.int64],
              max_difference_s: float = 0.01) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Indices ``(i_est, i_truth)`` of the nearest true stamp within ``max_difference_s``."""
    truth_ns = np.asarray(truth_ns, dtype=np.int64)
    estimate_ns = np.asarray(estimate_ns, dtype=np.int64)
    right = np.clip(np.searchsorted(truth_ns, estimate_ns), 0, truth_ns.size - 1)
    left = np.clip(right - 1, 0, truth_ns.size - 1)
    nearest = np.where(np.abs(truth_ns[left] - estimate_ns) <= np.abs(truth_ns[right] - estimate_ns),
                       left, right)
    close = np.abs(truth_ns[nearest] - estimate_ns) <= max_difference_s * 1e9
    return np.flatnonzero(close), nearest[close]


def umeyama_alignment(source: NDArray[np.float64],
                      target: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(R, t)`` minimizing ``sum |target - (R source + t)|^2`` (Umeyama 1991, no scale)."""
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    covariance = (target - target_mean).T @ (source - source_mean) / source.shape[0]
    u, _, vt = np.linalg.svd(covariance)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    rotation = u @ sign @ vt
    return rotation, target_mean - rotation @ source_mean


def _angle(rotations: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation angles (rad) of a stack of rotation matrices."""
    cosine = (np.trace(rotations, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cosine, -1.0, 1.0))


def evaluate_trajectory(estimate: PoseTrack, truth: PoseTrack, *, align: bool = False,
                        max_difference_s: float = 0.01) -> TrajectoryEvaluation:
    """APE and RPE of ``estimate`` against ``truth`` (module docstring)."""
    est_index, true_index = associate(estimate.stamps_ns, truth.stamps_ns, max_difference_s)
    if est_index.size < 2:
        raise ValueError(f"only {est_index.size} estimated poses have a ground-truth pose within "
                         f"{max_difference_s} s: check that both use the same clock")
    rotation = estimate.world_R_rx[est_index]
    position = estimate.world_t_rx[est_index]
    alignment = None
    if align:
        align_R, align_t = umeyama_alignment(position, truth.world_t_rx[true_index])
        rotation = align_R @ rotation
        position = position @ align_R.T + align_t
        alignment = {"rotation": align_R.tolist(), "translation_m": align_t.tolist()}
    true_R, true_t = truth.world_R_rx[true_index], truth.world_t_rx[true_index]
    ape_R = np.swapaxes(true_R, -1, -2) @ rotation
    ape_t = np.einsum("kji,kj->ki", true_R, position - true_t)
    # relative motions Q_i^-1 Q_{i+1} and P_i^-1 P_{i+1}
    true_rel_R = np.swapaxes(true_R[:-1], -1, -2) @ true_R[1:]
    true_rel_t = np.einsum("kji,kj->ki", true_R[:-1], true_t[1:] - true_t[:-1])
    est_rel_R = np.swapaxes(rotation[:-1], -1, -2) @ rotation[1:]
    est_rel_t = np.einsum("kji,kj->ki", rotation[:-1], position[1:] - position[:-1])
    rpe_R = np.swapaxes(true_rel_R, -1, -2) @ est_rel_R
    rpe_t = np.einsum("kji,kj->ki", true_rel_R, est_rel_t - true_rel_t)
    return TrajectoryEvaluation(
        ErrorStatistics.of(np.linalg.norm(ape_t, axis=1)), ErrorStatistics.of(_angle(ape_R)),
        ErrorStatistics.of(np.linalg.norm(rpe_t, axis=1)), ErrorStatistics.of(_angle(rpe_R)),
        int(est_index.size), int(estimate.stamps_ns.size - est_index.size), align, alignment)
