"""Pinhole projection of LEDs to light-spot centres (paper eq. 4-7 in DESIGN's convention).

An LED at ``p_W`` lies at ``p = R^T (p_W - r) = (x, y, z)`` in the receiver frame (z = boresight,
QPD plane at z = -h) and paints a spot centred at ``s = (um, vm) - h (x / z, y / z)`` on the QPD.

Jacobians use GTSAM's tangent ``xi = [omega, v]`` with the right perturbation
``T.retract(xi) = T * Exp(xi)``: to first order ``p(xi) = p + [p]x omega - v``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qada_gtsam._validation import as_finite_array
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.poses import PoseInput, pose_arrays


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
    return np.einsum("...nj,...jk->...nk", offsets, world_R_rx)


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
    h = np.broadcast_to(k[..., None, 2], x.shape)
    inv_z = 1.0 / z
    zeros = np.zeros_like(x)
    # d s / d p, shape (..., N, 2, 3)
    d_spot_d_p = np.stack([
        np.stack([-h * inv_z, zeros, h * x * inv_z**2], axis=-1),
        np.stack([zeros, -h * inv_z, h * y * inv_z**2], axis=-1),
    ], axis=-2)
    # d p / d omega = [p]x ; d p / d v = -I
    skew_p = np.stack([
        np.stack([zeros, -z, y], axis=-1),
        np.stack([z, zeros, -x], axis=-1),
        np.stack([-y, x, zeros], axis=-1),
    ], axis=-2)
    d_spot_d_pose = np.concatenate([d_spot_d_p @ skew_p, -d_spot_d_p], axis=-1)
    ones = np.ones_like(x)
    d_spot_d_intrinsics = np.stack([
        np.stack([ones, zeros, -x * inv_z], axis=-1),
        np.stack([zeros, ones, -y * inv_z], axis=-1),
    ], axis=-2)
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
