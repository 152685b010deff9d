"""What the study commands share: the ``qada bound`` and ``qada montecarlo`` groups, the
options several studies take, the progress bar and the tables of a study's statistics."""

from __future__ import annotations

from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools.choices import (
    PnpSolver,
    StudyMethod,
)
from qada_gtsam.tools.console import Table

bound_app = typer.Typer(no_args_is_help=True, help="Lower bounds (CRB, MCRB) on random draws.")
montecarlo_app = typer.Typer(no_args_is_help=True,
                             help="Estimators beside their bounds on seeded Monte Carlo draws.")

SnrOption = Annotated[float, typer.Option(help="Effective SNR of the paper (dB), set through the noise.")]
LedsOption = Annotated[int, typer.Option(min=2, help="LEDs per side of the bench grid (NL = n^2).")]
PosesOption = Annotated[int, typer.Option(min=2, help="Calibration poses NT.")]
TiltOption = Annotated[float, typer.Option(min=0.0, max=89.9, help="Tilt theta_beta, degrees.")]
TrialsOption = Annotated[int, typer.Option(min=1, help="Monte Carlo trials (random draws).")]
SeedOption = Annotated[int, typer.Option(help="Seed; every trial has its own stream.")]
MethodOption = Annotated[StudyMethod, typer.Option(
    help="lsm (the paper's unweighted least squares), lsm-weighted (Sigma of eq. 20), or a "
         "baseline: bas (Zhang calibration / iterative camera pose), pnp (pose only).")]
PnpSolverOption = Annotated[PnpSolver, typer.Option(help="OpenCV solver of --method pnp.")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print the results as JSON.")]
DrawsOption = Annotated[int, typer.Option(min=100, help="Noise draws per observation for the "
                                          "Monte Carlo moments of the exact MCRB.")]
PowerOption = Annotated[float, typer.Option(help="LED power Pt, W (> 0).")]
JobsOption = Annotated[int, typer.Option(min=1, help="Local processes for the trials; the results "
                                         "do not depend on it.")]
SchedulerOption = Annotated[str | None, typer.Option(
    help="Address of a Dask distributed scheduler (tcp://host:8786) to run the trials on.")]
TiltMaxOption = Annotated[float, typer.Option(min=0.0, max=89.9,
                                              help="Maximum random tilt of the receiver, degrees.")]
SamplesOption = Annotated[int, typer.Option(min=1, help="Samples on the office path.")]
NoiseFreeOption = Annotated[bool, typer.Option("--noise-free", help="Noiseless observations: "
                                               "report the largest error instead of bounds.")]


def run_with_progress(label: str, total: int, job):
    """Run ``job(progress_callback)`` under a progress bar with ETA (on stderr)."""
    with console.progress(label, total) as advance:
        return job(lambda done: advance(done))


STATISTICS = {"rmse": "RMSE (estimator)", "rmcrb": "rMCRB, lsm-weighted (eq. 30-34)",
               "rmcrb_lsm": "rMCRB, lsm (eq. 30-34)", "rsandwich": "sandwich, lsm (high SNR)",
               "rmcrb_high_snr": "rMCRB high SNR (eq. 35)", "rcrb": "rCRB raw RSS (eq. 36)",
               "rcrb_rss": "rCRB raw RSS, gains unknown",
               "rmcrb_rss": "rMCRB raw RSS, misspecified order"}


def print_study(title: str, result: dict, quantities: dict[str, str]) -> None:
    table = Table(title=title)
    table.add_column("")
    for quantity, unit in quantities.items():
        table.add_column(f"{quantity} ({unit})", justify="right")
    for key, label in STATISTICS.items():
        if key in result[next(iter(quantities))]:
            table.add_row(label, *(f"{result[quantity][key]:.4g}" for quantity in quantities))
    console.show(table)
    failures = result["failures"]
    snr = result["mean_received_snr_db"]
    console.out(f"trials: {result['trials']}, failures: {failures['count']} {failures['reasons']}"
                + (f", mean received SNR: {snr:.2f} dB" if snr is not None else ""))
    if result.get("poorly_observable_trials"):
        console.out(f"converged but flagged poorly observable: {result['poorly_observable_trials']} "
                    "trial(s) (averaged in)")
    if result["settings"]["noise_free"]:
        for key, label in (("max_relative_error", "largest relative error of the intrinsics"),
                           ("max_abs_tangent_error", "largest pose tangent error (rad, m)")):
            if result.get(key) is not None:
                console.out(f"noise-free: {label}: {result[key]:.3g}")


def receiver_title(study) -> str:
    """What the title says of the simulated receiver and the model, when not the paper's."""
    build = study.as_built()
    parts = []
    if build.quadrant_gains != (1.0, 1.0, 1.0, 1.0):
        parts.append("gains " + " ".join(f"{g:g}" for g in build.quadrant_gains))
    if build.quadrant_gap:
        parts.append(f"dead cross {build.quadrant_gap * 1e6:g} um")
    if build.led_radius:
        parts.append(f"luminaires {build.led_radius * 1e2:g} cm")
    if study.model != "paper":
        parts.append(f"model {study.model}")
    return (", " + ", ".join(parts)) if parts else ""


def measurement_title(study) -> str:
    """What the title says of the measurement, the order and the fluctuation."""
    parts = [f"measurement {study.measurement}"]
    if study.measurement == "rss" and study.lambertian_order != "fixed":
        parts.append(f"order {study.lambertian_order}")
    if study.true_lambertian_order is not None:
        parts.append(f"true order {study.true_lambertian_order:g}")
    if study.power_sigma:
        parts.append(f"sigma_kappa {study.power_sigma:g}")
    if study.measurement == "rss" and study.rss_power_sigma is not None:
        parts.append(f"modelled sigma_kappa {study.rss_power_sigma:g}")
    return ", " + ", ".join(parts)
