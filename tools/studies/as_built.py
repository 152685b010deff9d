"""``qada montecarlo as-built``: receivers as built, calibrated and tracked with both models
(:func:`~qada_gtsam.experiments.as_built_study.run_as_built_study`).

Each command parses its options, calls the study and prints its tables or JSON.
"""

from __future__ import annotations

import json
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools.console import Table
from qada_gtsam.tools.studies.common import (
    JobsOption,
    JsonOption,
    SeedOption,
    SnrOption,
    run_with_progress,
)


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
