"""``qada montecarlo survey``: refining a surveyed LED map from simulated logs
(:func:`~qada_gtsam.experiments.survey_study.run_survey_study`).

Each command parses its options, calls the study and prints its tables or JSON.
"""

from __future__ import annotations

import json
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

#: The summary's rows beside the bound, in both scenarios' tables.
_BOUND_ROWS = (
        ("led_rms_bound", "LED 3-D RMS, Cramer-Rao bound (mm)", 1e3),
        ("position_rms_bound", "position RMS, Cramer-Rao bound (cm)", 100),
        ("led_error_over_bound", "LED refined error / bound", 1),
        ("ape_refined_over_bound", "APE refined / position bound", 1),
        ("led_error_ratio", "refined / survey LED error", 1),
        ("ape_ratio_to_exact", "APE refined / exact", 1),
)


def montecarlo_survey(
    trials: TrialsOption = 20,
    seed: SeedOption = 0,
    duration_s: Annotated[float, typer.Option(help="Log duration, s (50 Hz).")] = 20.0,
    power_w: Annotated[float, typer.Option(help="LED power Pt, W (> 0).")] = 5.0,
    map_std: Annotated[float, typer.Option(help="Survey error per axis, m (0: the exact map, "
                                           "stated as 5 mm).")] = 0.005,
    use_ground_truth: Annotated[bool, typer.Option(
        "--use-ground-truth", help="The logs' poses as position priors (motion capture).")] = False,
    ground_truth_std: Annotated[float, typer.Option(help="Their std, m.")] = 0.001,
    path: Annotated[str, typer.Option(
        help="circle (the paper's office circle) or ground-robot (a figure eight at 0.30 m).")
    ] = "circle",
    height_std: Annotated[float | None, typer.Option(
        help="With --path ground-robot: qada survey --height 0.30+-STD (m) in the survey and "
        "the tracking.")] = None,
    control_points: Annotated[int, typer.Option(
        help="LEDs surveyed as control points (the farthest apart first).")] = 0,
    control_std: Annotated[float, typer.Option(help="Their survey std per axis, m.")] = 0.001,
    imu: Annotated[str | None, typer.Option(
        help="An IMU file (e.g. datasets/imu/mems_200hz.yaml): the logs carry its stream, and "
        "the survey, the bound and the tracking use it.")] = None,
    scenario: Annotated[str, typer.Option(
        help="office (one office log per trial) or hall (--logs ground-robot logs of the "
        "200-LED hall per trial, surveyed together; --path, --imu, --control-points and "
        "--use-ground-truth are the office's).")] = "office",
    logs: Annotated[int, typer.Option(help="With --scenario hall: logs per trial.")] = 4,
    jobs: Annotated[int, typer.Option(
        help="With --scenario hall: survey on a local Dask cluster of this many worker "
        "processes (0: in this process).")] = 0,
    as_json: JsonOption = False,
) -> None:
    """Refine a surveyed LED map from simulated office logs (qada survey's job) over --trials
    seeds: the refined LEDs' error against the survey's, their reported std against their
    actual error, and the smoother's APE with the exact, surveyed and refined maps; each beside
    the survey's Cramer-Rao bound. --scenario hall: the hall's map from several logs."""
    from qada_gtsam.experiments.survey_study import SurveyStudy, run_survey_study

    if scenario == "hall":
        _montecarlo_hall(trials, seed, logs, duration_s, power_w, map_std, height_std, jobs,
                         as_json, office_only=(imu is not None or control_points > 0
                                               or use_ground_truth or path != "circle"))
        return
    if scenario != "office":
        raise ValueError(f"--scenario is office or hall, got {scenario!r}")
    study = SurveyStudy(trials=trials, seed=seed, duration_s=duration_s, power_w=power_w,
                        map_std=map_std, use_ground_truth=use_ground_truth,
                        ground_truth_std=ground_truth_std, path=path, height_std=height_std,
                        control_points=control_points, control_std=control_std, imu=imu)
    result = run_with_progress("survey trials", trials, lambda tick: run_survey_study(study, tick))
    _show(result, as_json, f"LED map survey: {trials} trials of {duration_s:g} s, survey error "
                           f"{map_std * 1e3:g} mm per axis", (
        ("ape_exact", "APE, exact map (cm)", 100),
        ("ape_surveyed", "APE, surveyed map (cm)", 100),
        ("ape_refined", "APE, refined map (cm)", 100),
        ("led_rms_before", "LED 3-D RMS error, survey (mm)", 1e3),
        ("led_rms_after", "LED 3-D RMS error, refined (mm)", 1e3),
        ("led_rms_reported", "LED 3-D RMS reported std (mm)", 1e3),
        *_BOUND_ROWS,
        ("actual_over_reported", "LED actual / reported", 1),
        ("survey_over_smooth_time", "survey time / smooth time", 1)))


def _show(result: dict, as_json: bool, title: str, rows) -> None:
    """The study's JSON, or its summary's ``rows`` (key, label, scale) as a table."""
    if as_json:
        print(json.dumps(result, indent=2))
        return
    summary = result["summary"]
    table = Table(title=title)
    table.add_column("")
    table.add_column("value", justify="right")
    for key, label, scale in rows:
        table.add_row(label, f"{summary[key] * scale:.3g}")
    console.show(table)


def _montecarlo_hall(trials: int, seed: int, logs: int, duration_s: float, power_w: float,
                     map_std: float, height_std: float | None, jobs: int, as_json: bool, *,
                     office_only: bool) -> None:
    """``--scenario hall`` (:func:`~qada_gtsam.experiments.hall_study.run_hall_study`)."""
    from qada_gtsam.experiments.hall_study import HallStudy, run_hall_study

    if office_only:
        raise ValueError("--path, --imu, --control-points and --use-ground-truth are the office "
                         "scenario's: leave them out with --scenario hall")
    study = HallStudy(trials=trials, seed=seed, logs=logs, duration_s=duration_s,
                      power_w=power_w, map_std=map_std, height_std=height_std, jobs=jobs)
    result = run_with_progress("hall trials", trials, lambda tick: run_hall_study(study, tick))
    _show(result, as_json, f"Hall survey: {trials} trials of {logs} logs x {duration_s:g} s, "
                           f"survey error {map_std * 1e3:g} mm per axis", (
        ("ape_exact", "APE, exact map (cm)", 100),
        ("ape_refined", "APE, refined map (cm)", 100),
        ("led_rms_before", "LED 3-D RMS error, survey (mm)", 1e3),
        ("led_rms_after", "LED 3-D RMS error, refined (mm)", 1e3),
        *_BOUND_ROWS,
        ("refined_leds", "LEDs refined per trial", 1),
        ("survey_s", "survey time, median (s)", 1)))
