"""Optical channel and RSS generation (paper eq. 11-15).

Per quadrant ``h_i = Gamma(phi) cos(theta) / (2 pi d^2) A_i`` inside the field of view, with the
Lambertian pattern ``Gamma(phi) = (gamma + 1) cos^gamma(phi)``, ``phi`` the emission angle at the LED,
``theta`` the incidence angle at the receiver and ``d`` the LED-aperture distance (the paper measures
``d`` to the spot, ``h`` ~ mm further: a relative difference below ``h / d``). The RSS is
``y = Rp Pt h + eta`` with ``eta ~ N(0, sigma_eta^2 C)``, ``C = (1 - rho) I + rho 1 1^T``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.model.spot_model import AreaPrediction, predict_areas


@dataclass(frozen=True)
class ChannelGeometry:
    """Geometry of every (pose, LED) link, arrays of shape (..., N) unless stated.

    Attributes
    ----------
    p_rx : ndarray, shape (..., N, 3)
        LED positions in the receiver frame, m.
    spots : ndarray, shape (..., N, 2)
        Spot centres, m (NaN where the LED is behind the receiver).
    distance : ndarray
        LED-aperture distance ``d``, m.
    cos_incidence : ndarray
        ``cos(theta)`` at the receiver.
    cos_emission : ndarray
        ``cos(phi)`` at the LED.
    areas : ndarray, shape (..., N, 4)
        Effective quadrant areas (:func:`~qada_gtsam.model.spot_model.predict_areas`: quadrant
        gains, dead cross, luminaire), m^2; meaningless where the LED is behind the receiver.
    """

    p_rx: NDArray[np.float64]
    spots: NDArray[np.float64]
    distance: NDArray[np.float64]
    cos_incidence: NDArray[np.float64]
    cos_emission: NDArray[np.float64]
    areas: NDArray[np.float64]


def channel_geometry(world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
                     led_map: LedMap, k: NDArray[np.float64], aperture_radius: float
                     ) -> ChannelGeometry:
    """Receiver-frame LEDs, spots, link angles and effective areas for pose(s) of shape
    (..., 3, 3) / (..., 3); ``k`` is the model vector, (3,) or (7,), and ``aperture_radius`` is
    ``l`` (m)."""
    return _geometry_of(predict_areas(world_R_rx, world_t_rx, led_map.positions, k,
                                      aperture_radius, luminaires=led_map.luminaires),
                        world_t_rx, led_map)


def channel_gains(geometry: ChannelGeometry, led_map: LedMap, receiver: ReceiverSpec, *,
                  lambertian_orders: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Quadrant channel gains ``h_i`` (eq. 13-14), dimensionless, shape (..., N, 4).

    Zero for LEDs behind the receiver, outside its field of view or not emitting toward it.
    ``lambertian_orders`` (N,) replaces the map's orders (an estimated order variable).
    """
    order = led_map.lambertian_orders if lambertian_orders is None else lambertian_orders
    cos_phi = np.clip(geometry.cos_emission, 0.0, 1.0)
    pattern = (order + 1.0) * cos_phi**order
    seen = (geometry.cos_incidence > np.cos(receiver.fov_half_angle)) & (geometry.cos_emission > 0)
    scale = np.where(seen, pattern * geometry.cos_incidence / (2.0 * np.pi * geometry.distance**2),
                     0.0)
    return scale[..., None] * np.where(seen[..., None], geometry.areas, 0.0)


def expected_rss(gains: NDArray[np.float64], led_map: LedMap,
                 receiver: ReceiverSpec) -> NDArray[np.float64]:
    """Noiseless RSS ``g = Rp Pt h`` (eq. 15), A, shape (..., N, 4); needs every LED's power."""
    if np.any(~np.isfinite(led_map.powers_w)):
        raise ValueError("the LED map lacks power_w for some LEDs: the RSS cannot be simulated")
    return led_gains(led_map, receiver)[:, None] * gains


def quadrant_noise_cholesky(noise_correlation: float) -> NDArray[np.float64]:
    """Lower Cholesky factor of ``C`` (ones on the diagonal, ``rho`` elsewhere), shape (4, 4)."""
    correlation = np.full((4, 4), noise_correlation) + (1.0 - noise_correlation) * np.eye(4)
    return np.linalg.cholesky(correlation)


def rss_covariance(rss: NDArray[np.float64], noise_std: float, noise_correlation: float,
                   power_sigma: float = 0.0) -> NDArray[np.float64]:
    """Covariance of a quad-tuple, ``sigma_eta^2 C + sigma_kappa^2 g g^T``, shape (..., 4, 4).

    The second term is the per-epoch power fluctuation ``kappa ~ N(1, sigma_kappa^2)`` of
    :func:`add_rss_noise` (exactly Gaussian: ``kappa g + eta`` is linear in two Gaussians), for
    the RSS ``rss`` (..., 4) standing in for ``g``.
    """
    correlation = np.full((4, 4), noise_correlation) + (1.0 - noise_correlation) * np.eye(4)
    outer = np.einsum("...i,...j->...ij", rss, rss)
    return noise_std**2 * correlation + power_sigma**2 * outer


def add_rss_noise(mean_rss: NDArray[np.float64], noise_std: float, noise_correlation: float,
                  rng: np.random.Generator, *, power_sigma: float = 0.0) -> NDArray[np.float64]:
    """Noisy RSS draws ``y = kappa g + eta`` (eq. 15) for mean RSS of shape (..., N, 4).

    Parameters
    ----------
    mean_rss : ndarray, shape (..., N, 4)
        Noiseless RSS ``g``.
    noise_std : float
        ``sigma_eta`` per quadrant, same unit as ``g``.
    noise_correlation : float
        ``rho``.
    rng : numpy.random.Generator
        Source of randomness.
    power_sigma : float
        ``sigma_kappa`` of the LED power fluctuation ``Pt = kappa Pt_m``, ``kappa ~ N(1, s^2)``,
        drawn per LED and epoch (0 disables it). The quadrant noise is drawn first, so runs with
        and without fluctuation share it for the same generator state.
    """
    white = rng.standard_normal(mean_rss.shape)
    noise = noise_std * white @ quadrant_noise_cholesky(noise_correlation).T
    if power_sigma <= 0.0:
        return mean_rss + noise
    kappa = 1.0 + power_sigma * rng.standard_normal(mean_rss.shape[:-1])
    return kappa[..., None] * mean_rss + noise


@dataclass(frozen=True)
class ChannelGainJacobians:
    """Quadrant channel gains ``h = lambda(T) A(s(T, k))`` and their Jacobians, ``...`` the poses.

    The RSS of LED ``j`` is ``kappa_j h_j`` with its gain ``kappa_j = Rp Pt_j`` (A).

    Attributes
    ----------
    h : ndarray, shape (..., N, 4)
        Dimensionless (zero where the LED is not seen).
    d_h_d_pose : ndarray, shape (..., N, 4, 6)
        ``d h / d [omega, v]`` for ``T * Exp([omega, v])``.
    d_h_d_intrinsics : ndarray, shape (..., N, 4, P)
        ``d h / d`` the model vector (P = 3 or 7).
    d_h_d_order : ndarray, shape (..., N, 4)
        ``d h / d gamma`` of the LED's own Lambertian order.
    """

    h: NDArray[np.float64]
    d_h_d_pose: NDArray[np.float64]
    d_h_d_intrinsics: NDArray[np.float64]
    d_h_d_order: NDArray[np.float64]


def channel_gain_jacobians(world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
                           led_map: LedMap, k: NDArray[np.float64], receiver: ReceiverSpec, *,
                           lambertian_orders: NDArray[np.float64] | None = None
                           ) -> ChannelGainJacobians:
    """Channel gains ``h = lambda(T) A(s(T, k))`` and their analytic Jacobians.

    With ``p = (x, y, z)`` the LED in the receiver frame, ``d = |p|`` and ``m = R^T n_L``,
    ``lambda = (gamma + 1) (-(m.p))^gamma z / (2 pi d^(gamma + 3))``. Under ``T * Exp([omega, v])``,
    ``d p = [p]x omega - v`` and ``d m = [m]x omega``, so ``m.p`` and ``d`` do not change with
    ``omega``: ``d ln(lambda) / d omega = (-y, x, 0) / z`` and
    ``d ln(lambda) / d v = -gamma m / (m.p) - e3 / z + (gamma + 3) p / d^2``;
    ``d ln(lambda) / d gamma = 1 / (gamma + 1) + ln(cos(phi))``. Valid inside the field of view,
    where the LED is usable; the Jacobians are zero where ``h`` is.

    Parameters
    ----------
    world_R_rx : ndarray, shape (..., 3, 3)
    world_t_rx : ndarray, shape (..., 3)
        Pose(s), m.
    led_map : LedMap
        The N LEDs (positions, normals, orders).
    k : ndarray, shape (3,) or (7,)
        The model vector: ``[um, vm, h]`` (m) or the as-built ``theta``.
    receiver : ReceiverSpec
        Aperture, field of view.
    lambertian_orders : ndarray, shape (N,), optional
        Replace the map's orders.
    """
    order = led_map.lambertian_orders if lambertian_orders is None else lambertian_orders
    prediction = predict_areas(world_R_rx, world_t_rx, led_map.positions, k,
                               receiver.aperture_radius, luminaires=led_map.luminaires,
                               jacobians=True)
    geometry = _geometry_of(prediction, world_t_rx, led_map)
    h = channel_gains(geometry, led_map, receiver, lambertian_orders=order)
    seen = h.sum(-1) > 0
    p = np.where(seen[..., None], geometry.p_rx, np.array([0.0, 0.0, 1.0]))
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    m = np.einsum("...ji,nj->...ni", world_R_rx, led_map.normals)  # R^T n per LED
    m_dot_p = np.where(seen, np.sum(m * p, axis=-1), -1.0)
    d_ln_omega = np.stack([-y / z, x / z, np.zeros_like(z)], axis=-1)
    d_ln_v = (-order[:, None] * m / m_dot_p[..., None]
              - np.stack([np.zeros_like(z), np.zeros_like(z), 1.0 / z], axis=-1)
              + (order[:, None] + 3.0) * p / np.sum(p * p, axis=-1)[..., None])
    d_ln_pose = np.concatenate([d_ln_omega, d_ln_v], axis=-1)
    cos_emission = np.where(seen, geometry.cos_emission, 1.0)
    d_ln_order = 1.0 / (order + 1.0) + np.log(cos_emission)
    areas = geometry.areas
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(seen, h.sum(-1) / areas.sum(-1), 0.0)  # lambda
    d_h_d_pose = scale[..., None, None] * (areas[..., :, None] * d_ln_pose[..., None, :]
                                           + prediction.d_areas_d_pose)
    d_h_d_k = scale[..., None, None] * prediction.d_areas_d_params
    return ChannelGainJacobians(h, d_h_d_pose, d_h_d_k, h * d_ln_order[..., None])


def _geometry_of(prediction: AreaPrediction, world_t_rx: NDArray[np.float64],
                 led_map: LedMap) -> ChannelGeometry:
    """The link geometry of an area prediction (one computation of the areas for both)."""
    p_rx = prediction.p_rx
    distance = np.linalg.norm(p_rx, axis=-1)
    spots = np.where(p_rx[..., 2:3] > 0.0, prediction.spots, np.nan)
    led_to_rx = world_t_rx[..., None, :] - led_map.positions
    cos_emission = np.einsum("...nj,nj->...n", led_to_rx, led_map.normals) / distance
    return ChannelGeometry(p_rx, spots, distance, p_rx[..., 2] / distance, cos_emission,
                           prediction.areas)


def led_gains(led_map: LedMap, receiver: ReceiverSpec) -> NDArray[np.float64]:
    """The gains ``kappa_j = Rp Pt_j`` (A) of a map with known powers, shape (N,)."""
    if np.any(~np.isfinite(led_map.powers_w)):
        raise ValueError("the LED map lacks power_w for some LEDs: their gains are unknown")
    return receiver.responsivity * led_map.powers_w


def expected_rss_jacobians(world_R_rx: NDArray[np.float64], world_t_rx: NDArray[np.float64],
                           led_map: LedMap, k: NDArray[np.float64], receiver: ReceiverSpec
                           ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Noiseless RSS ``g = Rp Pt lambda(T) A(s(T, k))`` and its Jacobians (for the CRB, eq. 36):
    :func:`channel_gain_jacobians` times the known gains.

    Returns
    -------
    g : ndarray, shape (..., N, 4)
        A.
    d_g_d_pose : ndarray, shape (..., N, 4, 6)
        ``d g / d [omega, v]``.
    d_g_d_intrinsics : ndarray, shape (..., N, 4, 3)
        ``d g / d [um, vm, h]``.
    """
    channel = channel_gain_jacobians(world_R_rx, world_t_rx, led_map, k, receiver)
    gains = led_gains(led_map, receiver)
    return (gains[:, None] * channel.h, gains[:, None, None] * channel.d_h_d_pose,
            gains[:, None, None] * channel.d_h_d_intrinsics)
