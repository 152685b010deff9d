"""Conversion of pose inputs to rotation/translation arrays for the numpy kernels."""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.model.validation import as_finite_array

PoseInput = gtsam.Pose3 | Sequence[gtsam.Pose3] | tuple[NDArray[np.float64], NDArray[np.float64]]


def pose_arrays(world_T_rx: PoseInput) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rotation and translation arrays of one pose or a batch of poses.

    Parameters
    ----------
    world_T_rx : gtsam.Pose3, sequence of gtsam.Pose3, or (R, t)
        Receiver pose(s) in the world frame. ``(R, t)`` are arrays of shape (..., 3, 3) and (..., 3).

    Returns
    -------
    world_R_rx : ndarray, shape (..., 3, 3)
        Rotations (columns: receiver axes in the world frame).
    world_t_rx : ndarray, shape (..., 3)
        Aperture centres in the world frame, m.
    """
    if isinstance(world_T_rx, gtsam.Pose3):
        return world_T_rx.rotation().matrix(), np.asarray(world_T_rx.translation(), float)
    if isinstance(world_T_rx, tuple) and len(world_T_rx) == 2 and not isinstance(
            world_T_rx[0], gtsam.Pose3):
        rotation = as_finite_array(world_T_rx[0], "world_R_rx", last_dim=3)
        translation = as_finite_array(world_T_rx[1], "world_t_rx", last_dim=3)
        if rotation.shape[-2:] != (3, 3) or rotation.shape[:-2] != translation.shape[:-1]:
            raise ValueError(f"world_R_rx shape {rotation.shape} does not match world_t_rx shape "
                             f"{translation.shape}: expected (..., 3, 3) and (..., 3)")
        return rotation, translation
    poses = list(world_T_rx)
    if not poses or not all(isinstance(pose, gtsam.Pose3) for pose in poses):
        raise ValueError("world_T_rx must be a gtsam.Pose3, a non-empty sequence of them, "
                         "or a (world_R_rx, world_t_rx) tuple of arrays")
    rotations = np.stack([pose.rotation().matrix() for pose in poses])
    translations = np.stack([np.asarray(pose.translation(), float) for pose in poses])
    return rotations, translations


def poses_from_arrays(world_R_rx: NDArray[np.float64],
                      world_t_rx: NDArray[np.float64]) -> list[gtsam.Pose3]:
    """``gtsam.Pose3`` objects from arrays of shape (P, 3, 3) and (P, 3)."""
    return [gtsam.Pose3(gtsam.Rot3(rotation), gtsam.Point3(*translation))
            for rotation, translation in zip(world_R_rx, world_t_rx, strict=True)]
