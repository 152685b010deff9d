"""Command-line options of the receiver as built: the simulated truth (``qada simulate`` and the
studies) and the model a calibration estimates (``qada calibrate``)."""

from __future__ import annotations

from typing import Annotated

import typer

from qada_gtsam.tools.choices import Model

QuadrantGainsOption = Annotated[tuple[float, float, float, float] | None, typer.Option(
    help="Simulate a receiver with these relative quadrant gains G1 G2 G3 G4 (real channels "
         "differ by about 1%, up to 2%); the written receiver file keeps equal gains.")]
QuadrantGapOption = Annotated[float, typer.Option(
    help="Simulate a dead cross of this full width between the quadrants, m (datasheets: "
         "10e-6 to 100e-6); the written receiver file keeps none.")]
LedRadiusOption = Annotated[float, typer.Option(
    help="Simulate luminaires as emitting discs of this radius, m (ceiling panels: a few cm); "
         "the written LED map states it (key radius).")]
ModelOption = Annotated[Model, typer.Option(
    "--model", help="paper (estimate um, vm, h) or as-built (also the gains of quadrants 2-4 "
    "relative to quadrant 1 and the dead cross). The aperture radius stays at its design value: "
    "from normalized differences it cannot be told apart from h and the dead cross.")]
ParameterPriorOption = Annotated[list[str] | None, typer.Option(
    "--prior", help="NAME=STD or NAME=MEAN+-STD: a Gaussian prior on a parameter (um, vm, h, "
    "gain_2, gain_3, gain_4, gap; SI units), e.g. --prior gap=20e-6; repeatable.")]


def as_built_truth(quadrant_gains: tuple[float, float, float, float] | None,
                   quadrant_gap: float, led_radius: float):
    """The options as :class:`~qada_gtsam.simulation.AsBuiltTruth` (a ``ValueError`` names a
    bad one)."""
    from qada_gtsam.simulation import AsBuiltTruth

    return AsBuiltTruth(quadrant_gains or (1.0, 1.0, 1.0, 1.0), quadrant_gap, led_radius)


def parameter_prior(entries: list[str] | None):
    """``--prior`` entries as a :class:`~qada_gtsam.calibration.parameter_prior.ParameterPrior`
    (``None`` without any)."""
    from qada_gtsam.calibration.parameter_prior import ParameterPrior

    if not entries:
        return None
    means, stds = {}, {}
    for entry in entries:
        name, _, value = entry.partition("=")
        mean, separator, std = value.partition("+-")
        try:
            if separator:
                means[name.strip()] = float(mean)
                stds[name.strip()] = float(std)
            else:
                stds[name.strip()] = float(mean)
        except ValueError:
            raise ValueError(f"--prior {entry!r}: expected NAME=STD or NAME=MEAN+-STD with "
                             "numbers in SI units") from None
    return ParameterPrior(stds, means)


def build_fields(quadrant_gains: tuple[float, float, float, float] | None, quadrant_gap: float,
                 led_radius: float, model: str = "paper") -> dict:
    """The receiver fields of a study
    (:class:`~qada_gtsam.experiments.receiver_build.ReceiverBuildSettings`)."""
    return {"quadrant_gains": quadrant_gains, "quadrant_gap": quadrant_gap,
            "led_radius": led_radius, "model": str(model)}


def check_model(model: str) -> None:
    """``--model``, refused with its choices when unknown."""
    from qada_gtsam.graphs.rss_graph import parse_choice
    from qada_gtsam.intrinsics import ReceiverModel

    parse_choice(ReceiverModel, model, "--model")
