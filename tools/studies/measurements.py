"""``qada montecarlo measurements``: the normalized differences against the raw RSS
(:func:`~qada_gtsam.experiments.measurement_tradeoff.run_tradeoff`).

Each command parses its options, calls the study and prints its tables or JSON.
"""

from __future__ import annotations

import json
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools.console import Table
from qada_gtsam.tools.studies.common import (
    DrawsOption,
    JsonOption,
    SeedOption,
    SnrOption,
    TrialsOption,
    run_with_progress,
)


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
