"""Study commands: ``qada bound ...``, ``qada montecarlo ...`` and ``qada compare``.

They parse options, run :mod:`qada_gtsam.experiments` and print tables or JSON.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools import fault_options as faults_cli
from qada_gtsam.tools import measurement_options as measurement_cli
from qada_gtsam.tools import receiver_options as receiver_cli
from qada_gtsam.tools.choices import (
    CompareFigures,
    LambertianOrder,
    Measurement,
    Model,
    Motion,
    PnpSolver,
    Robust,
    StudyIntrinsics,
    StudyMethod,
    TrajectoryMethod,
    plain,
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


_STATISTICS = {"rmse": "RMSE (estimator)", "rmcrb": "rMCRB, lsm-weighted (eq. 30-34)",
               "rmcrb_lsm": "rMCRB, lsm (eq. 30-34)", "rsandwich": "sandwich, lsm (high SNR)",
               "rmcrb_high_snr": "rMCRB high SNR (eq. 35)", "rcrb": "rCRB raw RSS (eq. 36)",
               "rcrb_rss": "rCRB raw RSS, gains unknown",
               "rmcrb_rss": "rMCRB raw RSS, misspecified order"}


def _print_study(title: str, result: dict, quantities: dict[str, str]) -> None:
    table = Table(title=title)
    table.add_column("")
    for quantity, unit in quantities.items():
        table.add_column(f"{quantity} ({unit})", justify="right")
    for key, label in _STATISTICS.items():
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
        _print_study(f"Calibration on the bench: NL = {leds_per_side**2}, NT = {poses}, "
                     f"tilt {tilt_deg:g} deg, " + ("noise-free" if noise_free else f"{snr_db:g} dB")
                     + (f", {method}" if estimate else "") + _measurement_title(study)
                     + _receiver_title(study), result,
                     {"km": "m", "h": "m", **({"gains": "1", "gap": "m"} if "gains" in result
                                              else {})})


def _receiver_title(study) -> str:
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


def _measurement_title(study) -> str:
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


@bound_app.command("calibration")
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


@montecarlo_app.command("calibration")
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
    _print_study(f"Office path: {samples} samples x {trials} trials at Pt = {power_w:g} W"
                 + (", noise-free" if noise_free else "")
                 + (f", {method}{' ' + pnp_solver if method == 'pnp' else ''}, "
                    f"{intrinsics} intrinsics" if estimate else "")
                 + (f", robust {robust}" if robust != "none" else "")
                 + _measurement_title(study) + _receiver_title(study), result,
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


@montecarlo_app.command("measurements")
def montecarlo_measurements(
    trials: TrialsOption = 300, seed: SeedOption = 0, snr_db: SnrOption = 55.0,
    draws: DrawsOption = 4000,
    quick: Annotated[bool, typer.Option("--quick", help="30 draws, high-SNR bounds.")] = False,
    as_json: JsonOption = False,
) -> None:
    """The normalized differences against the raw RSS on the same bench draws (calibration,
    NL = 25, NT = 4): matched, with a misspecified Lambertian order (true 1.2, assumed 1) and
    with a power fluctuation sigma_kappa = 0.0667; km and h RMSE (m) beside each estimator's own
    bound, and the winner per setting."""
    from qada_gtsam.experiments.measurement_tradeoff import (
        TradeoffStudy,
        run_tradeoff,
        tradeoff_work,
    )

    study = (TradeoffStudy(trials=30, seed=seed, snr_db=snr_db, moment_draws=draws,
                           exact_bounds=False) if quick
             else TradeoffStudy(trials=trials, seed=seed, snr_db=snr_db, moment_draws=draws))
    result = run_with_progress("trade-off draws", tradeoff_work(study),
                               lambda tick: run_tradeoff(study, progress=tick))
    if as_json:
        print(json.dumps(result, indent=2))
        return
    table = Table(title=f"Calibration on the bench, {study.trials} draws at {snr_db:g} dB: RMSE "
                        "(um) / own bound (um)")
    for column in ("truth", "estimator", "km", "h", "bound", "failures"):
        table.add_column(column, justify="right")
    for setting, cells in result["rows"].items():
        for name, cell in cells.items():
            if name == "winner":
                continue
            marks = {q: " *" if cells["winner"][q] == name else "" for q in ("km", "h")}
            table.add_row(setting, name, *(f"{cell[q]['rmse'] * 1e6:.2f} / "
                                           f"{cell[q]['bound'] * 1e6:.2f}{marks[q]}"
                                           for q in ("km", "h")),
                          cell["bound_name"], str(cell["failures"]))
    console.show(table, min_width=110)
    console.out("* lowest RMSE of its setting; the sigma_kappa-ignoring estimator is set "
                "against the bound of the model it ignores")


@bound_app.command("pose")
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


@montecarlo_app.command("pose")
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


def _print_comparison(result: dict, quantities: dict[str, str], width: int) -> None:
    rows = result["rows"]
    first = next(iter(rows.values()))
    methods = list(first["methods"])
    bound_names = [b for b in ("rmcrb_high_snr", "rcrb") if b in first["bounds"][next(iter(quantities))]]
    for quantity, unit in quantities.items():
        table = Table(title=f"{result['setting']}: {quantity} RMSE ({unit}) over the draws where "
                            "every method succeeded; (n) = failures of the method")
        table.add_column(result["row_key"], justify="right")
        for method in methods:
            table.add_column(method, justify="right")
        for name in bound_names:
            table.add_column(_STATISTICS[name].split(" (")[0], justify="right")
        table.add_column("draws", justify="right")
        for key, row in rows.items():
            cells = [f"{row['methods'][m][quantity]['rmse_common']:.3g} "
                     f"({row['methods'][m]['failures']['count']})" for m in methods]
            cells += [f"{row['bounds'][quantity][name]:.3g}" for name in bound_names]
            table.add_row(key, *cells, f"{row['common_draws']}/{row['draws']}")
        console.show(table, min_width=width)
    ratios = Table(title=f"{result['setting']}: RMSE ratios proposed / baseline (below 1: proposed "
                         "better), common draws")
    ratios.add_column(result["row_key"], justify="right")
    pairs = list(first["ratios"])
    for pair in pairs:
        for quantity in quantities:
            ratios.add_column(f"{pair} {quantity}", justify="right")
    for key, row in rows.items():
        ratios.add_row(key, *(f"{row['ratios'][pair][q]:.3f}" for pair in pairs for q in quantities))
    console.show(ratios, min_width=width)


def compare(
    trials: Annotated[int, typer.Option(min=1, help="Calibration draws per SNR (Fig. 5a).")] = 100,
    path_trials: Annotated[int, typer.Option(min=1, help="Path draws per power (Fig. 7).")] = 5,
    samples: SamplesOption = 100,
    seed: SeedOption = 0,
    only: Annotated[CompareFigures, typer.Option(help="Which figure's settings.")
                    ] = CompareFigures.BOTH,
    quick: Annotated[bool, typer.Option("--quick", help="Few draws (10, 1 x 30 samples).")] = False,
    jobs: JobsOption = 1,
    scheduler: SchedulerOption = None,
    as_json: JsonOption = False,
) -> None:
    """Proposed estimators against PnP and BAS in the settings of Fig. 5a and Fig. 7.

    Fig. 5a: calibration on the bench (NL = 25, NT = 4, tilt pi/9) at 25-65 dB, methods lsm (the
    paper's CAL), lsm-weighted and bas. Fig. 7: pose on the office path at 1-90 W with LSM
    (calibrated intrinsics), LSM-weighted, LSM-K (exact), LSM-X (design), BAS and PnP (SQPnP).
    Every method sees the same draws; lengths in m, angles in rad.
    """
    from qada_gtsam.experiments.comparison import (
        FIG5A_SNR_DB,
        FIG7_POWERS_W,
        compare_calibration,
        compare_pose,
    )

    (only,) = plain(only)
    if quick:
        trials, path_trials, samples = 10, 1, 30
    results = {}
    work = []
    if only in ("fig5a", "both"):
        work.append(("fig5a", len(FIG5A_SNR_DB) * trials,
                     lambda tick: compare_calibration(trials=trials, seed=seed, progress=tick,
                                                      jobs=jobs, scheduler=scheduler)))
    if only in ("fig7", "both"):
        work.append(("fig7", len(FIG7_POWERS_W) * path_trials,
                     lambda tick: compare_pose(trials=path_trials, samples=samples, seed=seed,
                                               progress=tick, jobs=jobs, scheduler=scheduler)))
    for name, total, job in work:
        results[name] = run_with_progress(name, total, job)
    if as_json:
        print(json.dumps(results, indent=2))
        return
    if "fig5a" in results:
        _print_comparison(results["fig5a"], {"km": "m", "h": "m"}, 150)
    if "fig7" in results:
        _print_comparison(results["fig7"], {"position": "m", "orientation": "rad"}, 150)


def reproduce(
    figure: Annotated[str, typer.Argument(help="fig5a fig5b fig5c fig5d fig7 fig8 fig9 fig10 "
                                                "fig11, or all.")],
    out: Annotated[str, typer.Option("--out", help="Output folder for CSV, PNG and JSON.")] = "out",
    trials: Annotated[int | None, typer.Option(min=1, help="Draws per point (default: the "
                                                "figure's: 300 for Fig. 5, 20 path draws for "
                                                "Fig. 7-9, 4 and 2 grid draws for Fig. 10, 11).")] = None,
    seed: SeedOption = 0,
    jobs: JobsOption = 1,
    scheduler: SchedulerOption = None,
    quick: Annotated[bool, typer.Option("--quick", help="Few draws, for CI.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Replace existing outputs.")] = False,
) -> None:
    """Regenerate a figure of the paper's section 4: a CSV with every curve's points, a PNG
    (legend names as in the paper, '-W' for the Sigma-weighted estimator) and a JSON summary.

    Each figure is written as soon as it is done; Ctrl-C keeps the figures already written.
    """
    from pathlib import Path

    from qada_gtsam.experiments.figures import FIGURES, compute_figure, figure_work
    from qada_gtsam.tools.figure_output import check_writable, write_figure

    names = list(FIGURES) if figure == "all" else [figure]
    unknown = [name for name in names if name not in FIGURES]
    if unknown:
        raise typer.BadParameter(f"unknown figure {unknown[0]!r}; choose from "
                                 f"{', '.join(FIGURES)} or all", param_hint="FIGURE")
    out_dir = Path(out)
    for name in names:
        check_writable(out_dir, name, force)
    import time

    written = []
    try:
        for name in names:
            start = time.perf_counter()
            total = figure_work(name, trials=trials, quick=quick)
            data = run_with_progress(name, total, lambda tick, name=name: compute_figure(
                name, trials=trials, seed=seed, jobs=jobs, quick=quick, progress=tick,
                scheduler=scheduler))
            paths = write_figure(data, out_dir)
            written.append(name)
            console.out(f"{name}: {time.perf_counter() - start:.1f} s -> "
                        + ", ".join(str(p) for p in paths.values()))
    except KeyboardInterrupt:
        kept = ", ".join(written) or "none"
        console.note(f"interrupted: figures written before it are kept ({kept})")
        raise typer.Exit(130) from None


@montecarlo_app.command("trajectory")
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
                        + _measurement_title(study) + _receiver_title(study) + (" (ekf: normdiff)"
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


@montecarlo_app.command("as-built")
def montecarlo_as_built(
    seeds: Annotated[int, typer.Option(min=0, help="Receivers as built (random quadrant gains, "
                                       "the dead cross) with a bench log and an office log each."
                                       )] = 20,
    office_seeds: Annotated[int | None, typer.Option(min=0, help="Of those, how many also get the "
                                                     "office logs (default: all).")] = None,
    ideal_logs: Annotated[int, typer.Option(min=0, help="Bench logs of the ideal receiver (the fit "
                                            "test's false alarms).")] = 200,
    ideal_office_logs: Annotated[int | None, typer.Option(
        min=0, help="Of those, how many also get an office log (the as-built model's price); "
        "default min(20, --ideal-logs).")] = None,
    bench_poses: Annotated[int, typer.Option(min=2, help="Poses of each bench log.")] = 200,
    snr_db: SnrOption = 55.0,
    gain_spread: Annotated[float, typer.Option(help="Each quadrant gain drawn uniformly within "
                                               "1 +- this.")] = 0.015,
    quadrant_gap: Annotated[float, typer.Option(help="Dead cross of the receivers as built, m."
                                                )] = 40e-6,
    led_radius: Annotated[float, typer.Option(help="Office luminaire radius, m.")] = 0.03,
    power_w: Annotated[float, typer.Option(help="Office LED power, W.")] = 5.0,
    duration_s: Annotated[float, typer.Option(help="Office log duration, s.")] = 20.0,
    seed: SeedOption = 0,
    jobs: JobsOption = 1,
    as_json: JsonOption = False,
) -> None:
    """Calibrate receivers as built on the bench with the paper's model and the as-built one,
    track the office with each calibration beside the ideal twin (same poses and noise draws),
    and count what the fit test flags, on them and on ideal receivers (README: Calibrating a
    real receiver)."""
    from qada_gtsam.experiments.as_built_study import AsBuiltStudy, run_as_built_study

    study = AsBuiltStudy(seeds=seeds, office_seeds=office_seeds, ideal_logs=ideal_logs,
                         ideal_office_logs=ideal_office_logs,
                         seed=seed, bench_poses=bench_poses, snr_db=snr_db,
                         gain_spread=gain_spread, quadrant_gap=quadrant_gap,
                         led_radius=led_radius, office_power_w=power_w,
                         office_duration_s=duration_s)
    result = run_with_progress("as-built logs", seeds + ideal_logs,
                               lambda tick: run_as_built_study(study, jobs=jobs, progress=tick))
    if as_json:
        print(json.dumps(result, indent=2))
        return
    _print_as_built(result)


def _print_as_built(result: dict) -> None:
    """Tables of :func:`~qada_gtsam.experiments.as_built_study.summarize`'s result."""
    built = result.get("as_built")
    if built:
        for model, rows in built["parameters"].items():
            table = Table(title=f"{built['seeds']} receivers as built, bench calibration, {model} "
                                "model")
            for column in ("parameter", "RMSE", "reported std", "std / RMSE", "within 3 sigma"):
                table.add_column(column, justify="right")
            for name, row in rows.items():
                table.add_row(name, f"{row['rmse']:.4g}", f"{row['reported_std']:.4g}",
                              f"{row['std_over_rmse']:.3f}", f"{row['within_3_sigma']:.3f}")
            console.show(table)
        console.out("fit test on the bench logs: " + ", ".join(
            f"{model} model {row['flagged']} of {row['logs']} flagged"
            for model, row in built["fit_bench"].items()))
    if built and "office_ape_rmse_m" in built:
        table = Table(title="Office smooth APE (m) and fit test")
        for column in ("calibration", "APE RMSE", "/ ideal twin", "bench fit flagged",
                       "office fit flagged"):
            table.add_column(column, justify="right")
        for name, ape in built["office_ape_rmse_m"].items():
            ratio = built["office_ape_ratio_to_twin"].get(name)
            bench = built["fit_bench"].get(name)
            office = built["fit_office"].get(name)
            table.add_row(name, f"{ape:.5f}", "" if ratio is None else f"{ratio:.3f}",
                          "" if bench is None else f"{bench['flagged']}/{bench['logs']}",
                          "" if office is None else f"{office['flagged']}/{office['logs']}")
        console.show(table)
    if built:
        console.out(f"bench calibration time (median): paper {built['bench_seconds']['paper']:.2f}"
                    f" s, as-built {built['bench_seconds']['as-built']:.2f} s")
    ideal = result.get("ideal")
    if ideal:
        for key, label in (("false_alarms_receiver_file", "noise_std of the receiver file"),
                           ("false_alarms_dark_quadrants", "dark-quadrant noise level")):
            row = ideal[key]
            console.out(f"ideal receivers, paper model, {label}: {row['flagged']} of "
                        f"{row['logs']} logs flagged (tested: {row['tested']})")
        price = ideal.get("price")
        if price:
            for model, row in price["office_false_alarms"].items():
                console.out(f"ideal receivers, office track with the {model} calibration: "
                            f"{row['flagged']} of {row['logs']} flagged")
            row = price["office_false_alarms_dark_quadrants"]
            console.out(f"ideal receivers, office track, dark-quadrant noise level: "
                        f"{row['flagged']} of {row['logs']} flagged (tested: {row['tested']})")
            console.out(
                f"price on {price['logs']} ideal receivers (paper / as-built): km RMSE "
                f"{price['km_rmse_m']['paper'] * 1e6:.2f} / {price['km_rmse_m']['as-built'] * 1e6:.2f}"
                f" um, h RMSE {price['h_rmse_m']['paper'] * 1e6:.2f} / "
                f"{price['h_rmse_m']['as-built'] * 1e6:.2f} um, office APE "
                f"{price['office_ape_rmse_m']['paper'] * 1e3:.2f} / "
                f"{price['office_ape_rmse_m']['as-built'] * 1e3:.2f} mm")


@montecarlo_app.command("survey")
def montecarlo_survey(
    trials: TrialsOption = 20,
    seed: SeedOption = 0,
    duration_s: Annotated[float, typer.Option(help="Log duration, s (office circle, 50 Hz).")] = 20.0,
    power_w: Annotated[float, typer.Option(help="LED power Pt, W (> 0).")] = 5.0,
    map_std: Annotated[float, typer.Option(help="Survey error per axis, m (0: the exact map, "
                                           "stated as 5 mm).")] = 0.005,
    use_ground_truth: Annotated[bool, typer.Option(
        "--use-ground-truth", help="The logs' poses as position priors (motion capture).")] = False,
    ground_truth_std: Annotated[float, typer.Option(help="Their std, m.")] = 0.001,
    as_json: JsonOption = False,
) -> None:
    """Refine a surveyed LED map from simulated office logs (qada survey's job) over --trials
    seeds: the refined LEDs' error against the survey's, their reported std against their
    actual error, and the smoother's APE with the exact, surveyed and refined maps."""
    from qada_gtsam.experiments.survey_study import SurveyStudy, run_survey_study

    study = SurveyStudy(trials=trials, seed=seed, duration_s=duration_s, power_w=power_w,
                        map_std=map_std, use_ground_truth=use_ground_truth,
                        ground_truth_std=ground_truth_std)
    result = run_with_progress("survey trials", trials, lambda tick: run_survey_study(study, tick))
    if as_json:
        print(json.dumps(result, indent=2))
        return
    summary = result["summary"]
    table = Table(title=f"LED map survey: {trials} trials of {duration_s:g} s, survey error "
                        f"{map_std * 1e3:g} mm per axis")
    table.add_column("")
    table.add_column("value", justify="right")
    for key, label, scale in (("ape_exact", "APE, exact map (cm)", 100),
                              ("ape_surveyed", "APE, surveyed map (cm)", 100),
                              ("ape_refined", "APE, refined map (cm)", 100),
                              ("led_rms_before", "LED 3-D RMS error, survey (mm)", 1e3),
                              ("led_rms_after", "LED 3-D RMS error, refined (mm)", 1e3),
                              ("led_rms_reported", "LED 3-D RMS reported std (mm)", 1e3),
                              ("led_error_ratio", "refined / survey LED error", 1),
                              ("ape_ratio_to_exact", "APE refined / exact", 1),
                              ("actual_over_reported", "LED actual / reported", 1),
                              ("survey_over_smooth_time", "survey time / smooth time", 1)):
        table.add_row(label, f"{summary[key] * scale:.3g}")
    console.show(table)


@montecarlo_app.command("imu")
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


@montecarlo_app.command("extrinsic")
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


@montecarlo_app.command("self-calibration")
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
