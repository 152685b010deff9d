"""Per-LED outlier test and the consistency check of an epoch (fault detection and exclusion).

The test statistic of LED ``j`` at the estimate is its squared Mahalanobis distance
``d_j^2 = |Sigma_j^-1/2 (mu_j - t_j)|^2`` with ``Sigma_j`` of eq. 20 (evaluated from the
observation). For a correct model it is about chi-square with 2 degrees of freedom (a little less:
the pose absorbs 6 of the ``2N`` residual dimensions), and their sum over the epoch chi-square with
``2N - 6``. A subset of the epoch's LEDs *passes* when its largest ``d_j^2`` is below the
chi-square(2) quantile ``1 - alpha`` and the sum below the chi-square(``2N - 6``) quantile
``1 - consistency_alpha``.

The robust pose estimator (:func:`~qada_gtsam.per_epoch.estimate.estimate_poses` with ``robust``) is a
fault detection and exclusion in the manner of RAIM:

1. it starts from a robust closed-form pose (RANSAC PnP, truncated ranking);
2. it solves all LEDs with the per-LED m-estimator (Huber or Cauchy); if they pass, done;
3. else it solves the subsets that leave out one LED, then two (``max_excluded``), each from its
   own closed-form pose: all of them while there are at most 64 at a level, beyond that greedily
   (one more LED out of the best subset so far). At the first level where subsets pass, the one
   with the smallest sum of ``d^2`` wins, unless another passing subset's pose lies outside its
   99.9% covariance ellipsoid: then the epoch is flagged *ambiguous* (with 4 or 5 LEDs an outlier
   can fit a wrong pose). A subset must keep 4 LEDs: 3 fit any pose exactly and can show nothing;
4. when no subset passes, the estimate is flagged *inconsistent*; an epoch of 3 LEDs is flagged
   *unverifiable*. A flagged estimate is not a good pose (``ok`` is False), whatever its cost.

A blocked aperture or wrong intrinsics at high SNR fail the test too: the flag means "the model
does not explain this epoch", not only "a reflection".

With an unknown noise level (relative SNR) the distances are scaled by a robust variance factor,
``median(d^2) / (2 ln 2)`` (the median of chi-square(2) is ``2 ln 2``), and only the per-LED test
applies: the scale comes from the same residuals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from qada_gtsam.epoch import EpochObservation
from qada_gtsam.model.observation import normdiff_whitener

#: Consecutive epochs (of 3 or more LEDs) in which no LED agrees with a tracker's estimate after
#: which the tracker is taken to have diverged.
DIVERGENCE_EPOCHS = 5
#: Median of a chi-square with 2 degrees of freedom.
_CHI2_2_MEDIAN = 2.0 * np.log(2.0)


@dataclass(frozen=True)
class OutlierTest:
    """False-alarm probabilities of the per-LED test and of the epoch's consistency check, and
    how many LEDs an epoch may lose to it."""

    alpha: float = 1e-3
    consistency_alpha: float = 1e-4
    max_excluded: int = 2

    def __post_init__(self) -> None:
        if not (0.0 < self.alpha < 1.0 and 0.0 < self.consistency_alpha < 1.0):
            raise ValueError("outlier test probabilities must lie in (0, 1)")
        if self.max_excluded < 0:
            raise ValueError("max_excluded must be >= 0")

    @property
    def led_threshold(self) -> float:
        """Largest ``d_j^2`` a clean LED has with probability ``1 - alpha``."""
        return float(chi2.ppf(1.0 - self.alpha, 2))

    def consistency_threshold(self, leds: int) -> float:
        """Largest sum of ``d_j^2`` over ``leds`` LEDs (``2 leds - 6`` degrees of freedom)."""
        return float(chi2.ppf(1.0 - self.consistency_alpha, max(2 * leds - 6, 1)))

    def passes(self, distances: NDArray[np.float64],
               noise_known: bool | NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Whether each subset passes, from its LEDs' ``d^2`` (B, N), NaN where a row has no LED.

        Every ``d^2`` below :attr:`led_threshold`, and where the noise level is known (a bool, or
        one per subset) their sum below :meth:`consistency_threshold`.
        """
        distances = np.asarray(distances, dtype=float)
        present = np.isfinite(distances)
        filled = np.where(present, distances, 0.0)
        sizes = present.sum(axis=1)
        degrees = np.maximum(2 * sizes - 6, 1)
        unique, inverse = np.unique(degrees, return_inverse=True)
        limits = chi2.ppf(1.0 - self.consistency_alpha, unique)[inverse]
        consistent = ~np.asarray(noise_known, dtype=bool) | (filled.sum(axis=1) <= limits)
        return np.all(filled <= self.led_threshold, axis=1) & consistent


def led_distances(epoch: EpochObservation, mu: NDArray[np.float64],
                  noise_correlation: float) -> NDArray[np.float64]:
    """Squared Mahalanobis distances ``d_j^2`` of the LEDs, shape (N,).

    Scaled by the robust variance factor when ``epoch.noise_known`` is False (module docstring).
    """
    whitened = np.einsum("nij,nj->ni", normdiff_whitener(epoch.t, epoch.snr, noise_correlation),
                         mu - epoch.t)
    return scale_unknown_noise(np.sum(whitened**2, axis=1)[None], epoch.noise_known)[0]


def scale_unknown_noise(distances: NDArray[np.float64],
                        noise_known: bool | NDArray[np.bool_]) -> NDArray[np.float64]:
    """``d_j^2`` (B, N; NaN on padding) divided by the robust variance factor
    ``median(d^2) / (2 ln 2)`` in the rows whose noise level is not known (module docstring)."""
    distances = np.asarray(distances, dtype=float)
    unknown = ~np.broadcast_to(np.asarray(noise_known, dtype=bool), distances.shape[:1])
    if not unknown.any() or distances.shape[1] == 0:
        return distances
    scaled = distances.copy()
    median = np.nanmedian(distances[unknown], axis=1)
    scaled[unknown] /= np.maximum(median / _CHI2_2_MEDIAN, 1e-300)[:, None]
    return scaled


@dataclass
class DivergenceMonitor:
    """Flags a tracker that has lost the receiver: :data:`DIVERGENCE_EPOCHS` consecutive epochs
    of 3 or more LEDs none of which passes the per-LED test at the tracker's estimate."""

    lost: int = 0

    def update(self, agreeing_leds: int, leds: int) -> bool:
        """Count an epoch; True once the tracker is taken to have diverged."""
        self.lost = self.lost + 1 if (leds >= 3 and agreeing_leds == 0) else 0
        return self.lost >= DIVERGENCE_EPOCHS
