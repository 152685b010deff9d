"""Pinhole projection of LEDs to light-spot centres (paper eq. 4-7 in DESIGN's convention).

An LED at ``p_W`` lies at ``p = R^T (p_W - r) = (x, y, z)`` in the receiver frame (z = boresight,
QPD plane at z = -h) and paints a spot centred at ``s = (um, vm) - h (x / z, y / z)`` on the QPD.

Jacobians use GTSAM's tangent ``xi = [omega, v]`` with the right perturbation
``T.retract(xi) = T * Exp(xi)``: to first order ``p(xi) = p + [p]x omega - v``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.poses import PoseInput, pose_arrays
from qada_gtsam.model.validation import as_finite_array


def points_in_receiver(world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
                       led_positions: NDArray[np.float64]) -> NDArray[np.float64]:
    """LED positions in the receiver frame, ``p = R^T (p_W - r)``.

    Parameters
    ----------
    world_R_rx : ndarray, shape (..., 3, 3)
    world_t_rx : ndarray, shape (..., 3)
        Pose(s), m.
    led_positions : ndarray, shape (N, 3) or (..., N, 3)
        LED positions in the world frame, m.

    Returns
    -------
    ndarray, shape (..., N, 3)
        LED positions in the receiver frame, m.
    """
    offsets = led_positions - world_t_rx[..., None, :]
    return offsets @ world_R_rx  # rows p_W - r times R: R^T (p_W - r) per LED


def project(p_rx: NDArray[np.float64], k: NDArray[np.float64]) -> NDArray[np.float64]:
    """Spot centres ``s = (um, vm) - h (x/z, y/z)`` for receiver-frame points (no checks).

    Parameters
    ----------
    p_rx : ndarray, shape (..., N, 3)
        LED positions in the receiver frame, m; z must be > 0 for a meaningful result.
    k : ndarray, shape (3,) or (..., 3)
        Intrinsics ``[um, vm, h]``, m (broadcast over LEDs).

    Returns
    -------
    ndarray, shape (..., N, 2)
        Spot centres in QPD coordinates, m.
    """
    k = np.asarray(k, dtype=np.float64)
    direction = p_rx[..., :2] / p_rx[..., 2:3]
    return k[..., None, :2] - k[..., None, 2:3] * direction


def projection_jacobians(p_rx: NDArray[np.float64], k: NDArray[np.float64]
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Jacobians of the spot centre with respect to the pose tangent and the intrinsics.

    Parameters
    ----------
    p_rx : ndarray, shape (..., N, 3)
        LED positions in the receiver frame, m (z > 0).
    k : ndarray, shape (3,) or (..., 3)
        Intrinsics ``[um, vm, h]``, m.

    Returns
    -------
    d_spot_d_pose : ndarray, shape (..., N, 2, 6)
        ``ds/dxi`` for ``xi = [omega (rad), v (m)]`` with ``T * Exp(xi)``; m/rad and m/m.
    d_spot_d_intrinsics : ndarray, shape (..., N, 2, 3)
        ``ds/dk`` for ``k = [um, vm, h]``, dimensionless.
    """
    k = np.asarray(k, dtype=np.float64)
    x, y, z = p_rx[..., 0], p_rx[..., 1], p_rx[..., 2]
    h = k[..., None, 2]
    u, v = x / z, y / z  # normalized image coordinates
    hu, hv = h * u, h * v
    # d s / d p = h / z [[-1, 0, u], [0, -1, v]]; with d p / d omega = [p]x and d p / d v = -I,
    # written out (the product of the two is expanded by hand: it is the hot loop of every solver)
    d_spot_d_pose = np.empty((*x.shape, 2, 6))
    d_spot_d_pose[..., 0, 0] = -hu * v
    d_spot_d_pose[..., 0, 1] = h + hu * u
    d_spot_d_pose[..., 0, 2] = -hv
    d_spot_d_pose[..., 1, 0] = -h - hv * v
    d_spot_d_pose[..., 1, 1] = hu * v
    d_spot_d_pose[..., 1, 2] = hu
    h_over_z = h / z
    d_spot_d_pose[..., 0, 3] = h_over_z
    d_spot_d_pose[..., 0, 4] = 0.0
    d_spot_d_pose[..., 0, 5] = -h_over_z * u
    d_spot_d_pose[..., 1, 3] = 0.0
    d_spot_d_pose[..., 1, 4] = h_over_z
    d_spot_d_pose[..., 1, 5] = -h_over_z * v
    d_spot_d_intrinsics = np.zeros((*x.shape, 2, 3))
    d_spot_d_intrinsics[..., 0, 0] = 1.0
    d_spot_d_intrinsics[..., 1, 1] = 1.0
    d_spot_d_intrinsics[..., 0, 2] = -u
    d_spot_d_intrinsics[..., 1, 2] = -v
    return d_spot_d_pose, d_spot_d_intrinsics


def spot_centers(world_T_rx: PoseInput, led_positions: ArrayLike,
                 intrinsics: Intrinsics) -> NDArray[np.float64]:
    """Light-spot centres on the QPD for LEDs seen from one pose (paper eq. 4-7).

    Parameters
    ----------
    world_T_rx : gtsam.Pose3 or (R, t)
        Receiver pose in the world frame (aperture centre, z = boresight).
    led_positions : array_like, shape (N, 3)
        LED positions in the world frame, m.
    intrinsics : Intrinsics
        Misalignment and aperture height, m.

    Returns
    -------
    ndarray, shape (N, 2)
        Spot centres in QPD coordinates, m.

    Raises
    ------
    ValueError
        On non-finite input, a wrong shape, or an LED that is not in front of the receiver (z <= 0).
    """
    world_R_rx, world_t_rx = pose_arrays(world_T_rx)
    if world_R_rx.ndim != 2:
        raise ValueError("spot_centers takes one pose; use points_in_receiver/project for batches")
    leds = as_finite_array(led_positions, "led_positions", ndim=2, last_dim=3)
    p_rx = points_in_receiver(world_R_rx, world_t_rx, leds)
    behind = np.flatnonzero(p_rx[:, 2] <= 0.0)
    if behind.size:
        raise ValueError(f"LED row(s) {behind.tolist()} are behind the receiver (z <= 0 in the "
                         "receiver frame) and paint no spot; drop them or use the usability mask")
    return project(p_rx, intrinsics.as_vector())
