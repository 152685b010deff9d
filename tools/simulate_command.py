"""``qada simulate``: a scenario into a bag with ground truth, optionally faulty or as built.

It parses its options, calls the simulation and writes the bag and its LED map and receiver
files; nothing is overwritten without ``--force``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from qada_gtsam.tools import console
from qada_gtsam.tools import fault_options as faults_cli
from qada_gtsam.tools import receiver_options as receiver_cli
from qada_gtsam.tools.choices import BagFormat, Scenario, plain
from qada_gtsam.tools.log_commands import ForceOption, ImuOption, sidecar


def simulate(
    scenario: Annotated[Scenario, typer.Argument(help="paper_office (the office circle) or "
                                                 "paper_bench (a bench calibration log).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Bag to write (a folder for mcap "
                                         "and sqlite3, a .bag file for ros1).")],
    storage: Annotated[BagFormat, typer.Option("--format", help="Bag storage.")] = BagFormat.MCAP,
    power_w: Annotated[float, typer.Option(help="Office LED power Pt, W.")] = 5.0,
    duration_s: Annotated[float, typer.Option(help="Office log duration, s.")] = 60.0,
    path: Annotated[str, typer.Option(
        help="Office: circle (the paper's, at 1.2 m +- 0.2 m) or ground-robot (a figure eight "
        "at 0.30 m over a level floor, tilt under 2 degrees).")] = "circle",
    speed: Annotated[float, typer.Option(help="Mean speed along the path, m/s.")] = 0.5,
    rate_hz: Annotated[float, typer.Option(help="Office sample rate, Hz.")] = 50.0,
    wobble_deg: Annotated[float | None, typer.Option(
        help="Roll/pitch wobble amplitude, degrees (default 10 on the circle, 1.4 on the ground "
        "robot's path).")] = None,
    receiver: Annotated[Path | None, typer.Option(
        "--receiver", help="Office: the receiver as its user knows it (design intrinsics); "
        "default the scenario's.")] = None,
    true_intrinsics: Annotated[tuple[float, float, float] | None, typer.Option(
        help="Office: UM VM H (m) of the simulated receiver; default the receiver's.")] = None,
    poses: Annotated[int, typer.Option(min=2, help="Bench: receiver poses.")] = 8,
    epochs_per_pose: Annotated[int, typer.Option(min=1, help="Bench: samples per pose.")] = 5,
    snr_db: Annotated[float, typer.Option(help="Bench: effective SNR, dB.")] = 55.0,
    per_led: Annotated[bool, typer.Option("--per-led", help="One qada_msgs/QuadRss per LED "
                                          "instead of one QuadRssArray per epoch.")] = False,
    seed: Annotated[int, typer.Option(help="Seed of the random generator.")] = 0,
    power_sigma: faults_cli.PowerSigmaOption = 0.0,
    outlier_fraction: faults_cli.OutlierFractionOption = 0.0,
    outage: faults_cli.OutageOption = 0.0,
    outage_start: faults_cli.OutageStartOption = 0.5,
    aperture_block: faults_cli.ApertureBlockOption = 0.0,
    stamp_jitter_ms: faults_cli.StampJitterOption = 0.0,
    gaps: faults_cli.GapsOption = 0,
    gap_s: faults_cli.GapLengthOption = 1.0,
    quadrant_gains: receiver_cli.QuadrantGainsOption = None,
    quadrant_gap: receiver_cli.QuadrantGapOption = 0.0,
    led_radius: receiver_cli.LedRadiusOption = 0.0,
    imu: ImuOption = None,
    force: ForceOption = False,
) -> None:
    """Simulate a scenario into a bag with ground truth (/ground_truth/pose); the fault options
    make a faulty log (see ROBUSTNESS.md), the as-built options a real receiver (unequal
    quadrant gains, a dead cross) under extended luminaires.

    Next to the bag it writes <name>.leds.yaml (the LED map), <name>.receiver.yaml (the receiver
    as its user knows it: design intrinsics, ideal quadrants, noise level) and <name>.truth.yaml
    (the simulated receiver's true parameters, m; with --imu also the IMU's true biases at the
    start and the end). --imu (office) adds an IMU stream on /imu (its frame, its clock, lever
    arm, noise and bias random walk at the file's densities, initial biases drawn).
    """
    import numpy as np

    from qada_gtsam.config import load_receiver, save_led_map, save_receiver, write_yaml
    from qada_gtsam.faults import fault_generator
    from qada_gtsam.intrinsics import Intrinsics
    from qada_gtsam.simulated_logs import bench_log, office_circle_log
    from qada_gtsam.tools.bags import write_bag

    scenario, storage = plain(scenario, storage)
    rng = np.random.default_rng(seed)
    as_built = receiver_cli.as_built_truth(quadrant_gains, quadrant_gap, led_radius)
    faults = {"as_built": as_built, "power_sigma": power_sigma, "fault_rng": fault_generator(seed, 0),
              "faults": faults_cli.fault_settings(outage, outage_start, outlier_fraction,
                                                  aperture_block, stamp_jitter_ms, gaps, gap_s)}
    targets = [output] + [sidecar(output, kind) for kind in ("leds", "receiver", "truth")]
    existing = [str(t) for t in targets if t.exists()]
    if existing and not force:
        raise FileExistsError(f"{', '.join(existing)} exist(s); choose another output or pass --force")
    imu_spec = None
    if imu is not None:
        from qada_gtsam.imu.spec import load_imu

        if scenario != "paper_office":
            raise ValueError("--imu simulates a moving receiver: use it with paper_office")
        imu_spec = load_imu(imu)
    if scenario != "paper_office" and path != "circle":
        raise ValueError("--path chooses the office's path: use it with paper_office")
    if scenario == "paper_office":
        simulated = office_circle_log(
            rng, power_w=power_w, duration_s=duration_s, speed_m_s=speed, rate_hz=rate_hz,
            wobble_deg=wobble_deg, receiver=load_receiver(receiver) if receiver else None,
            path=path,
            true_intrinsics=Intrinsics(*true_intrinsics) if true_intrinsics else None,
            imu=imu_spec, **faults)
    elif scenario == "paper_bench":
        simulated = bench_log(rng, poses=poses, epochs_per_pose=epochs_per_pose, snr_db=snr_db,
                              **faults)
    else:
        raise ValueError(f"unknown scenario {scenario!r}: use paper_office or paper_bench")
    with console.progress(f"writing {output.name}") as tick:
        write_bag(output, simulated.log, storage=storage, per_led=per_led, overwrite=force,
                  progress=tick)
    save_led_map(simulated.led_map, targets[1], overwrite=force)
    save_receiver(simulated.receiver, targets[2], overwrite=force)
    write_yaml({"version": 1, "true_intrinsics": simulated.true_intrinsics.to_dict(),
                "true_parameters": simulated.true_intrinsics.parameters_dict(),
                "as_built": simulated.as_built.to_dict(),
                **({} if simulated.imu is None else {"imu_biases": {
                    "order": "gyroscope xyz (rad/s), accelerometer xyz (m/s^2)",
                    "start": simulated.imu.biases[0].tolist(),
                    "end": simulated.imu.biases[-1].tolist()}}),
                "scenario": scenario, "seed": seed}, targets[3], overwrite=force)
    console.out(f"wrote {output} ({len(simulated.log)} epochs, {storage}) and "
                f"{', '.join(str(t) for t in targets[1:])}")
