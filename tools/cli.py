"""The ``qada`` command line: parses options, calls the library, prints or writes results."""

from __future__ import annotations

import json
import sys
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from qada_gtsam.config import ConfigError
from qada_gtsam.tools.study_commands import bound_app, compare, montecarlo_app, reproduce

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Pose estimation and self-calibration of QADA visible-light receivers.")
console = Console()


@app.callback()
def _root() -> None:
    """Pose estimation and self-calibration of QADA visible-light receivers (metres, radians)."""


@app.command()
def demo(
    seed: Annotated[int, typer.Option(help="Seed of the random generator.")] = 0,
    bench_poses: Annotated[int, typer.Option(min=2, help="Bench poses for calibration (NT).")] = 8,
    bench_snr_db: Annotated[float, typer.Option(help="Effective SNR on the bench, dB.")] = 55.0,
    path_samples: Annotated[int, typer.Option(min=1, help="Samples on the office path.")] = 100,
    power_w: Annotated[float, typer.Option(help="Office LED power Pt, W (> 0).")] = 5.0,
    weighting: Annotated[str, typer.Option(help="sigma (eq. 20 whitening) or unweighted.")] = "sigma",
    as_json: Annotated[bool, typer.Option("--json", help="Print the results as JSON.")] = False,
) -> None:
    """Calibrate on the bench without pose knowledge, then track the office path.

    A receiver with misaligned aperture is self-calibrated from random poses on the paper's bench;
    the office path is then tracked epoch by epoch with the design, the self-calibrated and the
    exact intrinsics. Lengths in m, angles in rad.
    """
    from qada_gtsam.demo import run_demo

    if weighting not in ("sigma", "unweighted"):
        raise typer.BadParameter("weighting must be 'sigma' or 'unweighted'", param_hint="--weighting")
    if not power_w > 0:
        raise typer.BadParameter(f"the LED power must be positive, got {power_w}", param_hint="--power-w")
    with console.status("simulating, calibrating and tracking ...", spinner="dots"):
        result = run_demo(seed, bench_poses=bench_poses, bench_snr_db=bench_snr_db,
                          path_samples=path_samples, office_power_w=power_w, weighting=weighting)
    data = result.to_dict()
    if as_json:
        print(json.dumps(data, indent=2))
        return
    cal = data["calibration"]
    table = Table(title=f"Self-calibration on the bench ({bench_poses} unknown poses, "
                        f"{bench_snr_db:g} dB)")
    for column in ("", "um (mm)", "vm (mm)", "h (mm)"):
        table.add_column(column, justify="right")
    for label, values in (("true", cal["true"]), ("estimate", cal["estimate"])):
        table.add_row(label, *(f"{values[key] * 1e3:.4f}" for key in ("um", "vm", "h")))
    table.add_row("1-sigma", *(f"{value * 1e3:.4f}" for value in cal["std_m"]))
    console.print(table)
    console.print(f"km error {cal['km_error_m'] * 1e6:.2f} um, h error {cal['h_error_m'] * 1e6:.2f} um, "
                  f"converged: {cal['converged']} in {cal['iterations']} iterations")
    track = Table(title=f"Office path, {path_samples} epochs at Pt = {power_w:g} W (per-epoch LSM)")
    for column in ("intrinsics", "position RMSE (m)", "orientation RMSE (rad)", "failures"):
        track.add_column(column, justify="right")
    for name, summary in data["tracking"].items():
        track.add_row(name, f"{summary['position']['rmse']:.4f}",
                      f"{summary['orientation']['rmse']:.4f}", str(summary["position"]["failures"]))
    console.print(track)


app.add_typer(bound_app, name="bound")
app.add_typer(montecarlo_app, name="montecarlo")
app.command()(compare)
app.command()(reproduce)


def main() -> None:
    """Entry point: bad input ends with a one-line message and exit code 2, not a traceback."""
    try:
        app()
    except (ConfigError, FileExistsError, FileNotFoundError, ValueError) as exc:
        Console(stderr=True).print(f"[bold red]error:[/] {exc}")
        sys.exit(2)


if __name__ == "__main__":
    main()
