"""``qada montecarlo trajectory``: every tracking mode on simulated office logs
(:func:`~qada_gtsam.experiments.trajectory_study.run_trajectory_study`).

Each command parses its options, calls the study and prints its tables or JSON.
"""

from __future__ import annotations

import json
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools import fault_options as faults_cli
from qada_gtsam.tools import measurement_options as measurement_cli
from qada_gtsam.tools import receiver_options as receiver_cli
from qada_gtsam.tools.choices import (
    LambertianOrder,
    Measurement,
    Model,
    Motion,
    Robust,
    TrajectoryMethod,
    plain,
)
from qada_gtsam.tools.console import Table
from qada_gtsam.tools.studies.common import (
    JsonOption,
    SeedOption,
    TrialsOption,
    measurement_title,
    receiver_title,
    run_with_progress,
)


def montecarlo_trajectory(
    power_w: Annotated[float, typer.Option(help="LED power Pt, W (> 0).")] = 1.0,
    speed: Annotated[float, typer.Option(help="Speed along the circle, m/s.")] = 0.5,
    rate_hz: Annotated[float, typer.Option(help="Sample rate, Hz.")] = 50.0,
    wobble_deg: Annotated[float, typer.Option(help="Roll/pitch wobble amplitude, degrees.")] = 10.0,
    duration_s: Annotated[float, typer.Option(help="Log duration, s.")] = 60.0,
    lag_s: Annotated[float, typer.Option("--lag", help="Fixed-lag window, s.")] = 1.0,
    trials: TrialsOption = 20,
    calibrate: Annotated[bool, typer.Option("--calibrate", help="Self-calibrate a misaligned "
                                            "receiver from the log first (no bench, no truth).")] = False,
    dropout: Annotated[float, typer.Option(help="Fraction of (epoch, LED) observations lost at "
                                           "random, in [0, 1).")] = 0.0,
    blackout: Annotated[tuple[float, float] | None, typer.Option(
        help="START END (s): a stretch in which at most 2 LEDs are seen.")] = None,
    motion: Annotated[Motion, typer.Option(help="Motion prior of smooth, isam2 and fixed-lag."
                                           )] = Motion.CONSTANT_VELOCITY,
    seed: SeedOption = 0,
    method: Annotated[TrajectoryMethod, typer.Option(help="Factor weighting: lsm (none) or "
                                                     "lsm-weighted (Sigma).")
                      ] = TrajectoryMethod.LSM_WEIGHTED,
    robust: faults_cli.RobustOption = Robust.NONE,
    power_sigma: faults_cli.PowerSigmaOption = 0.0,
    outlier_fraction: faults_cli.OutlierFractionOption = 0.0,
    outage: faults_cli.OutageOption = 0.0,
    outage_start: faults_cli.OutageStartOption = 0.5,
    aperture_block: faults_cli.ApertureBlockOption = 0.0,
    stamp_jitter_ms: faults_cli.StampJitterOption = 0.0,
    gaps: faults_cli.GapsOption = 0,
    gap_s: faults_cli.GapLengthOption = 1.0,
    measurement: measurement_cli.MeasurementOption = Measurement.NORMDIFF,
    lambertian_order: measurement_cli.LambertianOrderOption = LambertianOrder.FIXED,
    true_lambertian_order: measurement_cli.TrueOrderOption = None,
    rss_power_sigma: measurement_cli.RssPowerSigmaOption = None,
    gain_prior: measurement_cli.GainPriorOption = None,
    quadrant_gains: receiver_cli.QuadrantGainsOption = None,
    quadrant_gap: receiver_cli.QuadrantGapOption = 0.0,
    led_radius: receiver_cli.LedRadiusOption = 0.0,
    model: receiver_cli.ModelOption = Model.PAPER,
    as_json: JsonOption = False,
) -> None:
    """Track simulated logs of the office circle with every mode: per-epoch (epoch), batch
    smoothing (smooth), ISAM2 (isam2), fixed-lag smoothing (fixed-lag) and the EKF (ekf).
    Reports position (m) and orientation (rad) RMSE, coverage and ms per epoch. --measurement
    rss applies to every mode but the EKF (no LED gains in its state), which stays on normdiff.
    The as-built options simulate a real receiver (known to the trackers, or with --calibrate
    self-calibrated with --model)."""
    from qada_gtsam.experiments.trajectory_study import MODES, TrajectoryStudy, run_trajectory_study

    motion, method, robust = plain(motion, method, robust)
    study = TrajectoryStudy(power_w=power_w, speed_m_s=speed, rate_hz=rate_hz,
                            wobble_deg=wobble_deg, duration_s=duration_s, lag_s=lag_s,
                            trials=trials, calibrate=calibrate, seed=seed, method=method,
                            dropout_fraction=dropout, blackout_s=blackout, motion=motion,
                            robust=robust, power_sigma=power_sigma,
                            faults=faults_cli.fault_settings(
                                outage, outage_start, outlier_fraction, aperture_block,
                                stamp_jitter_ms, gaps, gap_s),
                            **measurement_cli.measurement_fields(
                                measurement, lambertian_order, true_lambertian_order,
                                rss_power_sigma, gain_prior),
                            **receiver_cli.build_fields(quadrant_gains, quadrant_gap, led_radius,
                                                        model))
    result = run_with_progress("trajectory trials", trials,
                               lambda tick: run_trajectory_study(study, progress=tick))
    if as_json:
        print(json.dumps(result, indent=2))
        return
    table = Table(title=f"Office circle, {trials} x {duration_s:g} s at {rate_hz:g} Hz, "
                        f"Pt = {power_w:g} W, wobble {wobble_deg:g} deg"
                        + measurement_title(study) + receiver_title(study) + (" (ekf: normdiff)"
                                                       if measurement == "rss" else ""))
    for column in ("mode", "position RMSE (m)", "orientation RMSE (rad)", "coverage", "ms/epoch",
                   "NEES in band", "same, < 3 LEDs"):
        table.add_column(column, justify="right")
    for mode in MODES:
        row = result[mode]
        consistency = row.get("consistency", {})
        table.add_row(mode, f"{row['position']['rmse']:.4f}", f"{row['orientation']['rmse']:.4f}",
                      f"{row['coverage']:.3f}", f"{row['ms_per_epoch']:.2f}",
                      f"{consistency.get('nees_in_band', float('nan')):.3f}",
                      f"{consistency.get('nees_in_band_sparse', float('nan')):.3f}")
    console.show(table)
    lost = result["removed_observations"]
    if lost["dropout"] or lost["blackout"]:
        console.out(f"observations removed: {lost['dropout']} by dropout, {lost['blackout']} "
                    "in the blackout")
    log = result["log"]
    if len(log) > 2 or log["not_in_log"]:
        console.out("faults: " + ", ".join(f"{key} {value}" for key, value in log.items()))
    if "gating" in result["ekf"]:
        gating = result["ekf"]["gating"]
        console.out(f"EKF gating: {gating['gated_leds']} LED observations left out, "
                    f"{gating['restarts']} restart(s)")
    if calibrate:
        cal = result["intrinsics"]
        console.out(f"self-calibration: km RMSE {cal['km']['rmse'] * 1e6:.2f} um, h RMSE "
                    f"{cal['h']['rmse'] * 1e6:.2f} um, poorly observable in "
                    f"{cal['poorly_observable_trials']} trial(s)")
