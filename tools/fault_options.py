"""Command-line options of the injected faults (:mod:`qada_gtsam.faults`) and of robust estimation,
shared by ``qada simulate`` and ``qada montecarlo pose|trajectory``."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

import typer

from qada_gtsam.tools.choices import Robust

if TYPE_CHECKING:
    from qada_gtsam.faults import FaultSettings

OutageOption = Annotated[float, typer.Option(
    "--outage", help="Fraction of the LEDs that go dark mid-run (from --outage-start), in [0, 1].")]
OutageStartOption = Annotated[float, typer.Option(
    help="When the outage starts, as a fraction of the run, in [0, 1).")]
PowerSigmaOption = Annotated[float, typer.Option(
    help="LED power fluctuation sigma_kappa (relative std per LED and epoch; Fig. 8 goes to "
         "0.0667).")]
OutlierFractionOption = Annotated[float, typer.Option(
    help="Fraction of the lit (epoch, LED) observations replaced by a reflection (a wrong spot, "
         "same RSS sum), in [0, 1).")]
ApertureBlockOption = Annotated[float, typer.Option(
    help="Fraction of the aperture area covered by a straight edge on a random side, in [0, 0.5].")]
StampJitterOption = Annotated[float, typer.Option(
    help="Std of the white noise on the logged timestamps, ms.")]
GapsOption = Annotated[int, typer.Option(min=0, help="Gaps (no messages at all) in the log.")]
GapLengthOption = Annotated[float, typer.Option(help="Length of each gap, s.")]
RobustOption = Annotated[Robust, typer.Option(
    help="Per-LED robust loss. With one, the per-epoch estimator runs the "
         "outlier test and flags epochs it cannot clear (see ROBUSTNESS.md); the EKF gates LEDs "
         "by their innovation.")]


def fault_settings(outage: float = 0.0, outage_start: float = 0.5, outlier_fraction: float = 0.0,
                   aperture_block: float = 0.0, stamp_jitter_ms: float = 0.0, gaps: int = 0,
                   gap_s: float = 1.0) -> FaultSettings:
    """The options as :class:`FaultSettings` (a ``ValueError`` names a bad one)."""
    from qada_gtsam.faults import FaultSettings

    return FaultSettings(outage_fraction=outage, outage_start=outage_start,
                         outlier_fraction=outlier_fraction, aperture_block=aperture_block,
                         stamp_jitter_ms=stamp_jitter_ms, gaps=gaps, gap_s=gap_s)


def check_robust(value: str) -> str:
    """``value`` if it names a robust loss, else a ``ValueError`` that lists them."""
    from qada_gtsam.factors.normdiff import Robust

    if value not in tuple(Robust):
        raise ValueError(f"--robust must be one of {', '.join(r.value for r in Robust)}, "
                         f"got {value!r}")
    return value
