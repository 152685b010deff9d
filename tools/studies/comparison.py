"""``qada compare``: the proposed estimators against PnP and BAS in the settings of Fig. 5a and
Fig. 7 (:mod:`~qada_gtsam.experiments.comparison`).

Each command parses its options, calls the study and prints its tables or JSON.
"""

from __future__ import annotations

import json
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools.choices import (
    CompareFigures,
    plain,
)
from qada_gtsam.tools.console import Table
from qada_gtsam.tools.studies.common import (
    STATISTICS,
    JobsOption,
    JsonOption,
    SamplesOption,
    SchedulerOption,
    SeedOption,
    run_with_progress,
)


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
            table.add_column(STATISTICS[name].split(" (")[0], justify="right")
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
