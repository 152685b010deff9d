"""The ``qada`` command line: parses options, calls the library, prints or writes results."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from typer.core import TyperGroup

from qada_gtsam.tools import (
    console,
    evaluate_commands,
    log_commands,
    serve_command,
    simulate_command,
    survey_commands,
)
from qada_gtsam.tools.console import Table
from qada_gtsam.tools.failures import (
    bug_message,
    debug_requested,
    is_bad_input,
    one_line,
    set_debug,
    traceback_text,
)
from qada_gtsam.tools.studies import (
    as_built,
    calibration,
    comparison,
    consistency,
    figures,
    imu,
    measurements,
    pose,
    self_calibration,
    survey,
    trajectory,
)
from qada_gtsam.tools.studies.common import bound_app, montecarlo_app


class Interrupted(Exception):
    """Ctrl-C during a command (click would end it silently with exit code 130)."""


class _RootGroup(TyperGroup):
    """The ``qada`` group: an interrupt leaves a command as :class:`Interrupted`, for
    :func:`main` to say so."""

    def invoke(self, ctx: typer.Context):
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt as interrupt:
            raise Interrupted() from interrupt


app = typer.Typer(add_completion=False, no_args_is_help=True, cls=_RootGroup,
                  help="Pose estimation and self-calibration of QADA visible-light receivers.\n\n"
                  "Exit codes: 0 done, 1 an internal error (a bug in qada-gtsam), 2 bad input, "
                  "130 interrupted.")


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option(
        "--debug", help="On an error, print the traceback too (as QADA_DEBUG=1 does).")] = False,
) -> None:
    """Pose estimation and self-calibration of QADA visible-light receivers (metres, radians)."""
    set_debug(debug)


@app.command(short_help="Calibrate, track, evaluate and report on the sample bags in "
                        "datasets/bags.")
def demo(
    out: Annotated[Path, typer.Option("--out", help="Folder for the outputs.")] = Path("qada-demo"),
    force: Annotated[bool, typer.Option("--force", help="Replace earlier demo outputs.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the results as JSON.")] = False,
) -> None:
    """The main job on the sample bags in datasets/bags: calibrate the receiver on a bench log
    (poses unknown), track an office log with the calibrated and the design intrinsics, evaluate
    against ground truth (evo's APE/RPE, m and rad) and write a report."""
    from qada_gtsam.tools.demo import run_demo

    with console.status("demo ...") as update:
        outcome = run_demo(out, overwrite=force, status=lambda text: update(text + " ..."))
    if as_json:
        print(json.dumps(outcome.to_dict(), indent=2))
        return
    cal = outcome.calibration
    table = Table(title="Self-calibration on the bench log (poses unknown)")
    for column in ("", "um (mm)", "vm (mm)", "h (mm)"):
        table.add_column(column, justify="right")
    for label, values in (("true", cal["true"]), ("estimate", cal["estimate"])):
        table.add_row(label, *(f"{values[key] * 1e3:.4f}" for key in ("um", "vm", "h")))
    table.add_row("1-sigma", *(f"{value * 1e3:.4f}" for value in cal["std_m"]))
    console.show(table)
    console.out(f"km error {cal['km_error_m'] * 1e6:.2f} um, h error {cal['h_error_m'] * 1e6:.2f} um"
                  f"; fit test {_fit_cell(cal['fit'])}")
    track = Table(title="Office log against ground truth: APE (position, orientation) and RPE "
                        "(position, consecutive poses), RMSE")
    for column in ("mode", "intrinsics", "APE (m)", "APE (rad)", "RPE (m)", "coverage",
                   "time (s)"):
        track.add_column(column, justify="right", no_wrap=True)
    for row in outcome.tracking.values():
        track.add_row(row["mode"], row["intrinsics"], f"{row['ape']['position_m']['rmse']:.4f}",
                      f"{row['ape']['orientation_rad']['rmse']:.4f}",
                      f"{row['rpe']['position_m']['rmse']:.4f}", f"{row['coverage']:.3f}",
                      f"{row['seconds']:.1f}")
    console.show(track)
    console.out("fit test (chi2/dof): " + "; ".join(
        f"{row['mode']} {row['intrinsics']} {_fit_cell(row['fit'])}"
        for row in outcome.tracking.values()))
    console.out(f"wrote {len(outcome.written)} files to {out} (report: {out / 'report' / 'report.md'}) "
                  f"in {outcome.seconds:.1f} s")


def _fit_cell(fit: dict) -> str:
    """``chi2/dof`` and the verdict of a fit test (``FitTest.to_dict``)."""
    if fit["noise_source"] == "unknown":
        return "not tested"
    return f"{fit['chi2_per_dof']:.2f} {'FAILS' if fit['flagged'] else 'passes'}"


@app.command(short_help="Speed and scale: calibration, poses/s, streaming latency, Monte "
                        "Carlo, long logs.")
def bench(
    quick: Annotated[bool, typer.Option("--quick", help="Seconds instead of minutes (NT up to 64, "
                                        "short logs, few trials).")] = False,
    dense_max_nt: Annotated[int | None, typer.Option(
        help="Largest NT the dense reference runs (beyond, its time is extrapolated); default "
        "256, 16 with --quick.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the random draws.")] = 0,
    long_durations: Annotated[str | None, typer.Option(
        help="Lengths of the long logs, s, comma-separated; default 60,300,3600 (4,8 with "
        "--quick). The hour alone takes about 15 minutes.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the results as JSON.")] = False,
) -> None:
    """Speed and scale, side by side in one process: calibration against the paper's dense
    Gauss-Newton (s per solve), pose throughput against OpenCV (poses/s), streaming latency (ms per
    epoch), Monte Carlo on 1 and 2 processes (trials/s), and long logs (an hour at 50 Hz through
    every tracking mode, each in its own process). BENCHMARKS.md has a full run."""
    from qada_gtsam.benchmarks.suite import run_benchmarks

    durations = None
    if long_durations:
        try:
            durations = [float(value) for value in long_durations.split(",")]
        except ValueError:
            raise ValueError(f"--long-durations takes seconds separated by commas, got "
                             f"{long_durations!r}") from None
    with console.status("benchmarks ...") as update:
        result = run_benchmarks(quick, dense_max_nt=dense_max_nt, seed=seed,
                                long_durations=durations,
                                status=lambda text: update(text + " ..."))
    if as_json:
        print(json.dumps(result, indent=2))
        return
    scaling = Table(title="Calibration: GTSAM against dense Gauss-Newton with pinv (eq. 27), s per solve")
    for column in ("NT", "ours (s)", "dense (s)", "ratio", "max |dk| (m)"):
        scaling.add_column(column, justify="right")
    for row in result["calibration_scaling"]["rows"]:
        dense = row.get("dense_s")
        scaling.add_row(str(row["nt"]), f"{row['ours_s']:.3f}",
                        "-" if dense is None else f"{dense:.3f}",
                        "-" if dense is None else f"{dense / row['ours_s']:.1f}",
                        "-" if dense is None else f"{row['max_intrinsics_difference_m']:.1e}")
    console.show(scaling)
    targets = Table(title="Targets (issue 8)")
    for column in ("quantity", "value", "target", "met"):
        targets.add_column(column, justify="right")
    for target in result["targets"]:
        targets.add_row(f"{target['section']}.{target['key']}", f"{target['value']:.3g}",
                        target["target"], "yes" if target["met"] else "NO")
    console.show(targets)
    pose = result["pose_throughput"]
    console.out(f"poses/s: ours {pose['ours_per_s']:.0f}, batched {pose['batched_per_s']:.0f}, "
                  f"SQPnP {pose['sqpnp_per_s']:.0f}, ITERATIVE {pose['iterative_per_s']:.0f}")
    long = Table(title="Long logs (50 Hz office, 5 W): qada track wall time (s), update median "
                       "first/last minute (ms), peak memory (MB)")
    for column in ("log", "import (s)", *("smooth", "isam2", "fixed-lag", "ekf"), "graph smooth"):
        long.add_column(column, justify="right")
    for row in result["long_logs"]["rows"]:
        cells = []
        for mode in ("smooth", "isam2", "fixed-lag", "ekf"):
            run, latency = row[mode], row[mode]["latency_ms"]
            cells.append(f"{run['command_s']:.1f}" + ("" if latency is None else
                         f" ({latency['first_minute_median']:.2f}/"
                         f"{latency['last_minute_median']:.2f})") + f" {run['peak_mb']:.0f}MB")
        graph = row.get("smooth_graph")
        long.add_row(f"{row['duration_s']:g} s", f"{row['import']['seconds']:.1f}", *cells,
                     "-" if graph is None else f"{graph['command_s']:.1f} "
                     f"({graph['speedup_batched']:.0f}x slower)")
    console.show(long)
    built = result["as_built_calibration"]
    console.out(f"bench calibration, {built['poses']} poses (min of {built['repeats']}): paper "
                  f"{built['paper_s']:.2f} s, as-built {built['as_built_s']:.2f} s "
                  f"({built['time_ratio']:.2f}x)")


app.command(short_help="Simulate a scenario into a bag with ground truth, optionally faulty "
                        "or as built.")(simulate_command.simulate)
app.command(short_help="Estimate the receiver's parameters from a bench or a moving log, poses "
                        "unknown.")(log_commands.calibrate)
app.command(short_help="Estimate the receiver's poses over a bag and write a TUM trajectory."
            )(log_commands.track)
app.command(short_help="Track a live Zenoh RSS stream, publish poses as ROS 2 CDR "
                        "(zenoh-bridge-ros2dds).")(serve_command.serve)
app.command(short_help="APE and RPE of a trajectory against ground truth, as evo computes them."
            )(evaluate_commands.evaluate)
app.command(short_help="Plots and a Markdown summary of a tracking run.")(evaluate_commands.report)
app.command(short_help="Refine a surveyed LED map from moving logs.")(survey_commands.survey)
#: The study commands: (group, name, one line for the group's --help, the command).
_STUDY_COMMANDS = (
    (bound_app, "calibration", "Bounds on the intrinsics over random bench pose draws (rCRB, rMCRB).",
     calibration.bound_calibration),
    (montecarlo_app, "calibration", "Bench self-calibration RMSE beside its bounds.",
     calibration.montecarlo_calibration),
    (montecarlo_app, "measurements", "Normalized differences against raw RSS on the same bench draws.",
     measurements.montecarlo_measurements),
    (bound_app, "pose", "Bounds on the pose along the office path, intrinsics known.",
     pose.bound_pose),
    (bound_app, "survey", "The Cramer-Rao bound of surveying the LED map from a log.",
     survey_commands.bound_survey),
    (montecarlo_app, "pose", "Per-epoch pose RMSE on the office path beside its bounds.",
     pose.montecarlo_pose),
    (montecarlo_app, "trajectory", "Every tracking mode on simulated office logs: RMSE, coverage, ms/epoch.",
     trajectory.montecarlo_trajectory),
    (montecarlo_app, "as-built", "Receivers as built: the paper's model against the as-built one.",
     as_built.montecarlo_as_built),
    (montecarlo_app, "survey", "LED map refinement from simulated logs against its survey.",
     survey.montecarlo_survey),
    (montecarlo_app, "imu", "The constant-velocity smoother against the inertial one, with a blackout.",
     imu.montecarlo_imu),
    (montecarlo_app, "extrinsic", "Receiver-IMU extrinsic calibration: errors against reported std.",
     imu.montecarlo_extrinsic),
    (montecarlo_app, "self-calibration", "Calibrate from a moving log, then track: NEES per mode, h error.",
     self_calibration.montecarlo_self_calibration),
    (montecarlo_app, "consistency", "Boresight bias, NEES and RMSE of every mode per power.",
     consistency.montecarlo_consistency),
)
for _group, _name, _short_help, _command in _STUDY_COMMANDS:
    _group.command(_name, short_help=_short_help)(_command)
app.add_typer(bound_app, name="bound")
app.add_typer(montecarlo_app, name="montecarlo")
app.command(short_help="The proposed estimators against PnP and BAS (Fig. 5a and Fig. 7)."
            )(comparison.compare)
app.command(short_help="Regenerate a figure of the paper's section 4 (CSV, PNG, JSON)."
            )(figures.reproduce)


#: BLAS threads of a command unless the environment sets them: the work is batches of small
#: matrices and banded solves, where OpenBLAS's threads only contend (on 2 cores with another job
#: running, the 60 s log's banded smoother took 5.0 s with 2 threads and 1.4 s with 1).
BLAS_THREADS = "1"


def _usage_error(exc: typer.TyperException) -> str:
    """A click error (an unknown option, a value outside its choices) as one line."""
    context = getattr(exc, "ctx", None)
    message = one_line(exc.format_message())
    return message if context is None else f"{message} (see {context.command_path} --help)"


def main(args: list[str] | None = None) -> None:
    """Entry point: runs a command and ends with its exit code.

    0 done; 2 bad input, said in one line (an option, a file, a log:
    :func:`~qada_gtsam.tools.failures.is_bad_input`); 1 an internal error, one line saying it is
    a bug and where; 130 interrupted, one line, the files written before it kept. ``--debug``
    or ``QADA_DEBUG=1`` print the traceback of an error as well.
    """
    import os

    for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(variable, BLAS_THREADS)  # before numpy is imported by a command
    set_debug(False)
    try:
        code = app(args=args, prog_name="qada", standalone_mode=False)
    except typer.TyperException as exc:  # typer's: an unknown option, a value not among choices
        if type(exc).__name__ != "NoArgsIsHelpError":  # that one printed the help already
            console.error(_usage_error(exc))
        sys.exit(exc.exit_code)
    except typer.Abort:  # typer's own interrupt (Ctrl-C or end of input at a prompt)
        console.note("interrupted: the files written before it are kept")
        sys.exit(130)
    except Interrupted as exc:
        if debug_requested():
            sys.stderr.write(traceback_text(exc.__cause__ or exc))
        console.note("interrupted: the files written before it are kept")
        sys.exit(130)
    except Exception as exc:
        if debug_requested():
            sys.stderr.write(traceback_text(exc))
        if is_bad_input(exc):
            console.error(str(exc))
            sys.exit(2)
        console.error(bug_message(exc))
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
