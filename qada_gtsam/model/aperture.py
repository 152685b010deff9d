"""Light spot on the quadrant photodiode: overlap areas (paper eq. 10), mu (eq. 21) and its inverse.

The spot is a disc of radius ``l`` centred at ``s = (s_x, s_y)``. Quadrants are numbered
1 = (+x, +y), 2 = (-x, +y), 3 = (-x, -y), 4 = (+x, -y) (paper Fig. 2).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qada_gtsam.model.validation import as_finite_array, check_positive

_MAX_INVERSION_STEPS = 60


def segment_area(offset: NDArray[np.float64], radius: float) -> NDArray[np.float64]:
    """Area of the part ``u > offset`` of a disc of ``radius`` centred at 0 (m^2)."""
    c = np.minimum(np.maximum(offset / radius, -1.0), 1.0)  # np.clip is slow on small arrays
    return radius**2 * (np.arccos(c) - c * np.sqrt(1.0 - c * c))


def _corner_area(a: NDArray[np.float64], b: NDArray[np.float64],
                 radius: float) -> NDArray[np.float64]:
    """Area of the part ``u > a, w > b`` of a disc of ``radius`` centred at 0 (exact, m^2).

    With the corner ``(a, b)`` inside the disc this is the paper's eq. 10 (sector, rectangle and two
    triangles); outside it the region holds nothing, one circular segment, or the disc without two.
    """
    r2 = radius**2
    inside = a * a + b * b < r2
    x_b = np.sqrt(np.maximum(r2 - b * b, 0.0))  # arc meets w = b at u = x_b
    y_a = np.sqrt(np.maximum(r2 - a * a, 0.0))  # arc meets u = a at w = y_a
    theta_top = np.arctan2(y_a, a)
    theta_right = np.arctan2(b, x_b)
    corner_in = 0.5 * r2 * (theta_top - theta_right) + a * b - 0.5 * (b * x_b + a * y_a)
    corner_out = np.where(
        (a > 0) & (b > 0), 0.0,
        np.where(a > 0, segment_area(a, radius),
                 np.where(b > 0, segment_area(b, radius),
                          np.pi * r2 - segment_area(-a, radius) - segment_area(-b, radius))))
    return np.where(inside, corner_in, corner_out)


def overlap_areas(spots: ArrayLike, aperture_radius: float, gap: float = 0.0) -> NDArray[np.float64]:
    """Overlap of the light spot with the four quadrants (paper eq. 10, exact everywhere).

    With a dead cross of full width ``gap`` quadrant 1 is ``x > gap/2, y > gap/2`` (and so on by
    symmetry): its area is the ideal quadrant-1 area of the disc shifted by ``(-gap/2, -gap/2)``
    (DESIGN section 4).

    Parameters
    ----------
    spots : array_like, shape (..., 2)
        Spot centres in QPD coordinates, m.
    aperture_radius : float
        Spot (aperture) radius ``l``, m.
    gap : float
        Width of the dead cross, m (0: the paper's quadrants).

    Returns
    -------
    ndarray, shape (..., 4)
        Areas ``[A1, A2, A3, A4]``, m^2; without a gap they sum to ``pi l^2`` (the QPD's outer rim is
        not modelled: the usability rules require the spot to lie on the QPD).
    """
    s = as_finite_array(spots, "spots", last_dim=2)
    radius = check_positive(aperture_radius, "aperture_radius")
    return quadrant_areas(s, radius, float(gap))[0]


#: ``A_i = K(sign_x s_x + gap/2, sign_y s_y + gap/2)`` with the corner area ``K`` of quadrant 1.
_SIGNS_X = np.array([-1.0, 1.0, 1.0, -1.0])
_SIGNS_Y = np.array([-1.0, -1.0, 1.0, 1.0])


def quadrant_areas(spots: NDArray[np.float64], aperture_radius: float, gap: float = 0.0, *,
                   jacobians: bool = False
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None,
                              NDArray[np.float64] | None]:
    """Kernel of :func:`overlap_areas` (no checks) with, when asked, its exact Jacobians.

    Returns
    -------
    areas : ndarray, shape (..., 4)
        m^2.
    d_areas_d_spot : ndarray, shape (..., 4, 2), or None
        m.
    d_areas_d_gap : ndarray, shape (..., 4), or None
        m (``(dK/da + dK/db) / 2``).
    """
    half = 0.5 * gap
    a = spots[..., 0:1] * _SIGNS_X + half  # all four quadrants in one call
    b = spots[..., 1:2] * _SIGNS_Y + half
    areas = _corner_area(a, b, aperture_radius)
    if not jacobians:
        return areas, None, None
    d_a, d_b = _corner_area_gradient(a, b, aperture_radius)
    d_spot = np.stack([_SIGNS_X * d_a, _SIGNS_Y * d_b], axis=-1)
    return areas, d_spot, 0.5 * (d_a + d_b)


def _corner_area_gradient(a: NDArray[np.float64], b: NDArray[np.float64], radius: float
                          ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(dK/da, dK/db)`` of :func:`_corner_area`: minus the length of the region's cut at
    ``u = a`` (resp. ``w = b``) inside the disc; exact in every case of the corner."""
    y_a = np.sqrt(np.maximum(radius**2 - a * a, 0.0))
    x_b = np.sqrt(np.maximum(radius**2 - b * b, 0.0))
    d_a = -np.maximum(y_a - np.maximum(b, -y_a), 0.0)
    d_b = -np.maximum(x_b - np.maximum(a, -x_b), 0.0)
    return d_a, d_b


def overlap_area_jacobian(spots: NDArray[np.float64], aperture_radius: float) -> NDArray[np.float64]:
    """``d A_i / d s`` of :func:`overlap_areas` without a gap (kernel, no checks), (..., 4, 2), m."""
    return quadrant_areas(spots, aperture_radius, jacobians=True)[1]


def mu_of_spot(spots: NDArray[np.float64], aperture_radius: float, *, derivative: bool = False
               ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Kernel of :func:`spot_to_mu` without input checks; optionally ``d mu_j / d s_j``.

    Returns ``(mu, d_mu_d_spot)``, both of shape (..., 2); the derivative is the diagonal of the
    2x2 Jacobian (``mu_x`` depends on ``s_x`` only) and is ``None`` unless asked for.
    """
    c = np.clip(spots / aperture_radius, -1.0, 1.0)
    root = np.sqrt((1.0 - c) * (1.0 + c))  # no cancellation near |c| = 1
    mu = (2.0 / np.pi) * (np.arcsin(c) + c * root)
    if not derivative:
        return mu, None
    return mu, 4.0 * root / (np.pi * aperture_radius)


def spot_to_mu(spots: ArrayLike, aperture_radius: float) -> NDArray[np.float64]:
    """Noiseless normalized differences of a spot (paper eq. 19-21).

    ``mu_j = 1 - 2 (alpha_j - cos(alpha_j) sin(alpha_j)) / pi`` with ``cos(alpha_j) = s_j / l``;
    outside ``|s_j| < l`` the value saturates at +-1 (the whole spot on one side).

    Parameters
    ----------
    spots : array_like, shape (..., 2)
        Spot centres, m.
    aperture_radius : float
        ``l``, m.

    Returns
    -------
    ndarray, shape (..., 2)
        ``[mu_x, mu_y]``, dimensionless in [-1, 1].
    """
    s = as_finite_array(spots, "spots", last_dim=2)
    return mu_of_spot(s, check_positive(aperture_radius, "aperture_radius"))[0]


def _eps_minus_sin(eps: NDArray[np.float64]) -> NDArray[np.float64]:
    """``eps - sin(eps)`` without cancellation (Taylor series below 0.5, rel. error ~1e-15)."""
    e2 = eps * eps
    series = eps * e2 * (1 / 6 - e2 * (1 / 120 - e2 * (1 / 5040 - e2 * (
        1 / 362880 - e2 * (1 / 39916800 - e2 / 6227020800)))))
    return np.where(eps < 0.5, series, eps - np.sin(eps))


def _safeguarded_newton(residual, slope, x0, lower, upper):
    """Vectorized Newton iteration for an increasing function, bisecting when a step leaves the
    bracket ``[lower, upper]``; stops when no element moves by more than a few ulps."""
    x = x0
    for _ in range(_MAX_INVERSION_STEPS):
        r = residual(x)
        lower = np.where(r <= 0, x, lower)
        upper = np.where(r >= 0, x, upper)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = x - r / slope(x)
        outside = ~np.isfinite(newton) | (newton < lower) | (newton > upper)
        step = np.where(r == 0, x, np.where(outside, 0.5 * (lower + upper), newton))
        done = np.abs(step - x) <= 4.0 * np.finfo(float).eps * np.maximum(np.abs(x), 1e-300)
        x = step
        if np.all(done):
            break
    return x


def mu_to_spot(mu: ArrayLike, aperture_radius: float, *, clip: bool = False) -> NDArray[np.float64]:
    """Inverse of :func:`spot_to_mu` (paper eq. 29), exact to machine precision.

    Method: with ``s_j = l sin(phi / 2)`` eq. 21 reads ``phi + sin(phi) = pi |mu_j|`` for
    ``phi`` in [0, pi] (strictly increasing). For ``|mu_j| <= 1/2`` it is solved in ``phi``; nearer
    the edge in ``eps = pi - phi``, i.e. ``eps - sin(eps) = pi (1 - |mu_j|)``, which avoids the
    cancellation of the first form (``s_j = l cos(eps / 2)``). Each is a safeguarded Newton iteration
    (bisection when a step leaves the bracket) run to a few ulps; no look-up table. The backward
    error ``|spot_to_mu(s) - mu|`` is at machine precision; the forward error is that divided by
    ``d mu / d s``, which vanishes at ``|s_j| = l``.

    Parameters
    ----------
    mu : array_like, shape (..., 2)
        Normalized differences in [-1, 1].
    aperture_radius : float
        ``l``, m.
    clip : bool
        Clip values outside [-1, 1] (noisy observations) instead of raising.

    Returns
    -------
    ndarray, shape (..., 2)
        Spot centres, m, in [-l, l].
    """
    values = as_finite_array(mu, "mu", last_dim=2)
    radius = check_positive(aperture_radius, "aperture_radius")
    if clip:
        values = np.clip(values, -1.0, 1.0)
    elif np.any(np.abs(values) > 1.0):
        raise ValueError("mu outside [-1, 1] has no spot; pass clip=True for noisy observations")
    magnitude = np.abs(values)
    centre = magnitude <= 0.5
    target = np.pi * np.where(centre, magnitude, 0.0)
    phi = _safeguarded_newton(lambda x: x + np.sin(x) - target, lambda x: 1.0 + np.cos(x),
                              0.5 * target, np.zeros_like(target), np.full_like(target, np.pi))
    gap = np.pi * np.where(centre, 0.5, 1.0 - magnitude)
    eps = _safeguarded_newton(lambda x: _eps_minus_sin(x) - gap,
                              lambda x: 2.0 * np.sin(0.5 * x) ** 2,
                              np.minimum(np.cbrt(6.0 * gap), np.pi), np.zeros_like(gap),
                              np.full_like(gap, np.pi))
    unit = np.where(centre, np.sin(0.5 * phi), np.cos(0.5 * eps))
    return np.sign(values) * radius * unit
