"""The latency of ``qada track --follow``: from a message's write into a recording to its pose's
line in the TUM file, measured end to end with three actors.

``python -m qada_gtsam.tools.follow_latency [--duration-s 10] [--mode ekf] [--chunk-size B]
[--imu]``

1. ``qada track rec.mcap --follow --idle-timeout 3`` is started in its own process, before the
   recording exists;
2. once it has said it is following, a thread of this process writes a simulated office log
   (:func:`~qada_gtsam.simulated_logs.office_circle_log`, a seeded generator) into the mcap at
   the log's own pace (:func:`~qada_gtsam.tools.bags.live_writer.write_live`), noting the wall
   time after each message is flushed;
3. this process's main thread reads the TUM file every millisecond and notes when each pose's
   line appears.

The latency of an epoch is the second time minus the first (both ``time.time()`` on one
machine; the 1 ms polling adds at most 1 ms). Printed: the median and p99 over the epochs with a
pose (all, and after the trackers' start-up, :func:`startup_s`), the five slowest, and
OpenCV's SQPnP rate timed before and after in the same sitting
(:func:`~qada_gtsam.benchmarks.long_logs.sqpnp_yardstick`), so that the times can be compared
across machines. Afterwards the offline ``qada track`` of the finished file is run and its poses
compared with the live ones.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from qada_gtsam.benchmarks.timing import sqpnp_rate

#: The start-up left out of the second latency figure, s of log after the first pose: ISAM2
#: and the fixed-lag smoother re-solve the factors since their start at doubling intervals
#: for their first second (:mod:`~qada_gtsam.online.settle`), the last solve about 0.2 s, and
#: the epochs that queue behind it drain within the next 0.1 s; the EKF has no such start.
STARTUP_S = 1.5
#: With the IMU, ISAM2 and the fixed-lag smoother hold their first
#: :data:`~qada_gtsam.inertial.graph.WARMUP_S` of epochs for the warm-up's batch solve and
#: publish them at its end (:mod:`~qada_gtsam.inertial.graph_engine`); this much more is left
#: for that solve and the epochs queued behind it.
IMU_WARMUP_MARGIN_S = 0.5


def startup_s(mode: str, imu: bool) -> float:
    """The start-up left out of the second latency figure, s of log after the first pose."""
    if imu and mode != "ekf":
        from qada_gtsam.inertial.graph import WARMUP_S

        return WARMUP_S + IMU_WARMUP_MARGIN_S
    return STARTUP_S


def _stamp_ns(text: str) -> int:
    whole, _, fraction = text.partition(".")
    return int(whole) * 1_000_000_000 + int((fraction + "000000000")[:9])


def measure(duration_s: float = 10.0, mode: str = "ekf", chunk_size: int | None = None,
            seed: int = 3, folder: Path | None = None, imu: bool = False) -> dict:
    """Run the three actors (module docstring) and return the latencies (ms) and the check.

    Parameters
    ----------
    duration_s : float
        Length of the simulated log, s (50 Hz).
    mode : str
        ``isam2``, ``fixed-lag`` or ``ekf``.
    chunk_size : int, optional
        Chunk size of the recording, bytes (``None``: no chunks).
    seed : int
        Seed of the simulation's generator.
    folder : Path, optional
        Where the files go (default: a temporary folder, removed afterwards).
    imu : bool
        Record the shipped 200 Hz MEMS IMU's samples beside the RSS and follow with ``--imu``
        (the inertial EKF, or ISAM2 and the fixed-lag smoother on the inertial graph).
    """
    from qada_gtsam.config import save_led_map, save_receiver
    from qada_gtsam.simulated_logs import office_circle_log
    from qada_gtsam.tools.bags.live_writer import write_live
    from qada_gtsam.tools.trajectory_files import read_tum

    if folder is None:
        with tempfile.TemporaryDirectory() as scratch:
            return measure(duration_s, mode, chunk_size, seed, Path(scratch), imu)
    from qada_gtsam.benchmarks.inertial import sample_imu

    simulated = office_circle_log(np.random.default_rng(seed), duration_s=duration_s,
                                  imu=sample_imu() if imu else None)
    leds, receiver = folder / "office.leds.yaml", folder / "office.receiver.yaml"
    save_led_map(simulated.led_map, leds, overwrite=True)
    save_receiver(simulated.receiver, receiver, overwrite=True)
    recording, live = folder / "live.mcap", folder / "live.tum"
    for stale in (recording, live, folder / "live.cov.csv"):
        stale.unlink(missing_ok=True)
    rate_before = sqpnp_rate()
    command = [sys.executable, "-m", "qada_gtsam.tools.cli", "track", str(recording), "--leds",
               str(leds), "--receiver", str(receiver), "--mode", mode, "-o", str(live),
               "--follow", "--idle-timeout", "3", "--json"]
    if imu:
        from importlib.resources import files

        command[command.index("-o"):command.index("-o")] = [
            "--imu", str(files("qada_gtsam.datasets") / "imu" / "mems_200hz.yaml")]
    follower = subprocess.Popen(command, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    follower.stderr.readline()  # "following ...": the follower is up
    written: dict[int, float] = {}
    writer = threading.Thread(target=write_live, args=(recording, simulated.log), kwargs={
        "speed": 1.0, "chunk_size": chunk_size,
        "on_write": lambda _, stamp, wall: written.__setitem__(stamp, wall)})
    writer.start()
    seen: dict[int, float] = {}
    buffer = b""
    while not live.exists():
        time.sleep(0.001)
    with live.open("rb") as handle:
        while True:
            block = handle.read()
            now = time.time()
            if block:
                buffer += block
                *lines, buffer = buffer.split(b"\n")
                for line in lines:
                    if line and not line.startswith(b"#"):
                        seen.setdefault(_stamp_ns(line.split()[0].decode()), now)
            elif follower.poll() is not None:
                buffer += handle.read()  # what came between the last read and the exit
                for line in buffer.split(b"\n"):
                    if line and not line.startswith(b"#"):
                        seen.setdefault(_stamp_ns(line.split()[0].decode()), time.time())
                break
            else:
                time.sleep(0.001)
    writer.join()
    summary = json.loads(follower.stdout.read())
    rate_after = sqpnp_rate()
    offline = folder / "offline.tum"
    offline.unlink(missing_ok=True)
    subprocess.run([*command[:command.index("-o")], "-o", str(offline), "--force"],
                   env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}, check=True,
                   capture_output=True)
    a, b = read_tum(live), read_tum(offline)
    same = a.stamps_ns.tolist() == b.stamps_ns.tolist()
    gap = float(max(np.abs(a.world_t_rx - b.world_t_rx).max(),
                    np.abs(a.world_R_rx - b.world_R_rx).max())) if same else float("nan")
    stamps = np.array(sorted(seen), dtype=np.int64)
    latency = np.array([1e3 * (seen[stamp] - written[stamp]) for stamp in stamps])
    after = (stamps - stamps[0]) * 1e-9 >= startup_s(mode, imu)
    worst = np.argsort(latency)[-5:][::-1]
    return {"mode": mode + (" --imu" if imu else ""), "duration_s": duration_s,
            "chunk_size": chunk_size,
            "epochs_written": len(written), "poses": len(seen),
            "latency_ms": _spread(latency),
            "startup_s": startup_s(mode, imu),
            "latency_after_startup_ms": _spread(latency[after]),
            "worst_ms_at_s": [(round(float(latency[i]), 1),
                               round(float((stamps[i] - stamps[0]) * 1e-9), 2)) for i in worst],
            "follower_update_ms": summary.get("update_ms"),
            "same_stamps_as_offline": same, "largest_difference_to_offline": gap,
            "sqpnp_per_s": {"before": rate_before, "after": rate_after}}


def _spread(latency: np.ndarray) -> dict:
    """Median, p99 and largest of latencies (ms)."""
    return {"median": float(np.median(latency)), "p99": float(np.percentile(latency, 99)),
            "max": float(latency.max())}


def main(argv: list[str] | None = None) -> None:
    """The command line (module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration-s", type=float, default=10.0)
    parser.add_argument("--mode", default="ekf", choices=["isam2", "fixed-lag", "ekf"])
    parser.add_argument("--chunk-size", type=int, default=None)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--imu", action="store_true",
                        help="record the shipped IMU too and follow with --imu")
    args = parser.parse_args(argv)
    result = measure(args.duration_s, args.mode, args.chunk_size, args.seed, imu=args.imu)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
