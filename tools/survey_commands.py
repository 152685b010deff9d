"""``qada survey``: refine a surveyed LED map from moving logs (the LED map as installed)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools.console import Table
from qada_gtsam.tools.floor_options import HeightOption, TiltMaxOption, level_floor_of
from qada_gtsam.tools.log_commands import (
    ForceOption,
    ImuOption,
    ImuTopicOption,
    JsonOption,
    LedsOption,
    ReceiverOption,
    RssTopicOption,
    TruthTopicOption,
    load_log,
)

PositionStdOption = Annotated[float | None, typer.Option(
    "--position-std", help="Survey std per axis, m, for LEDs whose map entry states no "
    "position_std or position_covariance.")]


def print_survey(result, as_json: bool) -> None:
    """Per LED the correction, its std and the epochs that saw it; the kept LEDs; the gauge."""
    if as_json:
        print(json.dumps(result.to_dict(), indent=2))
        return
    table = Table(title="LED map survey (mm)")
    for column in ("id", "dx", "dy", "dz", "std x", "std y", "std z", "epochs", ""):
        table.add_column(column, justify="right")
    for led in result.leds:
        table.add_row(str(led.led_id), *(f"{v * 1e3:.2f}" for v in led.correction),
                      *(f"{v * 1e3:.2f}" for v in led.std), str(led.epochs_seen),
                      "" if led.refined else "kept")
    console.show(table)
    if result.kept_led_ids:
        console.warning(f"kept at their surveyed positions (seen in too few epochs): "
                        f"LEDs {result.kept_led_ids}")
    if result.intrinsics is not None:
        import numpy as np

        values, std = result.intrinsics.as_vector(), np.sqrt(np.diag(result.intrinsics_covariance))
        console.out("receiver, estimated along (mm): " + ", ".join(
            f"{name} {value * 1e3:.4f} +- {sigma * 1e3:.4f}"
            for name, value, sigma in zip(("um", "vm", "h"), values, std, strict=True)))
    held = [mode.name for mode in result.gauge if mode.held_by_priors]
    if result.gauge:
        console.out("gauge (bearings fix the map up to a similarity): "
                    + ", ".join(f"{mode.name} {mode.posterior_std * 1e3:.2f} mm (priors "
                                f"{mode.prior_std * 1e3:.2f}{_held_by(mode.holders)})"
                                for mode in result.gauge))
    print_weak_directions(result.weak_directions)
    if held:
        console.out(f"{len(held)} of {len(result.gauge)} similarity directions are held by the "
                    "survey's priors alone: the refined map is as good as the survey there "
                    "(add ground truth with --use-ground-truth, --height for a ground robot, "
                    "or control points with a tighter position_std)")


def _held_by(holders) -> str:
    """``, held by LEDs 1, 25 (90%)`` for a direction a few LEDs hold (else nothing)."""
    if not holders:
        return ""
    return (", held by LEDs " + ", ".join(str(led_id) for led_id, _ in holders)
            + f" ({100 * sum(share for _, share in holders):.0f}%)")


def print_weak_directions(weak) -> None:
    """One line: the directions of the map the log leaves to the priors."""
    if weak:
        console.out(f"the log leaves {len(weak)} directions of the map to the priors (it adds "
                    "under 10% to their information), weakest first: " + ", ".join(
                        f"{direction.posterior_rms_m * 1e3:.2f} mm RMS like "
                        f"{direction.closest_mode} ({100 * direction.similarity_share:.0f}% a "
                        f"similarity{_held_by(direction.holders)})" for direction in weak))


def survey(
    bags: Annotated[list[Path], typer.Argument(help="Bags of one installation (ROS 1 .bag, ROS 2 "
                                               "folders, .db3 or .mcap).")],
    leds: LedsOption,
    receiver: ReceiverOption,
    output: Annotated[Path, typer.Option("-o", "--output", help="Refined LED map YAML to write "
                                         "(each LED's position_covariance).")],
    position_std: PositionStdOption = None,
    calibrate: Annotated[bool, typer.Option(
        "--calibrate", help="Also estimate the receiver's um, vm, h (the paper's parameters, "
        "free) jointly with the map; an as-built receiver's gains and dead cross stay fixed.")] = False,
    use_ground_truth: Annotated[bool, typer.Option(
        "--use-ground-truth", help="The bags' ground-truth positions (motion capture) as priors "
        "on the poses: they fix the map's gauge.")] = False,
    ground_truth_std: Annotated[float, typer.Option(
        help="Std of the ground-truth positions, m.")] = 0.001,
    height: HeightOption = None,
    tilt_max: TiltMaxOption = None,
    imu: ImuOption = None,
    imu_topic: ImuTopicOption = "/imu",
    jobs: Annotated[int, typer.Option(
        "--jobs", min=1, help="Survey the bags on this many local worker processes (each bag's "
        "trajectory on a worker, the LED system here); 1: in this process.")] = 1,
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", help="Survey on the Dask cluster whose scheduler listens here "
        "(tcp://host:8786); its workers read the bags at the same paths.")] = None,
    rss_topic: RssTopicOption = "/qada/rss",
    gt_topic: TruthTopicOption = "/ground_truth/pose",
    force: ForceOption = False,
    as_json: JsonOption = False,
) -> None:
    """Smooth the logs jointly with the LED positions (bundle adjustment, each LED with a prior at
    its surveyed position) and write the refined map. LEDs seen in fewer than 50 epochs keep
    their surveyed positions and are named. Without ground truth the bearings fix the map only up
    to a similarity: the priors hold it, and the command says how much."""
    from qada_gtsam.config import load_led_map, write_yaml
    from qada_gtsam.pipelines.survey import refined_map_document, survey_logs
    from qada_gtsam.tools.bags import Topics

    if output.exists() and not force:
        raise FileExistsError(f"{output} exists; choose another output or pass --force")
    if not ground_truth_std > 0:
        raise ValueError(f"--ground-truth-std must be > 0 m, got {ground_truth_std}")
    level_floor = level_floor_of(height, tilt_max)
    surveyed = load_led_map(leds)
    surveyed.survey_covariances(position_std)  # fail before reading when no std is stated
    if jobs > 1 or scheduler is not None:
        if calibrate or use_ground_truth or imu is not None:
            raise ValueError("--jobs and --scheduler survey with the bearings, the motion prior "
                             "and --height: give them without --calibrate, --use-ground-truth "
                             "or --imu")
        result = _survey_distributed(bags, surveyed, receiver, position_std, level_floor, jobs,
                                     scheduler, rss_topic)
        write_yaml(refined_map_document(result, surveyed), output, overwrite=force)
        print_survey(result, as_json)
        if not as_json:
            console.out(f"wrote {output}")
        return
    imu_spec = None
    if imu is not None:
        from qada_gtsam.imu.spec import load_imu

        if len(bags) != 1 or use_ground_truth or calibrate:
            raise ValueError("--imu surveys one bag at a time, without --use-ground-truth or "
                             "--calibrate")
        imu_spec = load_imu(imu)
    logs, truths, spec = [], [], None
    for bag in bags:
        data, (log, spec) = load_log(bag, leds, receiver, Topics(
            rss=rss_topic, ground_truth=gt_topic if use_ground_truth else None,
            imu=imu_topic if imu is not None else None))
        if imu is not None and log.imu is None:
            raise ValueError(f"{bag} has no IMU messages on {imu_topic}: give the topic with "
                             "--imu-topic, or survey without --imu")
        if use_ground_truth and log.ground_truth is None:
            raise ValueError(f"{bag} has no ground truth on {gt_topic}: drop --use-ground-truth "
                             "or give the topic with --gt-topic")
        logs.append(data)
        truths.append(log.ground_truth)
    with console.status("surveying ..."):
        result = survey_logs(logs, spec, surveyed, position_std=position_std,
                             ground_truths=truths if use_ground_truth else None,
                             ground_truth_std=ground_truth_std, calibrate=calibrate,
                             level_floor=level_floor,
                             imu=None if imu is None else (log.imu, imu_spec))
    write_yaml(refined_map_document(result, surveyed), output, overwrite=force)
    print_survey(result, as_json)
    if not as_json:
        console.out(f"wrote {output}")


def _survey_distributed(bags, surveyed, receiver, position_std, level_floor, jobs: int,
                        scheduler: str | None, rss_topic: str):
    """``qada survey --jobs N`` / ``--scheduler ADDRESS``
    (:mod:`~qada_gtsam.smoothing.distributed_survey`)."""
    from dask.distributed import Client, LocalCluster

    from qada_gtsam.config import load_receiver
    from qada_gtsam.smoothing.distributed_survey import dask_parts, survey_distributed
    from qada_gtsam.tools.bag_source import BagLogSource

    for bag in bags:
        if not bag.exists():
            raise FileNotFoundError(f"{bag} does not exist")
    spec = load_receiver(receiver)
    sources = [BagLogSource(str(bag.resolve()), rss_topic) for bag in bags]
    with console.status(f"surveying {len(bags)} bags on "
                        + (scheduler if scheduler is not None else f"{jobs} local workers")
                        + " ..."):
        if scheduler is not None:
            try:
                client = Client(scheduler, timeout=30)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ValueError(f"no Dask scheduler answered at {scheduler} ({exc}): start one "
                                 "(dask scheduler) with workers, or survey with --jobs N") from exc
            with client:
                return survey_distributed(dask_parts(client, sources, spec, surveyed,
                                                     position_std=position_std,
                                                     level_floor=level_floor), surveyed,
                                          position_std=position_std)
        with (LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                           dashboard_address=None) as cluster, Client(cluster) as client):
            return survey_distributed(dask_parts(client, sources, spec, surveyed,
                                                 position_std=position_std,
                                                 level_floor=level_floor), surveyed,
                                      position_std=position_std)


def bound_survey(
    bag: Annotated[Path, typer.Argument(help="A bag (ROS 1 .bag, ROS 2 folder, .db3 or .mcap).")],
    leds: LedsOption,
    receiver: ReceiverOption,
    position_std: PositionStdOption = None,
    height: HeightOption = None,
    tilt_max: TiltMaxOption = None,
    rss_topic: RssTopicOption = "/qada/rss",
    as_json: JsonOption = False,
) -> None:
    """The Cramer-Rao bound of surveying the map from this log: the LEDs' 3-D RMS error and the
    trajectory's position RMS an unbiased survey cannot beat (the log's information, the motion
    prior and the map's survey priors), at the survey's estimate, and the similarity directions
    of the map the log leaves to the priors."""
    import numpy as np

    from qada_gtsam.config import load_led_map
    from qada_gtsam.pipelines.survey import survey_with_bound
    from qada_gtsam.tools.bags import Topics

    level_floor = level_floor_of(height, tilt_max)
    surveyed = load_led_map(leds)
    covariances = surveyed.survey_covariances(position_std)  # before reading: a std is stated
    data, (_, spec) = load_log(bag, leds, receiver, Topics(rss=rss_topic, ground_truth=None,
                                                           imu=None))
    with console.status("surveying and bounding ..."):
        result, bound = survey_with_bound(data, spec, surveyed, position_std=position_std,
                                          level_floor=level_floor)
    seen = [row for row, led in enumerate(result.leds) if led.epochs_seen > 0]
    prior_rms = float(np.sqrt(np.mean([np.trace(covariances[row]) for row in seen])))
    if as_json:
        print(json.dumps({"bound": bound.to_dict(), "prior_led_rms_m": prior_rms,
                          "survey": result.to_dict()}, indent=2))
        return
    console.out(f"{bag}: the survey's Cramer-Rao bound at its estimate: the {len(bound.led_ids)} "
                f"seen LEDs' 3-D RMS error {bound.led_rms_m * 1e3:.2f} mm (their survey's "
                f"{prior_rms * 1e3:.2f} mm), the trajectory's position RMS "
                f"{bound.position_rms_m * 1e3:.2f} mm")
    print_weak_directions(bound.weak_directions)
