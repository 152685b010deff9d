"""``qada evaluate`` (APE and RPE against ground truth, as evo computes them) and ``qada report``
(plots and a Markdown summary of a tracking run).

Each parses its options, reads files, calls the library (:mod:`qada_gtsam.trajectory_metrics`,
:mod:`qada_gtsam.tools.report`) and prints or writes; nothing is overwritten without ``--force``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools.console import Table
from qada_gtsam.tools.log_commands import (
    ForceOption,
    JsonOption,
    LedsOption,
    ReceiverOption,
    RssTopicOption,
    TruthTopicOption,
    load_log,
)

if TYPE_CHECKING:  # the library is imported by each command, so that --help stays fast
    from qada_gtsam.rss_log import PoseTrack


def ground_truth_of(source: Path, truth_topic: str = "/ground_truth/pose") -> PoseTrack:
    """Ground truth from a TUM file or from a bag's PoseStamped topic."""
    from qada_gtsam.tools.bags import Topics, read_bag
    from qada_gtsam.tools.trajectory_files import read_tum

    if source.is_file() and source.suffix in (".tum", ".txt"):
        return read_tum(source)
    log = read_bag(source, Topics(ground_truth=truth_topic))
    if log.ground_truth is None:
        raise ValueError(f"{source} has no ground truth on {truth_topic!r} (name it with "
                         "--gt-topic)")
    return log.ground_truth


def evaluate(
    trajectory: Annotated[Path, typer.Argument(help="Estimated trajectory, TUM.")],
    ground_truth: Annotated[Path, typer.Option("--ground-truth", help="A bag with ground truth, or "
                                               "a TUM file.")],
    align: Annotated[bool, typer.Option("--align", help="Umeyama SE(3) alignment first (evo's "
                                        "--align).")] = False,
    max_diff_s: Annotated[float, typer.Option("--max-diff", help="Largest stamp difference to "
                                              "associate poses, s.")] = 0.01,
    gt_topic: TruthTopicOption = "/ground_truth/pose",
    as_json: JsonOption = False,
) -> None:
    """APE and RPE of a trajectory against ground truth, as evo computes them (positions in m,
    angles in rad; RPE between consecutive poses)."""
    from qada_gtsam.tools.trajectory_files import read_tum
    from qada_gtsam.trajectory_metrics import evaluate_trajectory

    result = evaluate_trajectory(read_tum(trajectory), ground_truth_of(ground_truth, gt_topic),
                                 align=align, max_difference_s=max_diff_s)
    if as_json:
        print(json.dumps(result.to_dict(), indent=2))
        return
    table = Table(title=f"{trajectory.name} against {ground_truth.name} ({result.associated} poses"
                        f"{', aligned' if align else ''})")
    for column in ("", "rmse", "mean", "median", "std", "max"):
        table.add_column(column, justify="right")
    for label, stats in (("APE position (m)", result.ape_position),
                         ("APE orientation (rad)", result.ape_orientation),
                         ("RPE position (m)", result.rpe_position),
                         ("RPE orientation (rad)", result.rpe_orientation)):
        table.add_row(label, *(f"{getattr(stats, key):.5f}"
                               for key in ("rmse", "mean", "median", "std", "max")))
    console.show(table)
    if result.unmatched:
        console.note(f"{result.unmatched} estimated poses had no ground truth within "
                     f"{max_diff_s} s and were not evaluated")


def report(
    trajectory: Annotated[Path, typer.Argument(help="Estimated trajectory, TUM.")],
    bag: Annotated[Path, typer.Option("--bag", help="The bag it was estimated from (RSS, and ground "
                                      "truth when present).")],
    leds: LedsOption,
    receiver: ReceiverOption,
    output: Annotated[Path, typer.Option("-o", "--output", help="Folder for the PNG plots and "
                                         "report.md.")],
    calibration: Annotated[Path | None, typer.Option(
        help="Calibrated receiver YAML written by `qada calibrate` (its residual CSV is read "
        "from beside it).")] = None,
    rss_topic: RssTopicOption = "/qada/rss",
    gt_topic: TruthTopicOption = "/ground_truth/pose",
    force: ForceOption = False,
) -> None:
    """Plots (trajectory against ground truth, errors over time, RSS and SNR per LED, calibration
    residuals; with a map refined by qada survey, the surveyed against the refined LED
    positions) and a Markdown summary of a tracking run."""
    from qada_gtsam.config import load_led_map, read_yaml
    from qada_gtsam.tools.bags import Topics
    from qada_gtsam.tools.report import write_report

    data, (log, spec) = load_log(bag, leds, receiver, Topics(rss=rss_topic, ground_truth=gt_topic))
    from qada_gtsam.tools.calibration_files import residuals_path

    calibration_data = None
    if calibration is not None:
        residual_csv = residuals_path(calibration)
        calibration_data = (read_yaml(calibration), residual_csv if residual_csv.exists() else None)
    paths = write_report(output, trajectory, log, data, load_led_map(leds), spec,
                         calibration=calibration_data, map_document=read_yaml(leds),
                         overwrite=force)
    console.out(f"wrote {len(paths)} files to {output}: " + ", ".join(p.name for p in paths))
