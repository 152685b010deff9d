"""``qada montecarlo self-calibration``: a moving-log calibration, then tracking with the file it
writes (:func:`~qada_gtsam.experiments.self_calibration_study.run_self_calibration_study`).

Each command parses its options, calls the study and prints its tables or JSON.
"""

from __future__ import annotations

import json
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools import receiver_options as receiver_cli
from qada_gtsam.tools.console import Table
from qada_gtsam.tools.studies.common import (
    JsonOption,
    SeedOption,
    TrialsOption,
    run_with_progress,
)


def montecarlo_self_calibration(
    trials: TrialsOption = 10,
    seed: SeedOption = 0,
    duration_s: Annotated[float, typer.Option(help="Log duration, s (office circle, 50 Hz).")] = 20.0,
    power_w: Annotated[float, typer.Option(help="LED power Pt, W (> 0).")] = 5.0,
    model: receiver_cli.ModelOption = "paper",
    modes: Annotated[str, typer.Option(help="Comma-separated tracking modes (epoch, smooth, "
                                       "isam2, fixed-lag, ekf).")] = "epoch,smooth,isam2,fixed-lag,ekf",
    design_h: Annotated[float, typer.Option(help="Design aperture height, m (the receiver file's "
                                            "start).")] = 3.0e-3,
    true_h: Annotated[float, typer.Option(help="True aperture height, m.")] = 3.1e-3,
    misalignment_std: Annotated[float, typer.Option(
        help="Std of each true misalignment um, vm, m (drawn per trial).")] = 0.3e-3,
    wobble_deg: Annotated[float, typer.Option(help="Roll/pitch wobble amplitude, degrees.")] = 10.0,
    exact: Annotated[bool, typer.Option(
        "--exact/--no-exact", help="Also track with the file's parameters taken as exact (the "
        "covariances without theirs) and smooth with the true ones.")] = True,
    as_json: JsonOption = False,
) -> None:
    """qada calibrate --kind moving on simulated office logs (true h != design, misalignment
    drawn per log; --model as-built on an as-built twin), then qada track with the receiver file
    it writes, in each mode: mean NEES (6 dof), share in the chi-square 95% band and APE per
    mode, and the calibrated h's error over its reported std per log."""
    from qada_gtsam.experiments.self_calibration_study import (
        H_SIGMAS,
        NEES_BAND,
        SelfCalibrationStudy,
        run_self_calibration_study,
    )

    receiver_cli.check_model(model)
    study = SelfCalibrationStudy(trials=trials, seed=seed, duration_s=duration_s,
                                 power_w=power_w, model=model,
                                 modes=tuple(m.strip() for m in modes.split(",") if m.strip()),
                                 design_h_m=design_h, true_h_m=true_h,
                                 misalignment_std_m=misalignment_std, wobble_deg=wobble_deg,
                                 compare_exact=exact)
    result = run_with_progress("self-calibration trials", trials,
                               lambda tick: run_self_calibration_study(study, tick))
    if as_json:
        print(json.dumps(result, indent=2))
        return
    summary = result["summary"]
    table = Table(title=f"Moving-log calibration, then tracking: {trials} logs of "
                        f"{duration_s:g} s at {power_w:g} W, {model} model, true h "
                        f"{true_h * 1e3:g} mm (design {design_h * 1e3:g})")
    for column in ("mode", "mean NEES (6)", "in 95% band", "median NEES", "APE (cm)",
                   "worst log's NEES", "gross epochs", "NEES without them", "failed logs",
                   *(("NEES, parameters exact",) if exact else ())):
        table.add_column(column, justify="right")
    for mode, row in summary["modes"].items():
        exact_row = summary["exact"].get(mode)
        table.add_row(mode, f"{row['nees_mean']:.2f}", f"{row['nees_in_band']:.3f}",
                      f"{row['nees_median_of_log_medians']:.2f}", f"{row['ape_rms_m'] * 100:.3g}",
                      f"{row['worst_log_nees_mean']:.3g}", str(row["gross_epochs"]),
                      f"{row['nees_mean_without_gross']:.2f}", str(row["failed_logs"]),
                      *((f"{exact_row['nees_mean']:.3g}",) if exact_row else ()))
    console.show(table)
    h = summary["h"]
    console.out(f"h error within {H_SIGMAS:g} of its reported std on {h['within_3_std']} of "
                  f"{h['logs']} logs (RMS error / std {h['rms_error_over_std']:.2f}; RMS error "
                  f"{h['rms_error_m'] * 1e6:.1f} um, mean std {h['mean_std_m'] * 1e6:.1f} um); "
                  f"per log: {', '.join(f'{r:+.2f}' for r in h['error_over_std'])}")
    if "true_parameters_smooth_ape_rms_m" in summary:
        console.out(f"smooth APE with the true parameters: "
                      f"{summary['true_parameters_smooth_ape_rms_m'] * 100:.3g} cm")
    console.out("gross epochs: attitude off by more than 0.5 rad (a wrong minimum), counted "
                  "apart")
    console.out(f"acceptance: mean NEES within [{NEES_BAND[0]:g}, {NEES_BAND[1]:g}] per mode, "
                  f"h within {H_SIGMAS:g} std on at least 19 of 20 logs")
