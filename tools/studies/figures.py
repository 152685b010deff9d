"""``qada reproduce``: a figure of the paper's section 4
(:func:`~qada_gtsam.experiments.figures.compute_figure`).

Each command parses its options, calls the study and prints its tables or JSON.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools.studies.common import (
    JobsOption,
    SchedulerOption,
    SeedOption,
    run_with_progress,
)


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
