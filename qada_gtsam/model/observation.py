"""Normalized RSS differences and their noise (paper eq. 16-22), SNR definitions."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qada_gtsam.model.validation import as_finite_array, check_positive

#: ``My`` of eq. 17: rows give ``m1 = (y1+y4)-(y2+y3)``, ``m2 = (y1+y2)-(y3+y4)``, ``m3 = sum(y)``.
DIFFERENCE_MATRIX = np.array([[1.0, -1.0, -1.0, 1.0],
                              [1.0, 1.0, -1.0, -1.0],
                              [1.0, 1.0, 1.0, 1.0]])


def normalized_differences(rss: ArrayLike) -> NDArray[np.float64]:
    """Normalized RSS differences ``t = [tx, ty]`` (paper eq. 16).

    ``tx = ((y1+y4) - (y2+y3)) / sum(y)``, ``ty = ((y1+y2) - (y3+y4)) / sum(y)``.

    Parameters
    ----------
    rss : array_like, shape (..., 4)
        Quadrant RSS ``[y1, y2, y3, y4]`` in any linear unit.

    Returns
    -------
    ndarray, shape (..., 2)
        Dimensionless; scale-free in the RSS unit.

    Raises
    ------
    ValueError
        On non-finite values, a wrong shape or a non-positive RSS sum.
    """
    y = as_finite_array(rss, "rss", last_dim=4)
    m = y @ DIFFERENCE_MATRIX.T
    if np.any(m[..., 2] <= 0.0):
        count = int(np.count_nonzero(m[..., 2] <= 0.0))
        raise ValueError(f"{count} RSS quad-tuple(s) have a non-positive sum: no light; "
                         "mark them unusable before forming normalized differences")
    return m[..., :2] / m[..., 2:3]


def rss_sum_noise_variance(noise_std: float, noise_correlation: float) -> float:
    """``sigma_w3^2 = 4 (1 + 3 rho) sigma_eta^2``: variance of the RSS sum (eq. 18), unit^2."""
    return 4.0 * (1.0 + 3.0 * noise_correlation) * noise_std**2


def received_snr(rss_sum: ArrayLike, noise_std: float,
                 noise_correlation: float) -> NDArray[np.float64]:
    """Received SNR ``xi = m3^2 / sigma_w3^2`` (linear), for RSS sums ``m3`` of shape (...)."""
    sigma2 = rss_sum_noise_variance(check_positive(noise_std, "noise_std"), noise_correlation)
    return np.asarray(rss_sum, dtype=np.float64) ** 2 / sigma2


def normdiff_covariance(mu: ArrayLike, snr: ArrayLike,
                        noise_correlation: float) -> NDArray[np.float64]:
    """Approximate covariance of ``t`` at high SNR (paper eq. 20).

    ``Sigma = (1/xi) ((1 - rho)/(1 + 3 rho) I2 + mu mu^T)``.

    Parameters
    ----------
    mu : array_like, shape (..., 2)
        Noiseless (or observed) normalized differences.
    snr : array_like, shape (...)
        Received SNR ``xi`` (linear) of each observation.
    noise_correlation : float
        ``rho``.

    Returns
    -------
    ndarray, shape (..., 2, 2)
    """
    m = np.asarray(mu, dtype=np.float64)
    xi = np.asarray(snr, dtype=np.float64)
    ratio = (1.0 - noise_correlation) / (1.0 + 3.0 * noise_correlation)
    outer = m[..., :, None] * m[..., None, :]
    return (ratio * np.eye(2) + outer) / xi[..., None, None]


def normdiff_whitener(mu: NDArray[np.float64], snr: NDArray[np.float64],
                      noise_correlation: float) -> NDArray[np.float64]:
    """Matrices ``W`` with ``W^T W = Sigma^-1`` (eq. 20), shape (..., 2, 2).

    Closed form: ``Sigma = (a I + mu mu^T) / xi`` with ``a = (1-rho)/(1+3rho)``; its inverse square
    root is ``sqrt(xi / a) (I - beta mu mu^T / |mu|^2)`` with ``1 - beta = sqrt(a / (a + |mu|^2))``.
    """
    a = (1.0 - noise_correlation) / (1.0 + 3.0 * noise_correlation)
    norm2 = np.sum(mu * mu, axis=-1)
    shrink = 1.0 - np.sqrt(a / (a + norm2))
    with np.errstate(invalid="ignore", divide="ignore"):
        beta = np.where(norm2 > 0, shrink / norm2, 0.0)
    outer = mu[..., :, None] * mu[..., None, :]
    scale = np.sqrt(np.asarray(snr, dtype=np.float64) / a)
    return scale[..., None, None] * (np.eye(2) - beta[..., None, None] * outer)


def effective_snr(power_w: float, aperture_radius: float, responsivity: float,
                  lambertian_order: float, noise_psd: float, bandwidth: float) -> float:
    """The paper's effective SNR ``((gamma+1) Aa Rp Pt / (2 pi sigma_w3))^2`` (linear).

    ``Aa = pi l^2`` and ``sigma_w3^2 = N0 B``: the SNR of the RSS sum at 1 m straight below the LED.

    Parameters
    ----------
    power_w : float
        ``Pt``, W.
    aperture_radius : float
        ``l``, m.
    responsivity : float
        ``Rp``, A/W.
    lambertian_order : float
        ``gamma``.
    noise_psd : float
        ``N0``, A^2/Hz.
    bandwidth : float
        ``B``, Hz.
    """
    sigma_w3 = np.sqrt(check_positive(noise_psd, "noise_psd") * check_positive(bandwidth, "B"))
    area = np.pi * check_positive(aperture_radius, "aperture_radius") ** 2
    return float(((lambertian_order + 1.0) * area * responsivity * power_w
                  / (2.0 * np.pi * sigma_w3)) ** 2)


def noise_std_for_effective_snr(snr_db: float, power_w: float, aperture_radius: float,
                                responsivity: float, lambertian_order: float,
                                noise_correlation: float) -> float:
    """Per-quadrant noise std ``sigma_eta`` (A) that gives an effective SNR of ``snr_db`` dB.

    Inverts :func:`effective_snr` for ``sigma_w3`` and uses ``sigma_w3^2 = 4 (1+3 rho) sigma_eta^2``.
    """
    signal = ((lambertian_order + 1.0) * np.pi * aperture_radius**2 * responsivity * power_w
              / (2.0 * np.pi))
    sigma_w3 = signal / np.sqrt(10.0 ** (snr_db / 10.0))
    return float(sigma_w3 / (2.0 * np.sqrt(1.0 + 3.0 * noise_correlation)))


def snr_db(linear: ArrayLike) -> NDArray[np.float64]:
    """``10 log10`` of a linear SNR."""
    return 10.0 * np.log10(np.asarray(linear, dtype=np.float64))
