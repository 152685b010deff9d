"""The receiver as built: quadrant gains, a dead cross and extended luminaires.

The effective area of quadrant ``i`` for an LED is ``G_i * mean_q A_i(s(p_q))``: the gain-weighted
overlap (:func:`~qada_gtsam.model.aperture.quadrant_areas`, with the dead cross) averaged over the
points ``p_q`` of the LED's emitting disc (a 7-point rule exact for polynomials of degree 5 on the
disc; a point source has one point). The RSS is proportional to it (the channel of
:mod:`~qada_gtsam.model.channel`), and the normalized differences are
``t = D y / sum(y)`` of it (eq. 16). With the ideal parameters and point sources this is the paper's
model exactly (``sum A = pi l^2`` and ``D A / (pi l^2) = mu`` of eq. 21).

Parameters come as the model vector of :mod:`qada_gtsam.intrinsics`: ``k = [um, vm, h]`` (ideal
quadrants) or ``theta = [um, vm, h, gain_2, gain_3, gain_4, gap]``; Jacobians are taken with
respect to every entry of the vector given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.model.aperture import mu_to_spot, quadrant_areas
from qada_gtsam.model.observation import DIFFERENCE_MATRIX
from qada_gtsam.model.projection import points_in_receiver, project, projection_jacobians

#: Radon's 7-point rule on the unit disc (degree 5): the centre and six points at radius sqrt(2/3).
_RING = np.sqrt(2.0 / 3.0)
DISC_POINTS = np.array([[0.0, 0.0]] + [[_RING * np.cos(a), _RING * np.sin(a)]
                                       for a in np.arange(6) * np.pi / 3.0])
DISC_WEIGHTS = np.array([0.25] + [0.125] * 6)


@dataclass(frozen=True)
class Luminaires:
    """Emitting discs of the LEDs of one epoch (or map), or of a batch of epochs.

    Attributes
    ----------
    radii : ndarray, shape (..., N)
        Disc radius, m (0: a point source).
    normals : ndarray, shape (..., N, 3)
        Unit emission directions: each disc lies in the plane normal to its LED's.
    """

    radii: NDArray[np.float64]
    normals: NDArray[np.float64]

    def subset(self, rows: NDArray[np.int64] | NDArray[np.bool_]) -> Luminaires:
        return Luminaires(self.radii[rows], self.normals[rows])

    def points(self, led_positions: NDArray[np.float64]) -> NDArray[np.float64]:
        """Quadrature points of every disc in the world frame, shape (..., N, 7, 3), m, for
        ``led_positions`` (..., N, 3)."""
        normals = self.normals
        helper = np.where(np.abs(normals[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]),
                          np.array([0.0, 1.0, 0.0]))
        first = np.cross(normals, helper)
        first /= np.linalg.norm(first, axis=-1, keepdims=True)
        second = np.cross(normals, first)
        offsets = (DISC_POINTS[:, :1] * first[..., None, :]
                   + DISC_POINTS[:, 1:] * second[..., None, :])
        return led_positions[..., None, :] + self.radii[..., None, None] * offsets


def luminaires_or_none(radii: NDArray[np.float64] | None,
                       normals: NDArray[np.float64]) -> Luminaires | None:
    """:class:`Luminaires` when any radius is positive, else ``None`` (point sources)."""
    if radii is None or not np.any(np.asarray(radii) > 0.0):
        return None
    return Luminaires(np.asarray(radii, dtype=np.float64), np.asarray(normals, dtype=np.float64))


@dataclass(frozen=True)
class AreaPrediction:
    """Effective quadrant areas of the LEDs seen from one or more poses, ``...`` the poses.

    Attributes
    ----------
    areas : ndarray, shape (..., N, 4)
        ``G_i mean_q A_i``, m^2.
    spots : ndarray, shape (..., N, 2)
        Spot centres of the LEDs' centres, m.
    p_rx : ndarray, shape (..., N, 3)
        LED centres in the receiver frame, m.
    d_areas_d_pose : ndarray, shape (..., N, 4, 6), optional
        For ``T * Exp([omega, v])``.
    d_areas_d_params : ndarray, shape (..., N, 4, P), optional
        With respect to the model vector (P = 3 or 7).
    """

    areas: NDArray[np.float64]
    spots: NDArray[np.float64]
    p_rx: NDArray[np.float64]
    d_areas_d_pose: NDArray[np.float64] | None = None
    d_areas_d_params: NDArray[np.float64] | None = None


def split_parameters(params: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                           NDArray[np.float64], float]:
    """``(k, gains (4,), gap)`` of a model vector of size 3 or 7."""
    params = np.asarray(params, dtype=np.float64)
    if params.shape[-1] == 3:
        return params, np.ones(4), 0.0
    return params[:3], np.concatenate([[1.0], params[3:6]]), float(params[6])


def predict_areas(world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
                  led_positions: NDArray[np.float64], params: NDArray[np.float64],
                  aperture_radius: float, *, luminaires: Luminaires | None = None,
                  jacobians: bool = False) -> AreaPrediction:
    """Effective quadrant areas and, when asked, their analytic Jacobians (numpy kernel).

    Parameters
    ----------
    world_R_rx : ndarray, shape (..., 3, 3)
    world_t_rx : ndarray, shape (..., 3)
        Pose(s), m.
    led_positions : ndarray, shape (N, 3) or (..., N, 3)
        LED centres in the world frame, m (with the poses' leading shape: one map per pose).
    params : ndarray, shape (3,) or (7,)
        The model vector (:mod:`qada_gtsam.intrinsics`).
    aperture_radius : float
        ``l``, m.
    luminaires : Luminaires, optional
        Emitting discs (``None``: point sources), shaped as ``led_positions``.
    jacobians : bool

    Returns
    -------
    AreaPrediction
        LEDs behind the receiver (z <= 0) get finite, meaningless values: callers mask them.
    """
    params = np.asarray(params, dtype=np.float64)
    k, gains, gap = split_parameters(params)
    centres = points_in_receiver(world_R_rx, world_t_rx, led_positions)
    if luminaires is None:
        points, weights = centres[..., None, :], np.ones(1)
    else:
        world_points = luminaires.points(led_positions)  # (..., N, Q, 3)
        count, per_led = world_points.shape[-3:-1]
        points = points_in_receiver(world_R_rx, world_t_rx,
                                    world_points.reshape(*world_points.shape[:-3], -1, 3))
        points = points.reshape(*points.shape[:-2], count, per_led, 3)
        weights = DISC_WEIGHTS
    safe = np.where(points[..., 2:3] > 0.0, points, np.array([0.0, 0.0, 1.0]))
    spots = project(safe.reshape(*safe.shape[:-3], -1, 3), k).reshape(*safe.shape[:-1], 2)
    raw, d_spot, d_gap = quadrant_areas(spots, aperture_radius, gap, jacobians=jacobians)
    areas = gains * np.einsum("q,...qi->...i", weights, raw)
    centre_spots = (spots[..., 0, :] if luminaires is None  # the centre is the only point
                    else project(np.where(centres[..., 2:3] > 0.0, centres,
                                          np.array([0.0, 0.0, 1.0])), k))
    if not jacobians:
        return AreaPrediction(areas, centre_spots, centres)
    flat = safe.reshape(*safe.shape[:-3], -1, 3)
    d_spot_d_pose, d_spot_d_k = projection_jacobians(flat, k)
    d_spot_d_pose = d_spot_d_pose.reshape(*safe.shape[:-1], 2, 6)
    d_spot_d_k = d_spot_d_k.reshape(*safe.shape[:-1], 2, 3)
    weighted = weights[:, None, None] * d_spot  # (..., N, Q, 4, 2)
    d_pose = gains[:, None] * np.einsum("...qij,...qjk->...ik", weighted, d_spot_d_pose)
    d_k = gains[:, None] * np.einsum("...qij,...qjk->...ik", weighted, d_spot_d_k)
    if params.shape[-1] == 3:
        return AreaPrediction(areas, centre_spots, centres, d_pose, d_k)
    mean_raw = areas / gains
    d_gains = np.zeros((*areas.shape, 3))
    for column in range(3):  # gain_2..gain_4 scale quadrants 2..4
        d_gains[..., column + 1, column] = mean_raw[..., column + 1]
    d_gap_mean = gains * np.einsum("q,...qi->...i", weights, d_gap)
    d_params = np.concatenate([d_k, d_gains, d_gap_mean[..., None]], axis=-1)
    return AreaPrediction(areas, centre_spots, centres, d_pose, d_params)


def differences_of_areas(areas: NDArray[np.float64], d_areas: list[NDArray[np.float64]] | None = None
                         ) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    """Normalized differences ``t = D y / sum(y)`` of effective areas (eq. 16 without noise).

    Parameters
    ----------
    areas : ndarray, shape (..., 4)
    d_areas : list of ndarray, shape (..., 4, P_m), optional
        Jacobians of the areas, turned into Jacobians of ``t`` (``dt/dy = (D - t 1^T) / sum y``).

    Returns
    -------
    t : ndarray, shape (..., 2)
    d_t : list of ndarray, shape (..., 2, P_m)
    """
    total = areas.sum(axis=-1)
    safe_total = np.where(total > 0.0, total, 1.0)
    t = (areas @ DIFFERENCE_MATRIX[:2].T) / safe_total[..., None]
    if not d_areas:
        return t, []
    d_t_d_y = (DIFFERENCE_MATRIX[:2] - t[..., :, None]) / safe_total[..., None, None]
    return t, [d_t_d_y @ jacobian for jacobian in d_areas]


#: Newton steps of :func:`spot_from_differences` (each one squares the error: from eq. 29's start,
#: a percent-level gain or gap effect is below 1e-12 m after four).
_INVERSION_STEPS = 6


def spot_from_differences(t: NDArray[np.float64], params: NDArray[np.float64],
                          aperture_radius: float) -> NDArray[np.float64]:
    """Spot centres that give the normalized differences ``t`` (N, 2): eq. 29 for the paper's
    model, refined by Newton's method on the as-built areas (point sources) for ``theta``.

    A spot where the Newton system is singular (a quadrant dark) keeps eq. 29's value.
    """
    spots = mu_to_spot(t, aperture_radius, clip=True)
    params = np.asarray(params, dtype=np.float64)
    if params.shape[-1] == 3:
        return spots
    _, gains, gap = split_parameters(params)
    if gap == 0.0 and np.all(gains == 1.0):
        return spots
    limit = aperture_radius * (1.0 - 1e-9)
    for _ in range(_INVERSION_STEPS):
        areas, d_spot, _ = quadrant_areas(spots, aperture_radius, gap, jacobians=True)
        predicted, (jacobian,) = differences_of_areas(gains * areas, [gains[:, None] * d_spot])
        determinant = np.linalg.det(jacobian)
        solvable = np.abs(determinant) > 1e-12 * np.max(np.abs(jacobian), axis=(1, 2)) ** 2
        safe = np.where(solvable[:, None, None], jacobian, np.eye(2))
        step = np.linalg.solve(safe, (t - predicted)[..., None])[..., 0]
        spots = np.clip(spots + np.where(solvable[:, None], step, 0.0), -limit, limit)
    return spots
