"""Which measurement a Monte Carlo study's estimator uses and how its model may differ from the
simulated truth (the trade-off of issue 10: the RSS sum against the normalized differences)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qada_gtsam.config import LedMap
from qada_gtsam.graphs.rss_graph import Measurement, RssSettings, parse_choice


@dataclass(frozen=True)
class MeasurementSettings:
    """Measurement fields of a study.

    Attributes
    ----------
    measurement : {"normdiff", "rss"}
        The paper's normalized differences, or the raw quad-tuples with LED gain variables.
    true_lambertian_order : float, optional
        Simulate every LED with this order while the estimators assume the map's (default: the
        map's, no misspecification).
    lambertian_order : {"fixed", "shared", "per-led"}
        How the RSS estimator treats the order (fixed at the map's, or estimated).
    rss_power_sigma : float, optional
        Power fluctuation ``sigma_kappa`` the RSS estimator assumes (default: the study's true
        ``power_sigma``; 0 to ignore a fluctuation that is there).
    gain_prior : float, optional
        Relative std of a prior on each LED gain around the map's ``Rp Pt`` (default: gains free,
        no power knowledge); the RSS bound includes it.
    """

    measurement: str = "normdiff"
    true_lambertian_order: float | None = None
    lambertian_order: str = "fixed"
    rss_power_sigma: float | None = None
    gain_prior: float | None = None


def check_measurement_settings(study: MeasurementSettings) -> None:
    """Validate a study's :class:`MeasurementSettings` and its ``method``, ``power_sigma``."""
    parse_choice(Measurement, study.measurement, "--measurement")
    rss_settings(study)  # the order mode, the modelled fluctuation and the gain prior
    if study.measurement == Measurement.RSS and study.method != "lsm-weighted":
        raise ValueError("--measurement rss has one estimator (ML on the quad-tuples): use it "
                         f"with the default --method lsm-weighted, not {study.method!r}")
    if study.power_sigma < 0:
        raise ValueError(f"the power fluctuation must be >= 0, got {study.power_sigma}")
    if study.true_lambertian_order is not None and not study.true_lambertian_order > 0:
        raise ValueError(f"the true Lambertian order must be > 0, got {study.true_lambertian_order}")


def rss_settings(study: MeasurementSettings) -> RssSettings:
    """The RSS estimator's options: it assumes ``rss_power_sigma`` (default: the true one); the
    study's robust loss, if it has one, applies to the RSS factors too."""
    assumed = study.power_sigma if study.rss_power_sigma is None else study.rss_power_sigma
    return RssSettings(power_sigma=assumed, lambertian_order=study.lambertian_order,
                       gain_prior=study.gain_prior, robust=getattr(study, "robust", "none"))


def gain_generator(seed: int, trial: int) -> np.random.Generator:
    """The stream of a trial's true LED powers under a gain prior (apart from the noise's)."""
    return np.random.default_rng([seed, trial, 3])


def true_led_map(leds: LedMap, study: MeasurementSettings, seed: int, trial: int) -> LedMap:
    """The simulated LEDs of one trial: the map's, with the study's true Lambertian order when
    set, and under a gain prior with powers drawn around the map's, ``Pt exp(s N(0, 1))``: the
    prior's mean is then as wrong as its std says (a prior centred on the truth would let the
    estimator beat the bound that counts the prior's information)."""
    orders = (leds.lambertian_orders if study.true_lambertian_order is None
              else np.full(len(leds), study.true_lambertian_order))
    powers = leds.powers_w
    if study.gain_prior is not None:
        powers = powers * np.exp(study.gain_prior
                                 * gain_generator(seed, trial).standard_normal(len(leds)))
    return LedMap(leds.ids, leds.positions, leds.normals, orders, powers, leds.frame)
