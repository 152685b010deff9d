"""The jobs of the long-log benchmark (:mod:`qada_gtsam.benchmarks.long_logs`), each run in a
child process by ``python -m qada_gtsam.tools.long_log_jobs JOB ARGS...``, printing its answer
as one line of JSON: ``write`` a simulated office log as a bag, ``import`` it, ``track`` it with
``qada track`` itself, ``drift`` (an online tracker against the SQPnP yardstick), ``difference``
of two TUM files. They are here, beside the commands they run, so that the benchmarks import
nothing from the command line.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def write_job(folder: str, duration: str, seed: str, with_imu: str = "") -> dict:
    """A simulated office log of ``duration`` s (50 Hz, 5 W) as an mcap bag in ``folder``, with
    its LED map and receiver file; with ``with_imu`` (any text) also the shipped 200 Hz MEMS
    IMU's stream on /imu, and the IMU file's path in the answer."""
    from qada_gtsam.benchmarks.inertial import sample_imu, sample_imu_path
    from qada_gtsam.config import save_led_map, save_receiver
    from qada_gtsam.simulated_logs import office_circle_log
    from qada_gtsam.tools.bags import write_bag

    duration_s, where = float(duration), Path(folder)
    simulated = office_circle_log(np.random.default_rng([int(seed), int(duration_s)]),
                                  duration_s=duration_s,
                                  imu=sample_imu() if with_imu else None)
    name = f"office_{int(duration_s)}" + ("_imu" if with_imu else "")
    bag = write_bag(where / name, simulated.log, storage="mcap")
    leds, receiver = where / f"{name}.leds.yaml", where / "receiver.yaml"
    save_led_map(simulated.led_map, leds, overwrite=True)
    save_receiver(simulated.receiver, receiver, overwrite=True)
    return {"bag": str(bag), "leds": str(leds), "receiver": str(receiver),
            "epochs": len(simulated.log), "imu": str(sample_imu_path()) if with_imu else None}


def difference_job(first: str, second: str) -> dict:
    """Largest position and rotation difference of two TUM trajectories of the same stamps."""
    from qada_gtsam.tools.trajectory_files import read_tum

    a, b = read_tum(first), read_tum(second)
    rotation = np.einsum("kji,kjl->kil", a.world_R_rx, b.world_R_rx)
    angle = np.arccos(np.clip((np.trace(rotation, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    return {"max_position_m": float(np.max(np.linalg.norm(a.world_t_rx - b.world_t_rx, axis=1))),
            "max_rotation_rad": float(np.max(angle))}


def peak_mb() -> float:
    """This process's peak resident memory, MB: Linux's ``VmHWM`` (``ru_maxrss`` survives
    ``exec`` and would report the parent's peak when it was larger)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def import_job(bag: str, leds: str, receiver: str) -> dict:
    from qada_gtsam.config import load_led_map, load_receiver
    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.tools.bags import read_bag

    led_map, spec = load_led_map(leds), load_receiver(receiver)
    start = time.perf_counter()
    log = read_bag(bag)
    read_s = time.perf_counter() - start
    data = log_epochs(log, led_map, spec)
    return {"seconds": time.perf_counter() - start, "read_s": read_s, "epochs": len(data.epochs),
            "skipped": data.skipped, "unusable": data.unusable, "broken_off": log.broken_off,
            "peak_mb": peak_mb()}


def drift_job(bag: str, leds: str, receiver: str, mode: str) -> dict:
    """``mode`` (isam2 or fixed-lag) on a log as ``qada track`` runs it, with the SQPnP yardstick
    timed after every 50th update: the last minute over the first of the update and of the
    yardstick, and their quotient (the tracker's growth with the machine's drift taken out)."""
    from qada_gtsam.benchmarks.long_logs import last_over_first, sqpnp_yardstick
    from qada_gtsam.config import load_led_map, load_receiver
    from qada_gtsam.online.graph_tracker import track_online
    from qada_gtsam.online.update_clock import UpdateClock
    from qada_gtsam.pipelines.common import with_log_noise_level
    from qada_gtsam.pipelines.track import Latency
    from qada_gtsam.rss_log import log_epochs
    from qada_gtsam.tools.bags import read_bag

    spec = load_receiver(receiver)
    data = with_log_noise_level(log_epochs(read_bag(bag), load_led_map(leds), spec))
    clock = UpdateClock(len(data.epochs), sqpnp_yardstick())
    track_online(data.epochs, data.stamps_ns, spec, mode=mode, covariances=True, clock=clock)
    update = Latency.of(data.stamps_ns, clock.wall_ms, clock.cpu_ms)
    yardstick = Latency.of(data.stamps_ns, clock.yardstick_ms)
    growth, drift = last_over_first(update.to_dict()), last_over_first(yardstick.to_dict())
    return {"mode": mode, "update_ms": update.to_dict(), "yardstick_ms": yardstick.to_dict(),
            "update_last_over_first": growth, "yardstick_last_over_first": drift,
            "drift_corrected_last_over_first": growth / drift}


def track_job(bag: str, leds: str, receiver: str, mode: str, solver: str, output: str,
              imu: str = "") -> dict:
    """``qada track`` itself (with ``--imu imu`` when given), in this process; its JSON summary
    and the peak memory."""
    import contextlib
    import io

    from qada_gtsam.tools.cli import app

    captured = io.StringIO()
    with contextlib.redirect_stdout(captured), contextlib.suppress(SystemExit):
        app(["track", bag, "--leds", leds, "--receiver", receiver, "-o", output, "--mode", mode,
             "--solver", solver, "--force", "--json", *(["--imu", imu] if imu else [])],
            standalone_mode=False)
    summary = json.loads(captured.getvalue())
    return {"seconds": summary["seconds"], "ms_per_epoch": summary["ms_per_epoch"],
            "latency_ms": summary["latency_ms"], "peak_mb": peak_mb()}



def extrinsic_job(bag: str, leds: str, receiver: str, imu: str, solver: str,
                  output: str) -> dict:
    """``qada calibrate --imu --estimate-extrinsic`` itself, in this process, from the IMU file
    ``imu`` moved 3 deg and 2 cm off, with a time offset of 0 (written beside ``output``):
    its estimate, its time and the peak memory."""
    import contextlib
    import io
    from dataclasses import replace

    from qada_gtsam.config import write_yaml
    from qada_gtsam.imu.spec import load_imu
    from qada_gtsam.model import so3
    from qada_gtsam.tools.cli import app

    spec = load_imu(imu)
    guess = spec.rx_T_imu.copy()
    guess[:3, :3] = guess[:3, :3] @ so3.exp(np.radians(3.0) * np.array([[0.6, 0.0, 0.8]]))[0]
    guess[:3, 3] += 0.02 * np.array([0.6, -0.48, 0.64])
    start_file = Path(output).with_suffix(".start.yaml")
    write_yaml(replace(spec, rx_T_imu=guess, time_offset=0.0).to_dict(), start_file,
               overwrite=True)
    captured = io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stdout(captured), contextlib.suppress(SystemExit):
        app(["calibrate", bag, "--leds", leds, "--receiver", receiver, "--imu", str(start_file),
             "--estimate-extrinsic", "--solver", solver, "-o", output, "--force", "--json"],
            standalone_mode=False)
    seconds = time.perf_counter() - start
    return {"seconds": seconds, "estimate": json.loads(captured.getvalue()), "peak_mb": peak_mb()}


def survey_job(bag: str, leds: str, receiver: str, output: str) -> dict:
    """``qada survey`` itself, in this process, on the map ``leds`` moved by 1 cm per axis
    (seeded) and stated at ``--position-std 0.01``: its time, the peak memory and the refined
    LEDs' RMS error against the map it was given."""
    import contextlib
    import io

    from qada_gtsam.config import load_led_map, save_led_map

    exact = load_led_map(leds)
    moved = exact.with_positions(exact.positions + np.random.default_rng(27).normal(
        scale=0.01, size=exact.positions.shape))
    surveyed = Path(output).with_suffix(".surveyed.yaml")
    save_led_map(moved, surveyed, overwrite=True)
    from qada_gtsam.tools.cli import app

    captured = io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stdout(captured), contextlib.suppress(SystemExit):
        app(["survey", bag, "--leds", str(surveyed), "--receiver", receiver, "-o", output,
             "--position-std", "0.01", "--force", "--json"], standalone_mode=False)
    seconds = time.perf_counter() - start
    refined = load_led_map(output)
    return {"seconds": seconds, "peak_mb": peak_mb(),
            "refined_rms_error_m": float(np.sqrt(np.mean(np.sum(
                (refined.positions - exact.positions) ** 2, axis=1)))),
            "surveyed_rms_error_m": float(np.sqrt(np.mean(np.sum(
                (moved.positions - exact.positions) ** 2, axis=1))))}


if __name__ == "__main__":
    job, *arguments = sys.argv[1:]
    jobs = {"write": write_job, "import": import_job, "track": track_job, "drift": drift_job,
            "extrinsic": extrinsic_job, "survey": survey_job,
            "difference": difference_job}
    print(json.dumps(jobs[job](*arguments)))
