"""``qada montecarlo consistency``: every tracking mode's bias along the boresight and NEES
against the truth on simulated office logs at several powers (issue 24)."""

from __future__ import annotations

import json
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools.studies.common import JsonOption, SeedOption, TrialsOption, run_with_progress


def montecarlo_consistency(
    powers: Annotated[str, typer.Option(help="LED powers Pt, W, comma-separated.")] = "5,1,0.5",
    trials: TrialsOption = 8,
    seed: SeedOption = 0,
    duration_s: Annotated[float, typer.Option(help="Log duration, s (office circle, 50 Hz).")] = 20.0,
    modes: Annotated[str, typer.Option(help="Tracking modes, comma-separated.")] =
        "epoch,smooth,isam2,fixed-lag,ekf",
    noise_known: Annotated[bool, typer.Option(
        "--noise-known/--noise-unknown",
        help="Whether the receiver file states noise_std (else the log's dark quadrants).")] = True,
    as_json: JsonOption = False,
) -> None:
    """Honest covariances: per power and mode, the bias along the boresight, NEES and RMSE."""
    from qada_gtsam.experiments.consistency_study import (
        ConsistencyStudy,
        run_consistency_study,
    )

    try:
        powers_w = tuple(float(value) for value in powers.split(","))
    except ValueError:
        raise ValueError(f"--powers takes watts separated by commas, got {powers!r}") from None
    study = ConsistencyStudy(powers_w=powers_w, trials=trials, seed=seed, duration_s=duration_s,
                             modes=tuple(mode.strip() for mode in modes.split(",")),
                             noise_known=noise_known)
    result = run_with_progress("consistency logs", trials * len(powers_w),
                               lambda tick: run_consistency_study(study, tick))
    if as_json:
        print(json.dumps(result, indent=2))
        return
    table = console.Table(title=f"Consistency against the truth: {trials} office logs of "
                                f"{duration_s:g} s per power (seed {seed})")
    for column in ("power (W)", "mode", "failed", "coverage", "boresight bias (mm)",
                   "bias / std", "t across logs", "mean NEES (6)", "NEES in 95% band",
                   "RMSE (cm)", "withheld", "meets"):
        table.add_column(column, justify="right")
    for power, per_mode in result["summary"].items():
        for mode, entry in per_mode.items():
            verdict = result["acceptance"][power][mode]
            met = "yes" if all(verdict.values()) else "NO: " + ", ".join(
                name for name, ok in verdict.items() if not ok)
            if "nees_mean" not in entry:
                table.add_row(power, mode, str(entry["failed"]), "", "", "", "", "", "", "", "",
                              met)
                continue
            table.add_row(power, mode, str(entry["failed"]), f"{entry['coverage']:.3f}",
                          f"{entry['boresight_bias_mm']:+.2f}", f"{entry['bias_over_std']:+.3f}",
                          f"{entry['bias_t']:+.2f}", f"{entry['nees_mean']:.2f}",
                          f"{entry['nees_in_band']:.3f}", f"{entry['position_rmse_cm']:.2f}",
                          str(entry["withheld"]), met)
    console.show(table)
    for power, per_mode in result["summary"].items():
        for mode, entry in per_mode.items():
            for failure in entry.get("failures", []):
                console.warning(f"{power} W, {mode}: a log failed: {failure}")
