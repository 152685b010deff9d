"""``qada bound pose`` and ``qada montecarlo pose``: the office path pose study
(:func:`~qada_gtsam.experiments.pose_study.run_pose_study`).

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
    PnpSolver,
    Robust,
    StudyIntrinsics,
    StudyMethod,
    plain,
)
from qada_gtsam.tools.studies.common import (
    DrawsOption,
    JsonOption,
    MethodOption,
    NoiseFreeOption,
    PnpSolverOption,
    PowerOption,
    SamplesOption,
    SeedOption,
    TiltMaxOption,
    TrialsOption,
    measurement_title,
    print_study,
    receiver_title,
    run_with_progress,
)


def _pose(power_w, tilt_max_deg, samples, trials, seed, intrinsics, method, draws, noise_free,
          as_json, estimate, pnp_solver="sqpnp", power_sigma=0.0, robust="none", faults=None,
          measurement=None, receiver=None):
    from qada_gtsam.experiments.pose_study import PoseStudy, run_pose_study
    from qada_gtsam.faults import FaultSettings

    intrinsics, method, pnp_solver, robust = plain(intrinsics, method, pnp_solver, robust)
    study = PoseStudy(power_w=power_w, tilt_max_deg=tilt_max_deg, samples=samples, trials=trials,
                      seed=seed, intrinsics=intrinsics, method=method, moment_draws=draws,
                      noise_free=noise_free, pnp_solver=pnp_solver, power_sigma=power_sigma,
                      robust=robust, faults=faults or FaultSettings(), **(measurement or {}),
                      **(receiver or {}))
    result = run_with_progress("path trials", trials,
                                lambda tick: run_pose_study(study, estimate=estimate, progress=tick))
    if as_json:
        print(json.dumps(result, indent=2))
        return
    print_study(f"Office path: {samples} samples x {trials} trials at Pt = {power_w:g} W"
                 + (", noise-free" if noise_free else "")
                 + (f", {method}{' ' + pnp_solver if method == 'pnp' else ''}, "
                    f"{intrinsics} intrinsics" if estimate else "")
                 + (f", robust {robust}" if robust != "none" else "")
                 + measurement_title(study) + receiver_title(study), result,
                 {"position": "m", "orientation": "rad"})
    if "clean" in result:
        clean = result["clean"]
        console.out(f"clean reference (same draws, no faults, plain estimator): position RMSE "
                    f"{clean['position']['rmse']:.4g} m, orientation {clean['orientation']['rmse']:.4g}"
                    f" rad; degradation x{result['degradation']['position']:.3f} (position), "
                    f"x{result['degradation']['orientation']:.3f} (orientation)")
    if "outlier_test" in result:
        test = result["outlier_test"]
        console.out(f"outlier test: {test['reflections_excluded']} of {test['reflections']} "
                    f"reflections excluded, {test['clean_leds_excluded']} clean LEDs excluded")


def bound_pose(power_w: PowerOption = 5.0, tilt_max_deg: TiltMaxOption = 0.0,
               samples: SamplesOption = 100, trials: TrialsOption = 20, seed: SeedOption = 0,
               draws: DrawsOption = 2000,
               measurement: measurement_cli.MeasurementOption = Measurement.NORMDIFF,
               lambertian_order: measurement_cli.LambertianOrderOption = LambertianOrder.FIXED,
               true_lambertian_order: measurement_cli.TrueOrderOption = None,
               gain_prior: measurement_cli.GainPriorOption = None,
               power_sigma: faults_cli.PowerSigmaOption = 0.0,
               quadrant_gains: receiver_cli.QuadrantGainsOption = None,
               quadrant_gap: receiver_cli.QuadrantGapOption = 0.0,
               led_radius: receiver_cli.LedRadiusOption = 0.0,
               as_json: JsonOption = False) -> None:
    """Bounds on the pose along the office path with known intrinsics: position (m) and
    orientation (rad), root of the mean variance over samples and trials. rcrb_rss is the raw
    RSS bound with the LED gains unknown per epoch (or under --gain-prior). The as-built options
    bound a receiver as built (its parameters known)."""
    _pose(power_w, tilt_max_deg, samples, trials, seed, "exact", "lsm-weighted", draws, False,
          as_json, estimate=False, power_sigma=power_sigma,
          measurement=measurement_cli.measurement_fields(
              measurement, lambertian_order, true_lambertian_order, gain_prior=gain_prior),
          receiver=receiver_cli.build_fields(quadrant_gains, quadrant_gap, led_radius))


def montecarlo_pose(power_w: PowerOption = 5.0, tilt_max_deg: TiltMaxOption = 0.0,
                    samples: SamplesOption = 100, trials: TrialsOption = 20, seed: SeedOption = 0,
                    intrinsics: Annotated[StudyIntrinsics, typer.Option(
                        help="exact (LSM-K), calibrated (LSM) or design (LSM-X).")
                    ] = StudyIntrinsics.EXACT,
                    method: MethodOption = StudyMethod.LSM_WEIGHTED,
                    pnp_solver: PnpSolverOption = PnpSolver.SQPNP,
                    draws: DrawsOption = 2000, noise_free: NoiseFreeOption = False,
                    power_sigma: faults_cli.PowerSigmaOption = 0.0,
                    robust: faults_cli.RobustOption = Robust.NONE,
                    outlier_fraction: faults_cli.OutlierFractionOption = 0.0,
                    outage: faults_cli.OutageOption = 0.0,
                    outage_start: faults_cli.OutageStartOption = 0.5,
                    aperture_block: faults_cli.ApertureBlockOption = 0.0,
                    measurement: measurement_cli.MeasurementOption = Measurement.NORMDIFF,
                    lambertian_order: measurement_cli.LambertianOrderOption = LambertianOrder.FIXED,
                    true_lambertian_order: measurement_cli.TrueOrderOption = None,
                    rss_power_sigma: measurement_cli.RssPowerSigmaOption = None,
                    gain_prior: measurement_cli.GainPriorOption = None,
                    quadrant_gains: receiver_cli.QuadrantGainsOption = None,
                    quadrant_gap: receiver_cli.QuadrantGapOption = 0.0,
                    led_radius: receiver_cli.LedRadiusOption = 0.0,
                    as_json: JsonOption = False) -> None:
    """Estimate every office path sample per epoch over --trials noise draws and report the
    RMSE (m, rad) beside the bounds for the same draws; failures (and flagged estimates) are
    counted by reason. With a fault (--power-sigma, --outlier-fraction, --outage,
    --aperture-block) the clean run of the same draws is reported beside it, with the ratio.
    --measurement rss refines each epoch with the raw RSS (gains free per epoch, or with
    --gain-prior around the map's powers). The as-built options simulate a real receiver:
    exact and calibrated intrinsics then know its gains and dead cross, design does not."""
    _pose(power_w, tilt_max_deg, samples, trials, seed, intrinsics, method, draws, noise_free,
          as_json, estimate=True, pnp_solver=pnp_solver, power_sigma=power_sigma, robust=robust,
          faults=faults_cli.fault_settings(outage, outage_start, outlier_fraction, aperture_block),
          measurement=measurement_cli.measurement_fields(
              measurement, lambertian_order, true_lambertian_order, rss_power_sigma, gain_prior),
          receiver=receiver_cli.build_fields(quadrant_gains, quadrant_gap, led_radius))
