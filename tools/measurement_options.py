"""Command-line options of the measurement an estimator uses (normalized differences or raw RSS,
:mod:`qada_gtsam.experiments.measurement`), shared by the study, calibration and tracking
commands."""

from __future__ import annotations

from typing import Annotated

import typer

from qada_gtsam.tools.choices import LambertianOrder, Measurement

MeasurementOption = Annotated[Measurement, typer.Option(
    help="normdiff (the paper's normalized differences) or rss (the raw quad-tuples with one "
         "gain variable per LED: keeps the RSS sum, needs the Lambertian shape).")]
LambertianOrderOption = Annotated[LambertianOrder, typer.Option(
    help="With --measurement rss: fixed (the map's orders), shared (one estimated order) or "
         "per-led (one estimated order per LED).")]
TrueOrderOption = Annotated[float | None, typer.Option(
    help="Simulate every LED with this Lambertian order while the estimators assume the map's "
         "(a misspecified LED shape).")]
RssPowerSigmaOption = Annotated[float | None, typer.Option(
    help="Power fluctuation sigma_kappa the rss estimator models (default: the simulated "
         "--power-sigma; 0 ignores it).")]

GainPriorOption = Annotated[float | None, typer.Option(
    help="With --measurement rss: relative std of a prior on each LED gain around the map's "
         "Rp Pt (needs power_w); default: gains free.")]

ModelPowerSigmaOption = Annotated[float, typer.Option(
    help="With --measurement rss: the LED power fluctuation sigma_kappa to model (relative std "
         "per LED and epoch; needs noise_std in the receiver file).")]


def rss_options(lambertian_order: str, power_sigma: float, gain_prior: float | None):
    """The RSS options of ``qada calibrate`` and ``qada track`` (a ``ValueError`` names a bad
    one)."""
    from qada_gtsam.graphs.rss_graph import RssSettings

    return RssSettings(power_sigma=power_sigma, lambertian_order=str(lambertian_order),
                       gain_prior=gain_prior)


def measurement_fields(measurement: str, lambertian_order: str,
                       true_lambertian_order: float | None = None,
                       rss_power_sigma: float | None = None,
                       gain_prior: float | None = None) -> dict:
    """The options as :class:`~qada_gtsam.experiments.measurement.MeasurementSettings` fields."""
    return {"measurement": str(measurement), "lambertian_order": str(lambertian_order),
            "true_lambertian_order": true_lambertian_order, "rss_power_sigma": rss_power_sigma,
            "gain_prior": gain_prior}
