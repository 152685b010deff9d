"""``qada montecarlo imu`` and ``qada montecarlo extrinsic``: the IMU studies
(:mod:`~qada_gtsam.experiments.imu_study`).

Each command parses its options, calls the study and prints its tables or JSON.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools.console import Table
from qada_gtsam.tools.studies.common import (
    JsonOption,
    SeedOption,
    TrialsOption,
    run_with_progress,
)


def montecarlo_imu(
    imu: Annotated[Path, typer.Option("--imu", help="IMU YAML (Kalibr's keys, T_rx_imu, "
                                      "time_offset).")],
    trials: TrialsOption = 10,
    seed: SeedOption = 0,
    duration_s: Annotated[float, typer.Option(help="Log duration, s (office circle, 50 Hz).")] = 30.0,
    power_w: Annotated[float, typer.Option(help="LED power Pt, W (> 0).")] = 5.0,
    blackout: Annotated[tuple[float, float], typer.Option(
        help="START END (s): every RSS message holds no LED.")] = (12.0, 14.0),
    as_json: JsonOption = False,
) -> None:
    """The constant-velocity smoother against the inertial one (GTSAM's preintegrated IMU
    factors) on simulated office logs with an IMU and a blackout: position RMSE in the blackout
    and elsewhere, their ratios, and the NEES."""
    from qada_gtsam.experiments.imu_study import ImuStudy, run_imu_study
    from qada_gtsam.imu.spec import load_imu

    study = ImuStudy(load_imu(imu), trials=trials, seed=seed, duration_s=duration_s,
                     power_w=power_w, blackout_s=tuple(blackout))
    result = run_with_progress("imu trials", trials, lambda tick: run_imu_study(study, tick))
    if as_json:
        print(json.dumps(result, indent=2))
        return
    summary = result["summary"]
    table = Table(title=f"IMU against constant velocity: {trials} logs of {duration_s:g} s at "
                        f"{power_w:g} W, blackout {blackout[0]:g}-{blackout[1]:g} s")
    for column in ("", "blackout RMSE (cm)", "elsewhere RMSE (cm)", "mean NEES (6)",
                   "NEES in 95% band", "s per log"):
        table.add_column(column, justify="right")
    for name, label in (("cv", "smooth, constant velocity"), ("imu", "smooth, IMU"),
                        ("isam2_cv", "ISAM2, constant velocity"), ("isam2_imu", "ISAM2, IMU")):
        table.add_row(label, f"{summary[f'{name}_blackout_rmse'] * 100:.3g}",
                      f"{summary[f'{name}_elsewhere_rmse'] * 100:.3g}",
                      f"{summary[f'{name}_nees_mean']:.2f}",
                      f"{summary[f'{name}_nees_in_band']:.3f}", f"{summary[f'{name}_s']:.1f}")
    for prefix, label in (("", "smooth"), ("isam2_", "ISAM2")):
        table.add_row(f"{label}: IMU / constant velocity",
                      f"{summary[f'{prefix}blackout_ratio']:.3f}",
                      f"{summary[f'{prefix}elsewhere_ratio']:.3f}", "", "", "")
    console.show(table)


def montecarlo_extrinsic(
    imu: Annotated[Path, typer.Option("--imu", help="IMU YAML: the true extrinsic, offset and "
                                      "densities.")],
    trials: TrialsOption = 10,
    seed: SeedOption = 0,
    duration_s: Annotated[float, typer.Option(help="Log duration, s (office circle, 50 Hz).")] = 60.0,
    power_w: Annotated[float, typer.Option(help="LED power Pt, W (> 0).")] = 5.0,
    wobble_deg: Annotated[float, typer.Option(help="Roll/pitch wobble amplitude, degrees.")] = 10.0,
    as_json: JsonOption = False,
) -> None:
    """qada calibrate --estimate-extrinsic on simulated office logs, from a guess 3 deg and 2 cm
    off with the time offset taken as 0: the errors against the reported std, 3-sigma coverage
    and the observability warnings."""
    from qada_gtsam.experiments.imu_study import ExtrinsicStudy, run_extrinsic_study
    from qada_gtsam.imu.spec import load_imu

    study = ExtrinsicStudy(load_imu(imu), trials=trials, seed=seed, duration_s=duration_s,
                           power_w=power_w, wobble_deg=wobble_deg)
    result = run_with_progress("extrinsic trials", trials,
                               lambda tick: run_extrinsic_study(study, tick))
    if as_json:
        print(json.dumps(result, indent=2))
        return
    summary = result["summary"]
    table = Table(title=f"IMU extrinsic from {trials} office logs of {duration_s:g} s")
    table.add_column("")
    table.add_column("value", justify="right")
    for key, value in summary.items():
        table.add_row(key, f"{value:.5g}" if isinstance(value, float) else str(value))
    console.show(table)
