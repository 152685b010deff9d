"""Per-epoch pose estimation for many epochs at once (Monte Carlo, offline logs): numpy batched
over epochs, no Python loop per epoch.

Same estimate as :func:`~qada_gtsam.estimation.pose.estimate_pose` (the same cost, weighting and
measurement function), reached by a batched Levenberg-Marquardt on the 6-vector of each pose.
Initialization is batched as well, for LEDs on one plane (a ceiling, a bench): the normalized image
points of eq. 29 give each epoch's plane-to-image homography by a normalized DLT (Hartley
normalization, ``h33 = 1``, batched normal equations), decomposed into a pose. Epochs with fewer
than 4 usable LEDs, or LEDs off one plane, fall back to the per-epoch closed form.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.estimation.initialization import initial_pose, is_coplanar
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.aperture import mu_to_spot
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.model.observation import normdiff_whitener


@dataclass(frozen=True)
class BatchedPoses:
    """Poses of ``B`` epochs.

    Attributes
    ----------
    world_R_rx : ndarray, shape (B, 3, 3)
    world_t_rx : ndarray, shape (B, 3), m
    ok : ndarray of bool, shape (B,)
        Converged (epochs with fewer than 3 LEDs, or no initial pose, are not).
    iterations : int
        Iterations of the batch (the slowest epoch's).
    """

    world_R_rx: NDArray[np.float64]
    world_t_rx: NDArray[np.float64]
    ok: NDArray[np.bool_]
    iterations: int


@dataclass(frozen=True)
class _Padded:
    """Epochs padded to the largest LED count; padded rows have zero weight."""

    led_positions: NDArray[np.float64]  # (B, N, 3)
    t: NDArray[np.float64]  # (B, N, 2)
    whiteners: NDArray[np.float64]  # (B, N, 2, 2), zero on padding
    image: NDArray[np.float64]  # (B, N, 2) normalized image points
    mask: NDArray[np.bool_]  # (B, N)


def _pad(epochs: Sequence[EpochObservation], k: NDArray[np.float64], receiver: ReceiverSpec,
         weighting: Weighting) -> _Padded:
    count, width = len(epochs), max(1, max(len(e) for e in epochs))
    positions = np.zeros((count, width, 3))
    positions[..., 2] = 1.0
    t, snr = np.zeros((count, width, 2)), np.ones((count, width))
    mask = np.zeros((count, width), dtype=bool)
    for row, epoch in enumerate(epochs):
        n = len(epoch)
        if n:
            positions[row, :n], positions[row, n:] = epoch.led_positions, epoch.led_positions[0]
            t[row, :n], snr[row, :n], mask[row, :n] = epoch.t, epoch.snr, True
    image = (k[:2] - mu_to_spot(t, receiver.aperture_radius, clip=True)) / k[2]
    whiteners = (normdiff_whitener(t, snr, receiver.noise_correlation)
                 if weighting is Weighting.SIGMA else np.broadcast_to(np.eye(2), (*t.shape, 2)))
    whiteners = np.where(mask[..., None, None], whiteners, 0.0)
    return _Padded(positions, t, whiteners, image, mask)


def _polar(matrices: NDArray[np.float64]) -> NDArray[np.float64]:
    """Nearest rotations (Frobenius) of a stack of 3x3 matrices."""
    u, _, vt = np.linalg.svd(matrices)
    sign = np.ones(matrices.shape[:-1])
    sign[..., 2] = np.sign(np.linalg.det(u @ vt))
    return (u * sign[..., None, :]) @ vt


def homography_poses(padded: _Padded, world_T_plane: tuple[NDArray[np.float64], NDArray[np.float64]]
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Batched planar initialization: normalized DLT of the plane-to-image homography, decomposed.

    Returns ``world_R_rx`` (B, 3, 3) and ``world_t_rx`` (B, 3).
    """
    plane_R, plane_t = world_T_plane
    local = np.einsum("ji,bnj->bni", plane_R, padded.led_positions - plane_t)[..., :2]
    weight = padded.mask.astype(float)
    counts = weight.sum(axis=1, keepdims=True)

    def normalizer(points):  # Hartley: centroid at 0, mean distance sqrt(2)
        centre = (points * weight[..., None]).sum(axis=1) / counts
        spread = (np.linalg.norm(points - centre[:, None], axis=-1) * weight).sum(axis=1) / counts[:, 0]
        scale = np.sqrt(2.0) / np.maximum(spread, 1e-12)
        matrix = np.zeros((points.shape[0], 3, 3))
        matrix[:, 0, 0] = matrix[:, 1, 1] = scale
        matrix[:, :2, 2] = -scale[:, None] * centre
        matrix[:, 2, 2] = 1.0
        return matrix

    world_n, image_n = normalizer(local), normalizer(padded.image)
    homogeneous = np.concatenate([local, np.ones_like(local[..., :1])], axis=-1)
    x = np.einsum("bij,bnj->bni", world_n, homogeneous)
    u = np.einsum("bij,bnj->bni", image_n, np.concatenate(
        [padded.image, np.ones_like(padded.image[..., :1])], axis=-1))
    zeros = np.zeros_like(x)
    rows_u = np.concatenate([x, zeros, -u[..., :1] * x], axis=-1)
    rows_v = np.concatenate([zeros, x, -u[..., 1:2] * x], axis=-1)
    system = np.concatenate([rows_u, rows_v], axis=1) * np.concatenate([weight, weight], axis=1)[..., None]
    # with both point sets normalized, h33 is far from 0: fix it to 1 and solve 8 normal equations
    normal = np.swapaxes(system[..., :8], 1, 2) @ system[..., :8]
    rhs = -(np.swapaxes(system[..., :8], 1, 2) @ system[..., 8:9])
    entries = np.concatenate([np.linalg.solve(normal, rhs)[..., 0], np.ones((len(system), 1))], axis=1)
    homography = np.linalg.inv(image_n) @ entries.reshape(-1, 3, 3) @ world_n
    # H ~ [r1 r2 t] of rx_T_plane; scale from the rotation columns, sign from cheirality
    scale = 2.0 / (np.linalg.norm(homography[:, :, 0], axis=1)
                   + np.linalg.norm(homography[:, :, 1], axis=1))
    homography = homography * scale[:, None, None]
    centre = (homogeneous * weight[..., None]).sum(axis=1) / counts
    depth = np.einsum("bj,bj->b", homography[:, 2], centre)
    homography *= np.where(depth < 0, -1.0, 1.0)[:, None, None]
    r1, r2 = homography[:, :, 0], homography[:, :, 1]
    rx_R_plane = _polar(np.stack([r1, r2, np.cross(r1, r2)], axis=-1))
    rx_t_plane = homography[:, :, 2]
    world_R_rx = plane_R @ np.swapaxes(rx_R_plane, 1, 2)
    world_t_rx = plane_t + np.einsum("ij,bj->bi", plane_R,
                                     -np.einsum("bji,bj->bi", rx_R_plane, rx_t_plane))
    return world_R_rx, world_t_rx


def _exp_so3(omega: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rodrigues' formula for a stack of rotation vectors (B, 3)."""
    angle = np.linalg.norm(omega, axis=-1)
    axis = omega / np.maximum(angle, 1e-300)[:, None]
    x, y, z = axis.T
    zero = np.zeros_like(x)
    skew = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(-1, 3, 3)
    s, c = np.sin(angle)[:, None, None], (1.0 - np.cos(angle))[:, None, None]
    return np.eye(3) + s * skew + c * skew @ skew


def _cost_and_system(padded: _Padded, rotation, translation, k, aperture_radius, jacobians):
    prediction = predict_mu(rotation, translation, padded.led_positions, k, aperture_radius,
                            jacobians=jacobians)
    w = padded.whiteners
    difference = prediction.mu - padded.t
    # 2x2 whitening written out: numpy's matmul is slow on many tiny matrices
    residual = np.stack([w[..., 0, 0] * difference[..., 0] + w[..., 0, 1] * difference[..., 1],
                         w[..., 1, 0] * difference[..., 0] + w[..., 1, 1] * difference[..., 1]],
                        axis=-1)
    cost = 0.5 * np.sum(residual**2, axis=(1, 2))
    if not jacobians:
        return cost, None, None
    d_mu = prediction.d_mu_d_pose
    whitened = np.stack([w[..., 0, 0, None] * d_mu[..., 0, :] + w[..., 0, 1, None] * d_mu[..., 1, :],
                         w[..., 1, 0, None] * d_mu[..., 0, :] + w[..., 1, 1, None] * d_mu[..., 1, :]],
                        axis=-2)
    flat_j = whitened.reshape(residual.shape[0], -1, 6)
    flat_jt = np.swapaxes(flat_j, 1, 2)
    return (cost, flat_jt @ flat_j,
            (flat_jt @ residual.reshape(residual.shape[0], -1, 1))[..., 0])


def estimate_poses_batched(epochs: Sequence[EpochObservation], receiver: ReceiverSpec, *,
                           intrinsics: Intrinsics | None = None,
                           weighting: Weighting | str = Weighting.SIGMA,
                           max_iterations: int = 50, relative_tolerance: float = 1e-12,
                           step_tolerance: float = 1e-13) -> BatchedPoses:
    """Estimate the pose of every epoch (module docstring); the batch's arrays are (B, ...).

    An epoch has converged when an accepted step decreases its cost by less than
    ``relative_tolerance`` (relative) or is smaller than ``step_tolerance`` (rad, m): the stopping
    rules of :func:`~qada_gtsam.estimation.solver.levenberg_marquardt`.
    """
    weighting = Weighting(weighting)
    k = (intrinsics or receiver.intrinsics).as_vector()
    padded = _pad(epochs, k, receiver, weighting)
    count = len(epochs)
    sizes = padded.mask.sum(axis=1)
    rotation = np.tile(np.eye(3), (count, 1, 1))
    translation = np.zeros((count, 3))
    started = sizes >= 3
    planar_rows = np.flatnonzero(sizes >= 4)
    all_leds = np.concatenate([e.led_positions for e in epochs if len(e)]) if any(
        len(e) for e in epochs) else np.zeros((0, 3))
    if planar_rows.size and all_leds.shape[0] >= 4 and is_coplanar(all_leds):
        centroid = all_leds.mean(axis=0)
        _, _, rows = np.linalg.svd(all_leds - centroid, full_matrices=False)
        plane_R = rows.T.copy()
        if np.linalg.det(plane_R) < 0:
            plane_R[:, 2] *= -1.0
        subset = _Padded(*(getattr(padded, name)[planar_rows] for name in
                           ("led_positions", "t", "whiteners", "image", "mask")))
        rotation[planar_rows], translation[planar_rows] = homography_poses(subset,
                                                                           (plane_R, centroid))
        fallback = np.flatnonzero(started & (sizes < 4))
    else:
        fallback = np.flatnonzero(started)
    for row in fallback:
        pose, _ = initial_pose(epochs[row], k, receiver.aperture_radius)
        if pose is None:
            started[row] = False
            continue
        rotation[row], translation[row] = pose.rotation().matrix(), np.asarray(pose.translation())
    # points must be in front of the initial pose for the measurement function
    p_z = np.einsum("bji,bnj->bni", rotation, padded.led_positions - translation[:, None])[..., 2]
    started &= np.all((p_z > 0) | ~padded.mask, axis=1)
    rotation[~started], translation[~started] = np.eye(3), np.array([0.0, 0.0, -1e3])
    damping = np.full(count, 1e-6)
    active = started.copy()
    converged = np.zeros(count, dtype=bool)
    iterations = 0
    while iterations < max_iterations and active.any():
        iterations += 1
        rows = np.flatnonzero(active)
        sub = _Padded(*(getattr(padded, name)[rows] for name in
                        ("led_positions", "t", "whiteners", "image", "mask")))
        cost, hessian, gradient = _cost_and_system(sub, rotation[rows], translation[rows], k,
                                                   receiver.aperture_radius, True)
        diagonal = np.einsum("bii->bi", hessian)
        damped = hessian + (damping[rows][:, None] * np.maximum(diagonal, 1e-12))[..., None] * np.eye(6)
        step = -np.linalg.solve(damped, gradient[..., None])[..., 0]
        new_rotation = rotation[rows] @ _exp_so3(step[:, :3])
        new_translation = translation[rows] + np.einsum("bij,bj->bi", rotation[rows], step[:, 3:])
        p_z = np.einsum("bji,bnj->bni", new_rotation, sub.led_positions
                        - new_translation[:, None])[..., 2]
        valid = np.all((p_z > 0) | ~sub.mask, axis=1)
        new_cost = np.full(rows.size, np.inf)
        if valid.any():
            new_cost[valid], _, _ = _cost_and_system(
                _Padded(*(getattr(sub, name)[valid] for name in
                          ("led_positions", "t", "whiteners", "image", "mask"))),
                new_rotation[valid], new_translation[valid], k, receiver.aperture_radius, False)
        accept = new_cost <= cost
        accepted = rows[accept]
        rotation[accepted], translation[accepted] = new_rotation[accept], new_translation[accept]
        damping[accepted] = np.maximum(damping[accepted] / 10.0, 1e-12)
        damping[rows[~accept]] *= 10.0
        decrease = cost - new_cost
        done = accept & ((decrease <= relative_tolerance * np.maximum(cost, 1e-300))
                         | (np.max(np.abs(step), axis=1) <= step_tolerance))
        converged[rows[done]] = True
        active[rows[done | (damping[rows] > 1e8)]] = False
    return BatchedPoses(rotation, translation, converged & started, iterations)
