"""The per-epoch estimator's solve: the Levenberg-Marquardt of many epochs at once, numpy batched
over epochs, no Python loop per epoch (the one per-epoch LM; the front is
:mod:`~qada_gtsam.per_epoch.estimate`).

The cost, weighting and measurement function of the normalized-difference factor
(:mod:`~qada_gtsam.factors.normdiff`), minimized on the 6-vector of each pose with the damping
rules of :func:`~qada_gtsam.graphs.solver.damped_loop`: the GTSAM graph of one epoch
(:mod:`~qada_gtsam.per_epoch.reference_graph`) is its reference.
Initialization is batched as well, for LEDs on or near one plane (a ceiling, a bench: within
:data:`NEARLY_COPLANAR`): the normalized image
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
from qada_gtsam.epoch_table import noise_known_flags
from qada_gtsam.factors.normdiff import Robust, Weighting, robust_residuals
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model import so3
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.per_epoch.padding import PaddedEpochs, pad_epochs, take_rows
from qada_gtsam.per_epoch.start import initial_pose, is_coplanar

#: LEDs this close to a plane (smallest / largest singular value of the centred positions) start
#: from the batched homography of their best-fit plane: a surveyed ceiling is never exactly
#: flat (1 cm of survey error at 2 m spread is 0.003), and the start only has to reach the basin
#: (Levenberg-Marquardt then solves the exact positions). Before, such a map sent every epoch
#: to the per-epoch closed form: 4.6 s of a 60 s log's 8.8 s smooth.
NEARLY_COPLANAR = 0.02
#: The Marquardt damping an epoch starts from, and beyond which no step decreases its cost (it
#: has converged): those of :func:`~qada_gtsam.graphs.solver.damped_loop`, so that the batch
#: takes the reference graph's steps (on a robust cost from a far start, another damping sequence
#: can end in another minimum).
_LAMBDA_START = 1e-4
_LAMBDA_MAX = 1e12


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
        Iterations of the batch: the candidates, accepted or not, of the slowest epoch.
    squared_distances : ndarray, shape (B, N), optional
        With a robust loss: each LED's squared Mahalanobis distance ``d_j^2`` at the estimate
        (NaN on padding), for the per-LED outlier test.
    covariances : ndarray, shape (B, 6, 6), optional
        ``(J^T J)^-1`` at each estimate in GTSAM's tangent ``[omega, v]`` (the sandwich for
        ``unweighted``), scaled by the a-posteriori variance factor where the noise level is
        unknown (when asked for).
    costs : ndarray, shape (B,), optional
        ``0.5 * sum of squared whitened residuals`` at each estimate (the factor's cost, the
        robust loss included; NaN where an epoch did not start).
    steps : ndarray of int, shape (B,), optional
        Accepted steps of each epoch.
    variance_factors : ndarray, shape (B,), optional
        The factor applied to ``covariances`` (1 where the noise level is known; with
        ``covariances``).
    saturated : ndarray of int, shape (B,), optional
        LEDs whose predicted spot leaves ``|s_j| < l`` at the estimate (with ``covariances``).
    initializers : tuple of str, optional
        Where each epoch started: ``given``, ``homography`` or the closed form's name.
    reasons : tuple of str, optional
        Why each epoch stopped or failed (:func:`~qada_gtsam.graphs.solver.damped_loop`'s
        reasons, or why it did not start).
    """

    world_R_rx: NDArray[np.float64]
    world_t_rx: NDArray[np.float64]
    ok: NDArray[np.bool_]
    iterations: int
    covariances: NDArray[np.float64] | None = None
    squared_distances: NDArray[np.float64] | None = None
    costs: NDArray[np.float64] | None = None
    steps: NDArray[np.int64] | None = None
    variance_factors: NDArray[np.float64] | None = None
    saturated: NDArray[np.int64] | None = None
    initializers: tuple[str, ...] | None = None
    reasons: tuple[str, ...] | None = None


def _polar(matrices: NDArray[np.float64]) -> NDArray[np.float64]:
    """Nearest rotations (Frobenius) of a stack of 3x3 matrices."""
    u, _, vt = np.linalg.svd(matrices)
    sign = np.ones(matrices.shape[:-1])
    sign[..., 2] = np.sign(np.linalg.det(u @ vt))
    return (u * sign[..., None, :]) @ vt


def homography_poses(padded: PaddedEpochs, world_T_plane: tuple[NDArray[np.float64], NDArray[np.float64]]
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Batched planar initialization: normalized DLT of the plane-to-image homography, decomposed.

    Returns ``world_R_rx`` (B, 3, 3), ``world_t_rx`` (B, 3) and whether each homography was
    determined (B,): 4 LEDs of which 3 lie on a line leave it singular.
    """
    plane_R, plane_t = world_T_plane
    local = ((padded.led_positions - plane_t) @ plane_R)[..., :2]
    weight = padded.mask.astype(float)[..., None]
    counts = weight.sum(axis=1)

    def normalized(points):  # Hartley: centroid at 0, mean distance sqrt(2); padding weight 0
        centre = (points * weight).sum(axis=1) / counts
        offset = points - centre[:, None]
        spread = (np.sqrt(np.sum(offset**2, axis=-1, keepdims=True)) * weight).sum(axis=1) / counts
        scale = np.sqrt(2.0) / np.maximum(spread, 1e-12)
        return offset * scale[:, None] * weight, centre, scale[:, 0]

    x, world_centre, world_scale = normalized(local)
    u, image_centre, image_scale = normalized(padded.image)
    ones = weight
    zeros = np.zeros_like(weight)
    rows_u = np.concatenate([x, ones, zeros, zeros, zeros, -u[..., :1] * x, -u[..., :1]], axis=-1)
    rows_v = np.concatenate([zeros, zeros, zeros, x, ones, -u[..., 1:] * x, -u[..., 1:]], axis=-1)
    system = np.concatenate([rows_u, rows_v], axis=1)
    # with both point sets normalized, h33 is far from 0: fix it to 1 and solve 8 normal equations
    transposed = np.swapaxes(system[..., :8], 1, 2)
    normal = transposed @ system[..., :8]
    singular_values = np.linalg.svd(normal, compute_uv=False)
    determined = singular_values[:, -1] > 1e-12 * singular_values[:, 0]
    normal[~determined] = np.eye(8)
    solution = np.linalg.solve(normal, -(transposed @ system[..., 8:9]))
    normalized_h = np.concatenate([solution[..., 0], np.ones((len(system), 1))], axis=1)
    # undo the normalizations: H = T_image^-1 H_n T_world
    t_world = np.zeros((len(system), 3, 3))
    t_world[:, 0, 0] = t_world[:, 1, 1] = world_scale
    t_world[:, :2, 2] = -world_scale[:, None] * world_centre
    t_world[:, 2, 2] = 1.0
    t_image_inverse = np.zeros((len(system), 3, 3))
    t_image_inverse[:, 0, 0] = t_image_inverse[:, 1, 1] = 1.0 / image_scale
    t_image_inverse[:, :2, 2] = image_centre
    t_image_inverse[:, 2, 2] = 1.0
    homography = t_image_inverse @ normalized_h.reshape(-1, 3, 3) @ t_world
    homogeneous = np.concatenate([local, np.ones_like(local[..., :1])], axis=-1)
    # H ~ [r1 r2 t] of rx_T_plane; scale from the rotation columns, sign from cheirality
    scale = 2.0 / (np.linalg.norm(homography[:, :, 0], axis=1)
                   + np.linalg.norm(homography[:, :, 1], axis=1))
    homography = homography * scale[:, None, None]
    centre = (homogeneous * weight).sum(axis=1) / counts
    depth = np.sum(homography[:, 2] * centre, axis=1)
    homography *= np.where(depth < 0, -1.0, 1.0)[:, None, None]
    r1, r2 = homography[:, :, 0], homography[:, :, 1]
    rx_R_plane = _polar(np.stack([r1, r2, np.cross(r1, r2)], axis=-1))
    rx_t_plane = homography[:, :, 2]
    world_R_rx = plane_R @ np.swapaxes(rx_R_plane, 1, 2)
    plane_t_rx = -(np.swapaxes(rx_R_plane, 1, 2) @ rx_t_plane[..., None])[..., 0]
    world_t_rx = plane_t + plane_t_rx @ plane_R.T
    return world_R_rx, world_t_rx, determined & np.all(np.isfinite(world_t_rx), axis=1)


def _whiten(w: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``W_j x_j`` per LED for (B, N, 2, 2) and (B, N, 2[, 6]), the 2x2 product written out:
    numpy's matmul is slow on many tiny matrices."""
    if x.ndim == w.ndim - 1:
        return np.stack([w[..., 0, 0] * x[..., 0] + w[..., 0, 1] * x[..., 1],
                         w[..., 1, 0] * x[..., 0] + w[..., 1, 1] * x[..., 1]], axis=-1)
    return np.stack([w[..., 0, 0, None] * x[..., 0, :] + w[..., 0, 1, None] * x[..., 1, :],
                     w[..., 1, 0, None] * x[..., 0, :] + w[..., 1, 1, None] * x[..., 1, :]],
                    axis=-2)


def retract_poses(rotation: NDArray[np.float64], translation: NDArray[np.float64],
             step: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``T * Exp([omega, v])`` for stacks (B, 3, 3), (B, 3) and steps (B, 6) (rad, m): GTSAM's
    ``Pose3.retract``, whose translation is ``R V(omega) v`` with ``V`` the left Jacobian of
    SO(3), so that the batch takes the reference graph's steps."""
    omega, v = step[:, :3], step[:, 3:]
    angle = np.linalg.norm(omega, axis=1)
    small = angle < 0.1  # (angle - sin) / angle^3 by its series: the closed form cancels
    safe = np.where(angle > 0.0, angle, 1.0)
    first = 2.0 * (np.sin(0.5 * safe) / safe) ** 2  # (1 - cos) / angle^2
    square = angle**2
    second = np.where(small, 1.0 / 6.0 - square / 120.0 + square**2 / 5040.0
                      - square**3 / 362880.0 + square**4 / 39916800.0,
                      (safe - np.sin(safe)) / safe**3)
    cross = np.cross(omega, v)
    moved = v + first[:, None] * cross + second[:, None] * np.cross(omega, cross)
    return rotation @ so3.exp(omega), translation + (rotation @ moved[..., None])[..., 0]


def _cost_and_system(padded: PaddedEpochs, rotation, translation, k, aperture_radius, jacobians,
                     robust: Robust = Robust.NONE, blocks: bool = False):
    """Cost, normal matrix (B, 6, 6) and gradient (B, 6); with ``blocks`` also the factors'
    per-LED Jacobian blocks (B, N, 2, 6), the robust loss included."""
    prediction = predict_mu(rotation, translation, padded.led_positions, k, aperture_radius,
                            jacobians=jacobians, luminaires=padded.luminaires)
    w = padded.whiteners
    difference = prediction.mu - padded.t
    behind = (prediction.p_rx[..., 2] <= 0.0) & padded.mask
    if robust is Robust.NONE and not behind.any():
        residual = _whiten(w, difference)
    else:  # the factor's residuals and their exact chain (normdiff.py), LEDs behind included
        residual, w, _ = robust_residuals(
            difference, w, robust, behind=behind,
            distance_whiteners=None if robust is Robust.NONE else padded.sigma_whiteners)
    cost = 0.5 * np.sum(residual**2, axis=(1, 2))
    if not jacobians:
        return cost, None, None
    whitened = _whiten(w, prediction.d_mu_d_pose)
    whitened[behind] = 0.0
    flat_j = whitened.reshape(residual.shape[0], -1, 6)
    flat_jt = np.swapaxes(flat_j, 1, 2)
    system = (cost, flat_jt @ flat_j,
              (flat_jt @ residual.reshape(residual.shape[0], -1, 1))[..., 0])
    return (*system, whitened) if blocks else system


def whitened_jacobians(padded: PaddedEpochs, world_R_rx: NDArray[np.float64],
                       world_t_rx: NDArray[np.float64], k: NDArray[np.float64],
                       aperture_radius: float) -> NDArray[np.float64]:
    """The whitened residuals' Jacobians per LED, shape (B, N, 2, 6), in GTSAM's tangent
    ``[omega, v]`` at each pose (zero on padding and for LEDs behind the receiver): the blocks of
    the factor's linearization, without a robust loss."""
    *_, blocks = _cost_and_system(padded, world_R_rx, world_t_rx, k, aperture_radius, True,
                                  blocks=True)
    return np.where(padded.mask[..., None, None], blocks, 0.0)


def _sandwich(information: NDArray[np.float64], blocks: NDArray[np.float64],
              sigma_whiteners: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``(J^T J)^-1 J^T Sigma J (J^T J)^-1`` per epoch from the unweighted blocks (B, N, 2, 6)
    (:func:`~qada_gtsam.assessment.covariance.sandwich`, batched)."""
    bread = np.linalg.pinv(information, hermitian=True)
    inverse = np.zeros_like(sigma_whiteners)
    inverse[mask] = np.linalg.inv(sigma_whiteners[mask])  # Sigma_j = W_j^-1 W_j^-T
    scaled = np.einsum("bnji,bnjk->bnik", inverse, blocks)
    meat = np.einsum("bnij,bnik->bjk", scaled, scaled)
    return bread @ meat @ bread


def estimate_poses_batched(epochs: Sequence[EpochObservation], receiver: ReceiverSpec, *,
                           intrinsics: Intrinsics | None = None,
                           weighting: Weighting | str = Weighting.SIGMA,
                           robust: Robust | str = Robust.NONE, covariances: bool = False,
                           initial: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
                           closed_form_below: int = 4, max_iterations: int = 50,
                           relative_tolerance: float = 1e-10,
                           step_tolerance: float = 1e-13,
                           absolute_tolerance: float = 1e-28,
                           weights_mu: Sequence[NDArray[np.float64] | None] | None = None
                           ) -> BatchedPoses:
    """Estimate the pose of every epoch (module docstring); the batch's arrays are (B, ...).

    Levenberg-Marquardt per epoch by the rules of
    :func:`~qada_gtsam.graphs.solver.damped_loop` (its damping, a candidate accepted when its
    cost does not increase, at most ``max_iterations`` accepted steps): an epoch has converged
    when an accepted step decreases its cost by less than ``relative_tolerance`` (relative) or is
    smaller than ``step_tolerance`` (rad, m), when its cost is at most ``absolute_tolerance``, or
    when no step decreases it at the largest damping. The per-epoch estimate
    (:func:`~qada_gtsam.per_epoch.estimate.estimate_poses`) and the robust search pass a
    relative tolerance of 1e-12 (the GTSAM graph's, :func:`~qada_gtsam.graphs.solver.
    levenberg_marquardt`); at 1e-10 the estimates differ from those by at most 7e-7 (rad, m) on
    the office path at 5 W, a thousandth of their standard deviation, for 6% fewer iterations.
    A candidate with an LED behind the receiver is costed as the factor costs it
    (:func:`~qada_gtsam.factors.normdiff.robust_residuals`), and an estimate with one has not
    converged ("diverged"). Extended luminaires (the epochs' ``luminaires``) are averaged over
    their discs as the factors average them. ``robust`` is the factors' per-LED loss, without
    the outlier test and exclusion
    (:func:`~qada_gtsam.per_epoch.exclusion.estimate_poses_robust` adds them):
    :attr:`BatchedPoses.squared_distances` let a caller run that test. ``covariances`` also
    returns :attr:`BatchedPoses.covariances` (the sandwich for ``unweighted``). ``initial``
    (``world_R_rx`` (B, 3, 3), ``world_t_rx`` (B, 3)) replaces the batched closed form; without
    it, epochs of fewer than ``closed_form_below`` LEDs start from the per-epoch closed form
    (:func:`~qada_gtsam.per_epoch.start.initial_pose`, on the image points the padding
    already computed), keeping the homography where that finds none. ``weights_mu`` (per
    epoch (N_i, 2) or ``None``) is where ``Sigma`` is evaluated
    (:func:`~qada_gtsam.per_epoch.padding.pad_epochs`).
    """
    robust = Robust(robust)
    covariances_wanted = covariances
    weighting = Weighting(weighting)
    k = (intrinsics or receiver.intrinsics).model_vector()
    padded = pad_epochs(epochs, k, receiver, weighting, weights_mu)
    count = len(epochs)
    sizes = padded.mask.sum(axis=1)
    rotation = np.tile(np.eye(3), (count, 1, 1))
    translation = np.zeros((count, 3))
    started = sizes >= 3
    reason = np.where(started, _CONVERGED, _TOO_FEW)
    initializers = np.full(count, "homography" if initial is None else "given", dtype=object)
    starts: dict[int, str] = {}  # row -> why its closed form failed
    planar_rows = np.flatnonzero(sizes >= 4) if initial is None else np.zeros(0, np.int64)
    homography = np.zeros(count, dtype=bool)  # rows with a determined homography start
    all_leds = (padded.led_positions[padded.mask] if padded.mask.any() else np.zeros((0, 3)))
    if planar_rows.size and all_leds.shape[0] >= 4 and is_coplanar(all_leds,
                                                                    NEARLY_COPLANAR):
        centroid = all_leds.mean(axis=0)
        _, _, rows = np.linalg.svd(all_leds - centroid, full_matrices=False)
        plane_R = rows.T.copy()
        if np.linalg.det(plane_R) < 0:
            plane_R[:, 2] *= -1.0
        subset = take_rows(padded, planar_rows, count)
        rotation[planar_rows], translation[planar_rows], determined = homography_poses(
            subset, (plane_R, centroid))
        homography[planar_rows[determined]] = True
        fallback = np.flatnonzero(started & ((sizes < closed_form_below) | ~homography))
    elif initial is None:
        fallback = np.flatnonzero(started)
    else:
        rotation, translation = np.array(initial[0], dtype=float), np.array(initial[1], dtype=float)
        fallback = np.zeros(0, np.int64)
    for row in fallback:
        pose, source = initial_pose(epochs[row], k, receiver.aperture_radius,
                                    image=padded.image[row, :sizes[row]])
        if pose is None:
            started[row] = bool(homography[row])
            starts[int(row)] = source
            continue
        rotation[row], translation[row] = pose.rotation().matrix(), np.asarray(pose.translation())
        initializers[row] = source
    reason[~started & (sizes >= 3)] = _NO_START
    # points must be in front of the initial pose for the measurement function
    p_z = ((padded.led_positions - translation[:, None]) @ rotation)[..., 2]
    behind_start = started & ~np.all((p_z > 0) | ~padded.mask, axis=1)
    reason[behind_start], started[behind_start] = _BEHIND_START, False
    rotation[~started], translation[~started] = np.eye(3), np.array([0.0, 0.0, -1e3])
    # Levenberg-Marquardt with one linearization per accepted step: the candidate's cost and
    # normal equations are computed together and kept if the candidate is accepted; a rejected
    # candidate is damped_loop's inner retry with ten times the damping
    damping = np.full(count, _LAMBDA_START)
    active = started.copy()
    converged = np.zeros(count, dtype=bool)
    steps = np.zeros(count, dtype=np.int64)  # accepted steps (damped_loop's iterations)
    cost, hessian, gradient = np.zeros(count), np.zeros((count, 6, 6)), np.zeros((count, 6))
    rows = np.flatnonzero(active)
    if rows.size:
        cost[rows], hessian[rows], gradient[rows] = _cost_and_system(
            take_rows(padded, rows, count), rotation[rows], translation[rows], k,
            receiver.aperture_radius, True, robust)
    iterations = 0
    while True:
        zero = active & (cost <= absolute_tolerance)  # as damped_loop: a cost at zero
        converged[zero], active[zero], reason[zero] = True, False, _ZERO_COST
        rows = np.flatnonzero(active)
        if not rows.size:
            break
        iterations += 1
        sub = take_rows(padded, rows, count)
        diagonal = np.einsum("bii->bi", hessian[rows])
        damped = hessian[rows] + (damping[rows][:, None]
                                  * np.maximum(diagonal, 1e-12))[..., None] * np.eye(6)
        step = -np.linalg.solve(damped, gradient[rows][..., None])[..., 0]
        new_rotation, new_translation = retract_poses(rotation[rows], translation[rows], step)
        new_cost, new_hessian, new_gradient = _cost_and_system(
            sub, new_rotation, new_translation, k, receiver.aperture_radius, True, robust)
        accept = np.isfinite(new_cost) & (new_cost <= cost[rows])
        decrease = cost[rows] - new_cost
        relative = decrease <= relative_tolerance * np.maximum(cost[rows], 1e-300)
        done = accept & (relative | (np.max(np.abs(step), axis=1) <= step_tolerance))
        reason[rows[done]] = np.where(relative[done], _CONVERGED, _SMALL_STEP)
        accepted = rows[accept]
        rotation[accepted], translation[accepted] = new_rotation[accept], new_translation[accept]
        cost[accepted], hessian[accepted] = new_cost[accept], new_hessian[accept]
        gradient[accepted] = new_gradient[accept]
        steps[accepted] += 1
        damping[accepted] = np.maximum(damping[accepted] / 10.0, 1e-12)
        damping[rows[~accept]] *= 10.0
        # as damped_loop: no step decreasing the cost at the largest damping is convergence
        stuck = damping[rows] > _LAMBDA_MAX
        converged[rows[done | stuck]] = True
        reason[rows[stuck & ~done]] = _STUCK
        exhausted = accept & (steps[rows] >= max_iterations)  # not converged, unless done
        reason[rows[exhausted & ~done]] = _EXHAUSTED
        active[rows[done | stuck | exhausted]] = False
    # an LED behind the receiver at the estimate is a diverged solve
    p_z = ((padded.led_positions - translation[:, None]) @ rotation)[..., 2]
    diverged = started & ~np.all((p_z > 0) | ~padded.mask, axis=1)
    converged &= ~diverged
    reason[diverged] = _DIVERGED
    covariances = squared = factors = saturated = None
    if robust is not Robust.NONE or covariances_wanted:  # d_j^2 at the estimate
        prediction = predict_mu(rotation, translation, padded.led_positions, k,
                                receiver.aperture_radius, luminaires=padded.luminaires)
        whitened = _whiten(padded.sigma_whiteners, prediction.mu - padded.t)
        squared = np.where(padded.mask, np.sum(whitened**2, axis=-1), np.nan)
        saturated = np.count_nonzero(np.any(np.abs(prediction.spots) >= receiver.aperture_radius,
                                            axis=-1) & padded.mask, axis=1)
    if covariances_wanted:
        if weighting is Weighting.SIGMA:
            covariances = np.linalg.pinv(hessian, hermitian=True)
        else:
            *_, blocks = _cost_and_system(padded, rotation, translation, k,
                                          receiver.aperture_radius, True, robust, blocks=True)
            covariances = _sandwich(hessian, blocks, padded.sigma_whiteners, padded.mask)
        unknown = ~noise_known_flags(epochs)
        redundancy = 2 * sizes - 6
        factors = np.ones(count)
        if unknown.any():  # variance_factor(): |r|^2 / (m - n) of the sigma-whitened residual
            residual_norm = np.nansum(squared, axis=1)
            factor = np.where(redundancy > 0, residual_norm / np.maximum(redundancy, 1), 1.0)
            covariances[unknown] *= factor[unknown, None, None]
            factors[unknown] = factor[unknown]
    if robust is Robust.NONE:
        squared = None
    reasons = tuple(f"initialization failed: {starts[row]}" if code == _NO_START and row in starts
                    else _REASONS[code].format(leds=int(sizes[row]), max_iterations=max_iterations)
                    for row, code in enumerate(reason.tolist()))
    initializers[~started] = ""
    return BatchedPoses(rotation, translation, converged & started, iterations, covariances,
                        squared, np.where(started, cost, np.nan), steps, factors, saturated,
                        tuple(initializers.tolist()), reasons)


#: Why an epoch stopped or failed (:attr:`BatchedPoses.reasons`): damped_loop's reasons.
_CONVERGED, _SMALL_STEP, _ZERO_COST, _STUCK, _EXHAUSTED = 0, 1, 2, 3, 4
_DIVERGED, _TOO_FEW, _NO_START, _BEHIND_START = 5, 6, 7, 8
_REASONS = ("relative decrease below tolerance", "step below tolerance", "cost at zero",
            "no step decreases the cost further", "no convergence in {max_iterations} iterations",
            "diverged: an LED is behind the receiver at the estimate",
            "{leds} usable LED(s); a pose needs at least 3",
            "initialization failed: no closed-form pose",
            "initialization failed: an LED is behind the receiver at the start")
