"""Commands on logged data: ``qada calibrate`` and ``track``, and what the commands on logs share
(their options, reading a log, running a diagnostic after the outputs are written);
``qada simulate`` is :mod:`~qada_gtsam.tools.simulate_command`, ``evaluate`` and ``report``
:mod:`~qada_gtsam.tools.evaluate_commands`.

Each parses its options, reads files, calls the library (:mod:`qada_gtsam.pipelines`) and
writes; none overwrites a file without ``--force``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, TypeVar

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools import fault_options as faults_cli
from qada_gtsam.tools import measurement_options as measurement_cli
from qada_gtsam.tools import receiver_options as receiver_cli
from qada_gtsam.tools.choices import (
    CalibrationKind,
    LambertianOrder,
    Measurement,
    Model,
    Motion,
    Robust,
    Solver,
    TrackMode,
    Weighting,
    plain,
)
from qada_gtsam.tools.console import Table
from qada_gtsam.tools.failures import debug_requested, describe, traceback_text
from qada_gtsam.tools.floor_options import HeightOption, TiltMaxOption, level_floor_of

if TYPE_CHECKING:  # the library is imported by each command, so that --help stays fast
    from qada_gtsam.rss_log import LogEpochs
    from qada_gtsam.tools.bags import Topics

Result = TypeVar("Result")

BagArgument = Annotated[Path, typer.Argument(help="A ROS 1 .bag, a ROS 2 bag folder, or a .db3 / "
                                             ".mcap file.")]
LedsOption = Annotated[Path, typer.Option("--leds", help="LED map YAML (positions in m, world "
                                          "frame).")]
ReceiverOption = Annotated[Path, typer.Option("--receiver", help="Receiver YAML (lengths in m).")]
ForceOption = Annotated[bool, typer.Option("--force", help="Replace existing output files.")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print the results as JSON.")]
RssTopicOption = Annotated[str, typer.Option("--rss-topic", help="qada_msgs/QuadRssArray or "
                                             "QuadRss topic.")]
TruthTopicOption = Annotated[str, typer.Option("--gt-topic", help="geometry_msgs/PoseStamped "
                                               "ground-truth topic.")]
ImuTopicOption = Annotated[str, typer.Option("--imu-topic", help="sensor_msgs/Imu topic.")]
ImuOption = Annotated[Path | None, typer.Option(
    "--imu", help="IMU YAML (Kalibr's imu.yaml keys, T_rx_imu, time_offset): the IMU replaces the "
    "motion prior.")]


def sidecar(bag: Path, kind: str) -> Path:
    """``<bag>.<kind>.yaml`` next to a bag (``office.bag`` and ``office/`` both give ``office``)."""
    stem = bag.name[:-len(".bag")] if bag.name.endswith(".bag") else bag.name
    return bag.parent / f"{stem}.{kind}.yaml"


def diagnostic(name: str, compute: Callable[[], Result]) -> tuple[Result | None, dict | None]:
    """Run a diagnostic (the fit test, an evaluation) after the outputs are written.

    A diagnostic never loses a run: if it cannot be computed, one line on stderr says so
    (``<name> not computed: <error> (raised in ...)``, with the traceback under ``--debug``)
    and the command goes on. Returns the result and ``None``, or ``None`` and
    ``{"error": ...}`` for ``--json``.
    """
    try:
        return compute(), None
    except Exception as exc:  # any failure of a diagnostic: say it, keep the run
        if debug_requested():
            console.note(traceback_text(exc).rstrip("\n"))
        reason = describe(exc)
        console.warning(f"{name} not computed: {reason}; the outputs are written")
        return None, {"error": reason}


def load_log(bag: Path, leds: Path, receiver: Path, topics: Topics) -> tuple[LogEpochs, object]:
    """Read a bag, validate it against the LED map and report what was skipped (stderr)."""
    from qada_gtsam.config import load_led_map, load_receiver
    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.tools.bags import read_bag
    led_map, spec = load_led_map(leds), load_receiver(receiver)
    with console.progress(f"reading {bag.name}") as tick:
        log = read_bag(bag, topics, progress=tick)
    data = log_epochs(log, led_map, spec)
    console.note(f"{bag}: {data.summary()}")
    if log.broken_off:
        console.warning(f"{bag}: {log.broken_off}; the epochs read around the damage are used, "
                        "the lost messages counted")
    return data, (log, spec)


def calibrate(
    bag: BagArgument,
    leds: LedsOption,
    receiver: ReceiverOption,
    output: Annotated[Path, typer.Option("-o", "--output", help="Receiver YAML to write with the "
                                         "calibrated intrinsics and their covariance.")],
    kind: Annotated[CalibrationKind, typer.Option(
        help="bench (static poses, each epoch its own unknown pose), moving (a trajectory, with "
        "a motion prior) or auto.")] = CalibrationKind.AUTO,
    weighting: Annotated[Weighting, typer.Option(help="sigma (eq. 20) or unweighted (the paper's "
                                                 "eq. 26).")] = Weighting.SIGMA,
    measurement: measurement_cli.MeasurementOption = Measurement.NORMDIFF,
    lambertian_order: measurement_cli.LambertianOrderOption = LambertianOrder.FIXED,
    power_sigma: measurement_cli.ModelPowerSigmaOption = 0.0,
    gain_prior: measurement_cli.GainPriorOption = None,
    model: receiver_cli.ModelOption = Model.PAPER,
    prior: receiver_cli.ParameterPriorOption = None,
    rss_topic: RssTopicOption = "/qada/rss",
    imu: ImuOption = None,
    estimate_extrinsic: Annotated[bool, typer.Option(
        "--estimate-extrinsic", help="With --imu, on a moving log: estimate T_rx_imu and "
        "time_offset (started from the IMU file's) with their covariance, and write an IMU file "
        "to -o; warns about what the motion does not excite.")] = False,
    imu_topic: ImuTopicOption = "/imu",
    solver: Annotated[Solver, typer.Option(
        help="Solver of --estimate-extrinsic: auto (the batched one wherever it applies), "
             "batched, or graph (the GTSAM factor graph, the reference).")] = Solver.AUTO,
    force: ForceOption = False,
    as_json: JsonOption = False,
) -> None:
    """Estimate the intrinsics (um, vm, h in m) of the receiver that recorded BAG, with no pose
    knowledge: from a bench log or from a moving log; --model as-built also its quadrant gains
    and dead cross. With --imu IMU.yaml --estimate-extrinsic, instead the receiver-IMU extrinsic
    and time offset from a moving log (the receiver file's intrinsics held). The receiver file
    gives the design values the estimate starts from; the
    output is a receiver file for `qada track` (every parameter with its covariance), with the
    whitened residuals in <output>.residuals.csv. The fit test says whether the model explains
    the log at its noise level. --measurement rss also estimates every LED's gain (Rp Pt, in the
    RSS unit), written with the calibration. The fit test runs once the files are written."""
    from dataclasses import replace

    from qada_gtsam.pipelines.calibrate import calibrate_log, calibration_fit
    from qada_gtsam.pipelines.common import check_measurement
    from qada_gtsam.tools.bags import Topics
    from qada_gtsam.tools.calibration_files import record_fit, residuals_path, save_calibration

    kind, weighting, measurement, lambertian_order, model, solver = plain(
        kind, weighting, measurement, lambertian_order, model, solver)
    if estimate_extrinsic or imu is not None:
        return _calibrate_extrinsic(bag, leds, receiver, output, imu, estimate_extrinsic,
                                    rss_topic, imu_topic, force, as_json, solver)
    if solver != "auto":
        raise ValueError("--solver chooses the solver of --imu ... --estimate-extrinsic; the "
                         "receiver's calibration has its own")
    check_measurement(measurement)
    rss = measurement_cli.rss_options(lambertian_order, power_sigma, gain_prior)
    parameter_prior = receiver_cli.parameter_prior(prior)
    receiver_cli.check_model(model)
    for target in (output, residuals_path(output)):
        if target.exists() and not force:
            raise FileExistsError(f"{target} exists; choose another output or pass --force")
    data, (_, spec) = load_log(bag, leds, receiver, Topics(rss=rss_topic, ground_truth=None,
                                                           imu=None))
    with console.status("calibrating ..."):
        result = calibrate_log(data, spec, kind=kind, weighting=weighting,
                               measurement=measurement, rss=rss, model=model,
                               parameter_prior=parameter_prior, with_fit=False)
    if not result.converged:
        raise typer.Exit(_fail(f"calibration did not converge ({result.reason}); nothing written"))
    written = save_calibration(spec, result, output, str(bag), overwrite=force)
    fit, fit_error = diagnostic("fit test", lambda: calibration_fit(data, spec, result))
    result = replace(result, fit=fit)
    record_fit(spec, result, output, str(bag), fit=fit_error)
    summary = {**result.to_dict(), "bag": str(bag), "skipped": data.skipped,
               "unusable": data.unusable, **({"fit": fit_error} if fit_error else {})}
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    console.show(_parameter_table(result, f"Receiver parameters from {bag.name} ({result.kind}, "
                                          f"{result.model} model, {result.epochs_used} epochs)"))
    if result.model == "paper":
        console.out("aperture radius, quadrant gains and dead cross held at the receiver "
                    "file's values (--model as-built estimates the gains and the dead cross)")
    else:
        console.out("aperture radius held at its design value (it cannot be told apart "
                    "from h and the dead cross)")
    _print_fit(result.fit)
    if result.observability.warning():
        console.warning(result.observability.warning())
    console.out(f"wrote {written[0]} and {written[1]}")


def _calibrate_extrinsic(bag: Path, leds: Path, receiver: Path, output: Path, imu: Path | None,
                        estimate: bool, rss_topic: str, imu_topic: str, force: bool,
                        as_json: bool, solver: str = "auto") -> None:
    """``qada calibrate BAG --imu IMU.yaml --estimate-extrinsic``: the receiver-IMU extrinsic and
    time offset, written as an IMU file with their covariance."""
    import numpy as np

    from qada_gtsam.config import write_yaml
    from qada_gtsam.imu.spec import load_imu
    from qada_gtsam.inertial.extrinsic_calibration import calibrate_extrinsic
    from qada_gtsam.tools.bags import Topics

    if imu is None or not estimate:
        raise ValueError("the IMU calibration takes both --imu IMU.yaml (the starting values and "
                         "the noise model) and --estimate-extrinsic")
    if output.exists() and not force:
        raise FileExistsError(f"{output} exists; choose another output or pass --force")
    spec_imu = load_imu(imu)
    data, (log, spec) = load_log(bag, leds, receiver, Topics(rss=rss_topic, ground_truth=None,
                                                              imu=imu_topic))
    if log.imu is None:
        raise ValueError(f"{bag} has no IMU messages on {imu_topic}: give the topic with "
                         "--imu-topic")
    with console.status("calibrating the IMU extrinsic ..."):
        result = calibrate_extrinsic(data.epochs, data.stamps_ns, spec, log.imu, spec_imu,
                                     solver=solver)
    write_yaml({**result.spec.to_dict(), "calibration": {
        "source": str(bag), **{key: value for key, value in result.to_dict().items()
                               if key not in ("T_rx_imu", "time_offset")}}},
        output, overwrite=force)
    if as_json:
        print(json.dumps(result.to_dict(), indent=2))
        return
    rotation, lever = result.rotation_std_deg, result.lever_arm_std_m
    console.out(f"T_rx_imu: lever arm {np.round(result.spec.rx_t_imu * 100, 2).tolist()} cm "
                f"(std {np.round(lever * 100, 2).tolist()} cm), rotation std "
                f"{np.round(rotation, 3).tolist()} deg; time offset "
                f"{result.spec.time_offset * 1e3:.2f} ms (std "
                f"{result.time_offset_std_s * 1e3:.2f} ms); {result.iterations} iterations")
    for warning in result.warnings:
        console.warning(warning)
    console.out(f"wrote {output}")


def track(
    bag: BagArgument,
    leds: LedsOption,
    receiver: ReceiverOption,
    output: Annotated[Path, typer.Option("-o", "--output", help="TUM trajectory to write (t x y z "
                                         "qx qy qz qw; s, m); covariances go to <name>.cov.csv.")],
    mode: Annotated[TrackMode, typer.Option(help="Tracking mode: per epoch, batch smoothing, "
                                            "ISAM2, fixed-lag smoothing or the EKF.")
                    ] = TrackMode.SMOOTH,
    motion: Annotated[Motion, typer.Option(help="Motion prior of smooth, isam2, fixed-lag."
                                           )] = Motion.CONSTANT_VELOCITY,
    lag_s: Annotated[float, typer.Option("--lag", help="Fixed-lag window, s.")] = 1.0,
    weighting: Annotated[Weighting, typer.Option(help="Weighting of the normalized differences."
                                                 )] = Weighting.SIGMA,
    robust: faults_cli.RobustOption = Robust.NONE,
    measurement: measurement_cli.MeasurementOption = Measurement.NORMDIFF,
    lambertian_order: measurement_cli.LambertianOrderOption = LambertianOrder.FIXED,
    power_sigma: measurement_cli.ModelPowerSigmaOption = 0.0,
    gain_prior: measurement_cli.GainPriorOption = None,
    rss_topic: RssTopicOption = "/qada/rss",
    solver: Annotated[Solver, typer.Option(
        help="Smoother of --mode smooth (with --imu too): auto (the batched one wherever it "
             "applies), batched, or graph (the GTSAM factor graph, the reference; 10 ms per "
             "epoch and more).")
    ] = Solver.AUTO,
    refine_map: Annotated[bool, typer.Option(
        "--refine-map", help="With --mode smooth: estimate the LED positions along (as qada "
        "survey) and write the refined map to <output>.refined-leds.yaml; the poses' "
        "covariances include the map's uncertainty. The online modes (isam2, fixed-lag, ekf) "
        "and epoch keep the map fixed: survey first, then track with the refined map.")] = False,
    position_std: Annotated[float | None, typer.Option(
        "--position-std", help="With --refine-map: survey std per axis, m, for LEDs whose map "
        "entry states none.")] = None,
    imu: ImuOption = None,
    imu_topic: ImuTopicOption = "/imu",
    follow: Annotated[bool, typer.Option(
        "--follow", help="BAG is an .mcap being written: track each message once readable, "
        "each pose written at once (isam2, fixed-lag, ekf; with --imu too); ends at its end, after "
        "--idle-timeout or at Ctrl-C.")] = False,
    idle_timeout_s: Annotated[float | None, typer.Option(
        "--idle-timeout", help="With --follow: end after this many seconds without new data "
        "(5 unless given).")] = None,
    out_bag: Annotated[Path | None, typer.Option(
        "--out-bag", help="With --follow: the poses also as PoseWithCovarianceStamped on "
        "/qada/pose in this .mcap, written as they come.")] = None,
    foxglove: Annotated[str | None, typer.Option(
        "--foxglove", metavar="[HOST:]PORT", help="With --follow: a Foxglove WebSocket server "
        "there (host 127.0.0.1 unless given; port 0: a free one) publishing the pose, its "
        "covariance, the path and the LED map as the run goes (README, \"Tracking live\").")
    ] = None,
    height: HeightOption = None,
    tilt_max: TiltMaxOption = None,
    force: ForceOption = False,
    as_json: JsonOption = False,
) -> None:
    """Estimate the receiver's poses (world_T_rx) over BAG and write them in the TUM format,
    with every parameter of the receiver file (quadrant gains and dead cross included) and the
    LED map's luminaire radii; ends with the fit test (the model against the log at its noise
    level), run once the files are written. --measurement rss keeps the RSS sums and estimates
    every LED's gain along (not with --mode ekf). With --follow, BAG is a recording still
    being written, tracked as it grows (README, "Tracking live")."""
    from dataclasses import replace

    from qada_gtsam.factors.motion import motion_prior
    from qada_gtsam.pipelines.common import check_measurement
    from qada_gtsam.pipelines.track import check_level_floor, check_solver, track_fit, track_log
    from qada_gtsam.tools.bags import Topics
    from qada_gtsam.tools.trajectory_files import covariance_path, write_tum

    mode, motion, weighting, robust, measurement, lambertian_order, solver = plain(
        mode, motion, weighting, robust, measurement, lambertian_order, solver)
    faults_cli.check_robust(robust)
    rss = measurement_cli.rss_options(lambertian_order, power_sigma, gain_prior)
    check_measurement(measurement, mode)
    check_solver(solver, mode, robust, measurement)
    level_floor = level_floor_of(height, tilt_max)
    check_level_floor(level_floor, mode)
    if follow or idle_timeout_s is not None or out_bag is not None or foxglove is not None:
        from qada_gtsam.tools.follow_command import track_following

        return track_following(bag, leds, receiver, output, follow, idle_timeout_s, rss_topic,
                                force, as_json, out_bag=out_bag, foxglove=foxglove, imu=imu,
                                imu_topic=imu_topic,
                                refine_map=refine_map, solver=solver, mode=mode, motion=motion,
                                lag_s=lag_s, weighting=weighting, robust=robust,
                                measurement=measurement, rss=rss, level_floor=level_floor)
    refined_path = output.with_name(output.stem + ".refined-leds.yaml")
    if imu is not None and (mode == "epoch" or refine_map or robust != "none"
                            or measurement != "normdiff"
                            or motion != "constant-velocity" or weighting != "sigma"):
        raise ValueError("--imu serves --mode smooth, isam2, fixed-lag (GTSAM's preintegrated "
                         "IMU factors) and ekf (the inertial EKF) with the normalized "
                         "differences and sigma weighting, without --robust, --refine-map "
                         "or --motion (the IMU replaces the motion prior)")
    if refine_map:
        _check_refine_map(mode, motion, weighting, robust, measurement, solver)
    for target in (output, covariance_path(output), *([refined_path] if refine_map else [])):
        if target.exists() and not force:
            raise FileExistsError(f"{target} exists; choose another output or pass --force")
    # the topics it uses: an hour's IMU and ground truth were 8 of the 11 s of reading it
    data, (log, spec) = load_log(bag, leds, receiver, Topics(
        rss=rss_topic, ground_truth=None, imu=imu_topic if imu is not None else None))
    imu_track = log.imu  # (40 MB of an hour at 200 Hz)
    if not refine_map:  # the raw messages: the epochs hold what the trackers need
        log = None  # (2.4 KB per epoch of an hour-long log)
    survey = None
    with console.status(f"tracking ({mode}) ..."):
        if imu is not None:
            from qada_gtsam.imu.spec import load_imu
            from qada_gtsam.pipelines.track import track_log_inertial

            if imu_track is None:
                raise ValueError(f"{bag} has no IMU messages on {imu_topic}: give the topic with "
                                 "--imu-topic, or track without --imu")
            result = track_log_inertial(data, imu_track, spec, load_imu(imu), mode=mode,
                                        lag_s=lag_s, with_fit=False, solver=solver,
                                        level_floor=level_floor)
        elif refine_map:
            from qada_gtsam.config import write_yaml
            from qada_gtsam.pipelines.survey import refined_map_document, track_refining_map

            data.led_map.survey_covariances(position_std)  # the stds, before the work
            result, survey = track_refining_map(data, log, spec, data.led_map,
                                                position_std=position_std, with_fit=False,
                                                level_floor=level_floor)
            write_yaml(refined_map_document(survey, data.led_map), refined_path, overwrite=force)
        else:
            result = track_log(data, spec, mode=mode, weighting=weighting,
                               prior=motion_prior(motion), lag_s=lag_s, robust=robust,
                               measurement=measurement, rss=rss, solver=solver, with_fit=False,
                               level_floor=level_floor)
    if result.coverage == 0:
        raise typer.Exit(_fail("no epoch got a pose (fewer than 3 usable LEDs everywhere?): "
                               "nothing written"))
    written = write_tum(output, result.track(), covariances=result.kept_covariances(),
                        overwrite=force)
    if survey is not None:
        from qada_gtsam.pipelines.survey import refined_map_fit

        fit, fit_error = diagnostic("fit test", lambda: refined_map_fit(data, log, spec, survey))
    else:
        fit, fit_error = diagnostic("fit test", lambda: track_fit(data, spec, result))
    result = replace(result, fit=fit)
    summary = {"mode": mode, "epochs": int(data.stamps_ns.size), "coverage": result.coverage,
               "seconds": result.seconds, "ms_per_epoch": 1e3 * result.seconds / data.stamps_ns.size,
               "skipped": data.skipped, "unusable": data.unusable,
               "fit": fit_error if fit is None else fit.to_dict(),
               "latency_ms": None if result.latency is None else result.latency.to_dict(),
               "dark_rule_dropped": result.dark_rule_dropped, "withheld": result.withheld,
               "ambiguous": result.ambiguous, "curved": result.curved,
               "start_waited": result.start_waited,
               "considered_parameters": list(result.considered),
               "warnings": list(result.warnings),
               "written": [str(path) for path in written]
               + ([str(refined_path)] if refine_map else [])}
    if survey is not None:
        summary["survey"] = survey.to_dict()
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    if survey is not None:
        from qada_gtsam.tools.survey_commands import print_survey

        print_survey(survey, False)
    for warning in result.warnings:
        console.warning(warning)
    _print_fit(result.fit)
    if result.dark_rule_dropped:
        console.out(f"{result.dark_rule_dropped} LED observations left out: their weakest "
                    "quadrant was expected too close to the importer's dark rule, whose "
                    "selection biases them (README: what the trackers will not claim)")
    if result.withheld or result.ambiguous:
        console.out(f"{result.withheld} epochs withheld (their residuals fail the consistency "
                    f"test), {result.ambiguous} reported with a covariance covering a second "
                    "minimum")
    if result.start_waited:
        console.out(f"{result.start_waited} epochs before the tracker found a start it can "
                    "trust (3 agreeing per-epoch poses): no pose there")
    latency = result.latency
    console.out(f"{mode}: {summary['epochs']} epochs, coverage {result.coverage:.3f}, "
                f"{result.seconds:.1f} s ({summary['ms_per_epoch']:.2f} ms/epoch"
                + ("" if latency is None else
                   f"; update median {latency.median:.2f} ms, p99 {latency.p99:.2f} ms, "
                   f"first minute {latency.first_minute_median:.2f}, last minute "
                   f"{latency.last_minute_median:.2f}"
                   + ("" if latency.cpu is None else
                      f"; CPU {latency.cpu.first_minute_median:.2f} / "
                      f"{latency.cpu.last_minute_median:.2f}"))
                + "); wrote " + ", ".join(summary["written"]))


def _check_refine_map(mode: str, motion: str, weighting: str, robust: str, measurement: str,
                      solver: str) -> None:
    """--refine-map serves the batch smoother's case; refuse the rest before any work."""
    if mode != "smooth":
        raise ValueError(f"--refine-map needs --mode smooth (the {mode} tracker keeps the map "
                         "fixed): survey with qada survey, then track with the refined map")
    if (motion, weighting, robust, measurement, solver) != ("constant-velocity", "sigma", "none",
                                                            "normdiff", "auto"):
        raise ValueError("--refine-map runs the batch smoother with the constant-velocity "
                         "prior, sigma weighting and the normalized differences, without "
                         "--robust or --solver")


#: Display unit of each receiver parameter: (column heading, factor from SI).
_DISPLAY = {"um": ("um (mm)", 1e3), "vm": ("vm (mm)", 1e3), "h": ("h (mm)", 1e3),
            "gain_2": ("gain_2", 1.0), "gain_3": ("gain_3", 1.0), "gain_4": ("gain_4", 1.0),
            "gap": ("gap (um)", 1e6)}


def _parameter_table(result, title: str) -> Table:
    """The estimated parameters and their 1-sigma (gains relative to quadrant 1)."""
    names, std = result.observability.names, result.observability.std
    values = result.intrinsics.parameters_dict()
    table = Table(title=title)
    table.add_column("")
    for name in names:
        table.add_column(_DISPLAY[name][0], justify="right")
    table.add_row("estimate", *(f"{values[n] * _DISPLAY[n][1]:.4f}" for n in names))
    table.add_row("1-sigma", *(f"{s * _DISPLAY[n][1]:.4f}" for n, s in zip(names, std, strict=True)))
    return table


def _print_fit(fit) -> None:
    """The fit test's line: a warning on stderr when it fails, else on stdout."""
    if fit is None:
        return
    if fit.flagged:
        console.note(fit.summary(), style="yellow")
    else:
        console.out(fit.summary())


def _fail(message: str) -> int:
    """Say why the log gives no result (``error: ...``); its exit code, 2: the input's."""
    console.error(message)
    return 2
