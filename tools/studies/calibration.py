"""``qada bound calibration`` and ``qada montecarlo calibration``: the bench calibration study
(:func:`~qada_gtsam.experiments.calibration_study.run_calibration_study`).

Each command parses its options, calls the study and prints its tables or JSON.
"""

from __future__ import annotations

import json

from qada_gtsam.tools import fault_options as faults_cli
from qada_gtsam.tools import measurement_options as measurement_cli
from qada_gtsam.tools import receiver_options as receiver_cli
from qada_gtsam.tools.choices import (
    LambertianOrder,
    Measurement,
    Model,
    StudyMethod,
    plain,
)
from qada_gtsam.tools.studies.common import (
    DrawsOption,
    JsonOption,
    LedsOption,
    MethodOption,
    NoiseFreeOption,
    PosesOption,
    SeedOption,
    SnrOption,
    TiltOption,
    TrialsOption,
    measurement_title,
    print_study,
    receiver_title,
    run_with_progress,
)


def _calibration(snr_db, leds_per_side, poses, tilt_deg, trials, seed, method, draws, noise_free,
                 as_json, estimate, power_sigma=0.0, measurement=None, receiver=None):
    from qada_gtsam.experiments.calibration_study import CalibrationStudy, run_calibration_study

    (method,) = plain(method)
    study = CalibrationStudy(snr_db=snr_db, leds_per_side=leds_per_side, poses=poses,
                             tilt_deg=tilt_deg, trials=trials, seed=seed, method=method,
                             moment_draws=draws, noise_free=noise_free, power_sigma=power_sigma,
                             **(measurement or {}), **(receiver or {}))
    result = run_with_progress("calibration trials", trials,
                                lambda tick: run_calibration_study(study, estimate=estimate,
                                                                   progress=tick))
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        print_study(f"Calibration on the bench: NL = {leds_per_side**2}, NT = {poses}, "
                     f"tilt {tilt_deg:g} deg, " + ("noise-free" if noise_free else f"{snr_db:g} dB")
                     + (f", {method}" if estimate else "") + measurement_title(study)
                     + receiver_title(study), result,
                     {"km": "m", "h": "m", **({"gains": "1", "gap": "m"} if "gains" in result
                                              else {})})


def bound_calibration(snr_db: SnrOption = 55.0, leds_per_side: LedsOption = 5,
                      poses: PosesOption = 4, tilt_deg: TiltOption = 20.0,
                      trials: TrialsOption = 100, seed: SeedOption = 0,
                      draws: DrawsOption = 4000,
                      measurement: measurement_cli.MeasurementOption = Measurement.NORMDIFF,
                      lambertian_order: measurement_cli.LambertianOrderOption = LambertianOrder.FIXED,
                      true_lambertian_order: measurement_cli.TrueOrderOption = None,
                      power_sigma: faults_cli.PowerSigmaOption = 0.0,
                      quadrant_gains: receiver_cli.QuadrantGainsOption = None,
                      quadrant_gap: receiver_cli.QuadrantGapOption = 0.0,
                      led_radius: receiver_cli.LedRadiusOption = 0.0,
                      model: receiver_cli.ModelOption = Model.PAPER,
                      as_json: JsonOption = False) -> None:
    """Bounds on the intrinsics (m) over random bench pose draws: rCRB (raw RSS, known powers,
    eq. 36), rCRB_rss (raw RSS, LED gains unknown: nuisance), rMCRB (exact, eq. 30-34, for
    lsm-weighted; rmcrb_lsm for lsm), eq. 35 and the sandwich. Each is the root of the mean
    variance over the draws; km is the norm of the misalignment. Every bound is printed whatever
    --measurement; it selects the title and which bound the rss options shape. For a receiver
    as built (or --model as-built) the bounds are over every parameter of the set: the gains
    and the dead cross as nuisance, or reported with --model as-built."""
    _calibration(snr_db, leds_per_side, poses, tilt_deg, trials, seed, "lsm-weighted", draws,
                 False, as_json, estimate=False, power_sigma=power_sigma,
                 measurement=measurement_cli.measurement_fields(
                     measurement, lambertian_order, true_lambertian_order),
                 receiver=receiver_cli.build_fields(quadrant_gains, quadrant_gap, led_radius,
                                                    model))


def montecarlo_calibration(snr_db: SnrOption = 55.0, leds_per_side: LedsOption = 5,
                           poses: PosesOption = 4, tilt_deg: TiltOption = 20.0,
                           trials: TrialsOption = 100, seed: SeedOption = 0,
                           method: MethodOption = StudyMethod.LSM_WEIGHTED,
                           draws: DrawsOption = 4000, noise_free: NoiseFreeOption = False,
                           measurement: measurement_cli.MeasurementOption = Measurement.NORMDIFF,
                           lambertian_order: measurement_cli.LambertianOrderOption = (
                               LambertianOrder.FIXED),
                           true_lambertian_order: measurement_cli.TrueOrderOption = None,
                           power_sigma: faults_cli.PowerSigmaOption = 0.0,
                           rss_power_sigma: measurement_cli.RssPowerSigmaOption = None,
                           quadrant_gains: receiver_cli.QuadrantGainsOption = None,
                           quadrant_gap: receiver_cli.QuadrantGapOption = 0.0,
                           led_radius: receiver_cli.LedRadiusOption = 0.0,
                           model: receiver_cli.ModelOption = Model.PAPER,
                           as_json: JsonOption = False) -> None:
    """Self-calibrate on --trials noisy bench draws (no pose knowledge) and report the RMSE of
    the intrinsics (m) beside the bounds for the same draws; failures are counted by reason.
    --measurement rss estimates the LED gains with the intrinsics (rcrb_rss is its bound;
    rmcrb_rss adds its bias when --true-lambertian-order misspecifies the LEDs). The as-built
    options simulate a real receiver; its gains and dead cross are nuisance parameters of the
    bounds, and --model as-built estimates and reports them too."""
    _calibration(snr_db, leds_per_side, poses, tilt_deg, trials, seed, method, draws, noise_free,
                 as_json, estimate=True, power_sigma=power_sigma,
                 measurement=measurement_cli.measurement_fields(
                     measurement, lambertian_order, true_lambertian_order, rss_power_sigma),
                 receiver=receiver_cli.build_fields(quadrant_gains, quadrant_gap, led_radius,
                                                    model))
