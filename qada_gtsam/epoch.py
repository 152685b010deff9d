"""One epoch of observations in the form the estimators use: usable LEDs, t and relative SNR, and
the raw quad-tuples with the LEDs' emission geometry for the RSS factors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.config import LedMap
from qada_gtsam.model.spot_model import Luminaires


@dataclass(frozen=True)
class NoiseLevel:
    """An absolute per-quadrant noise level for the fit test.

    Attributes
    ----------
    std : float
        ``sigma_eta`` in the RSS unit.
    source : str
        ``receiver file`` or ``dark quadrants``.
    readings : int or None
        Readings behind an estimate (``None``: stated, exact).
    """

    std: float
    source: str
    readings: int | None = None


@dataclass(frozen=True)
class RawRss:
    """The raw quadrant RSS of an epoch's usable LEDs and what the RSS model needs of them.

    Attributes
    ----------
    rss : ndarray, shape (N, 4)
        Quadrant RSS ``y`` (eq. 15), in the log's unit (A).
    normals : ndarray, shape (N, 3)
        The LEDs' unit emission directions in the world frame.
    lambertian_orders : ndarray, shape (N,)
        Their Lambertian orders (the map's, i.e. the assumed ones).
    noise_std : float or None
        Per-quadrant noise std ``sigma_eta`` in the RSS unit, ``None`` when unknown.
    dark_rule_stds : float
        The selection these rows passed: every quadrant read above this many ``noise_std``
        (the bag importer's dark rule, :data:`~qada_gtsam.model.usability.DARK_QUADRANT_NOISE_STDS`;
        0 for a reading at or below zero, the simulator's rule). The estimators keep clear of
        it (:mod:`~qada_gtsam.assessment.dark_rule`).
    """

    rss: NDArray[np.float64]
    normals: NDArray[np.float64]
    lambertian_orders: NDArray[np.float64]
    noise_std: float | None
    dark_rule_stds: float = 0.0

    def subset(self, rows: NDArray[np.int64] | NDArray[np.bool_]) -> RawRss:
        """The LEDs at ``rows``."""
        return RawRss(self.rss[rows], self.normals[rows], self.lambertian_orders[rows],
                      self.noise_std, self.dark_rule_stds)


@dataclass(frozen=True)
class EpochObservation:
    """Usable observations of one epoch.

    Attributes
    ----------
    led_ids : ndarray of int, shape (N,)
        LED identifiers.
    led_positions : ndarray, shape (N, 3)
        Their world positions, m.
    t : ndarray, shape (N, 2)
        Normalized differences (eq. 16).
    snr : ndarray, shape (N,)
        Received SNR ``xi`` (eq. 20) from the measured RSS sums. Absolute when the noise level is
        known (``noise_known``), else relative: computed with ``sigma_eta = 1`` in the RSS unit, so
        only ratios between LEDs mean anything and covariances use the a-posteriori variance factor.
    noise_known : bool
        Whether ``snr`` is absolute.
    raw : RawRss or None
        The raw RSS of the same LEDs (epochs built from RSS have it; the RSS factors need it).
    luminaires : Luminaires or None
        Emitting discs of the same LEDs when the map gives radii (``None``: point sources).
    """

    led_ids: NDArray[np.int64]
    led_positions: NDArray[np.float64]
    t: NDArray[np.float64]
    snr: NDArray[np.float64]
    noise_known: bool
    raw: RawRss | None = None
    luminaires: Luminaires | None = None

    def __len__(self) -> int:
        return int(self.led_ids.size)

    def led_map(self) -> LedMap:
        """The epoch's LEDs as a map (powers unknown); needs :attr:`raw` and at least one LED."""
        if self.raw is None:
            raise ValueError("this epoch carries no raw RSS (it was not built from RSS): the RSS "
                             "measurement needs the quad-tuples; use --measurement normdiff")
        return LedMap(self.led_ids, self.led_positions, self.raw.normals,
                      self.raw.lambertian_orders, np.full(len(self), np.nan),
                      radii=None if self.luminaires is None else self.luminaires.radii)

    def with_noise_std(self, noise_std: float) -> EpochObservation:
        """This epoch with an absolute noise level (e.g. estimated from the residuals of a log
        of unknown level): a relative SNR (computed with ``sigma_eta = 1``) becomes absolute."""
        if self.noise_known:
            return self
        raw = None if self.raw is None else RawRss(self.raw.rss, self.raw.normals,
                                                   self.raw.lambertian_orders, noise_std,
                                                   self.raw.dark_rule_stds)
        return EpochObservation(self.led_ids, self.led_positions, self.t,
                                self.snr / noise_std**2, True, raw, self.luminaires)

    def subset(self, rows: NDArray[np.int64] | NDArray[np.bool_]) -> EpochObservation:
        """The observations at ``rows``."""
        return EpochObservation(self.led_ids[rows], self.led_positions[rows], self.t[rows],
                                self.snr[rows], self.noise_known,
                                None if self.raw is None else self.raw.subset(rows),
                                None if self.luminaires is None else self.luminaires.subset(rows))
