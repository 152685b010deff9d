"""Long logs: office logs of a minute to an hour at 50 Hz, imported and tracked by the real
commands, each in its own process (so that its peak resident memory is its own; the jobs are
:mod:`qada_gtsam.tools.long_log_jobs`, beside the commands).

Per log: the import (``read_bag`` and ``log_epochs``, with every skip count), then ``qada track``
in each mode (wall time of the command, its estimation time, the per-epoch latency of the
streaming modes at the start and the end, wall and CPU, peak memory), the GTSAM-graph smoother
on the logs up to :data:`GRAPH_MAX_S` (same answer, and the speed-up), and the exponent of each
mode's time against the log length. ISAM2 and the fixed-lag smoother run once more with an
SQPnP yardstick timed between their updates (:func:`sqpnp_yardstick`): the last minute over the
first of the update, divided by the yardstick's, is their growth with the machine's drift taken
out (on a shared machine the first minute's median alone took 0.72 to 0.98 ms in runs of the
same hour-long log). Also a cut-off recording: a :data:`CUT_LOG_S` log's mcap cut at half its
size.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from qada_gtsam.benchmarks.timing import power_law_exponent

#: Log lengths of the full run, s (50 Hz office circle at 5 W).
LONG_LOG_DURATIONS = (60.0, 300.0, 3600.0)
#: Tracking modes timed on every log.
MODES = ("smooth", "isam2", "fixed-lag", "ekf")
#: Length of the log whose mcap is cut at half its size, s (the acceptance's 300 s).
CUT_LOG_S = 300.0
#: Longest log the GTSAM-graph smoother is run on (its time is 10 ms per epoch and more).
GRAPH_MAX_S = 300.0


def run_job(arguments: Sequence[str]) -> tuple[dict, float]:
    """Run a job of :mod:`qada_gtsam.tools.long_log_jobs` (the commands themselves, each in
    its own process); its JSON answer and the wall time, s."""
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "qada_gtsam.tools.long_log_jobs", *arguments],
                          capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"benchmark child {arguments[:2]} failed: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1]), wall




def _write_log(folder: Path, duration_s: float, seed: int) -> tuple[Path, Path, Path, int]:
    written, _ = run_job(["write", str(folder), str(duration_s), str(seed)])
    return (Path(written["bag"]), Path(written["leds"]), Path(written["receiver"]),
            written["epochs"])


def long_logs(durations: Sequence[float] = LONG_LOG_DURATIONS, *, seed: int = 0,
              cut_log_s: float = CUT_LOG_S,
              status: Callable[[str], None] = lambda text: None) -> dict:
    """The long-log study (module docstring)."""
    rows = []
    with tempfile.TemporaryDirectory() as temporary:
        folder = Path(temporary)
        for duration in durations:
            status(f"long logs: writing {duration:g} s")
            bag, leds, receiver, epochs = _write_log(folder, duration, seed)
            row: dict = {"duration_s": duration, "epochs": epochs,
                         "bag_mb": sum(f.stat().st_size for f in bag.iterdir()) / 1e6}
            status(f"long logs: importing {duration:g} s")
            row["import"], _ = run_job(["import", str(bag), str(leds), str(receiver)])
            solvers = [(mode, "auto") for mode in MODES]
            if duration <= GRAPH_MAX_S:
                solvers.append(("smooth", "graph"))
            for mode, solver in solvers:
                name = mode if solver == "auto" else "smooth_graph"
                status(f"long logs: {name} on {duration:g} s")
                output = folder / f"{name}_{int(duration)}.tum"
                answer, wall = run_job(["track", str(bag), str(leds), str(receiver), mode, solver,
                                       str(output)])
                row[name] = {"command_s": wall, **answer}
            row["drift"] = {}
            for mode in ("isam2", "fixed-lag"):  # against the yardstick in the same minutes
                status(f"long logs: {mode} with the SQPnP yardstick on {duration:g} s")
                row["drift"][mode], _ = run_job(["drift", str(bag), str(leds), str(receiver),
                                                mode])
            if "smooth_graph" in row:
                row["smooth_graph"]["speedup_batched"] = (row["smooth_graph"]["seconds"]
                                                          / row["smooth"]["seconds"])
                row["smooth_graph"]["difference"], _ = run_job([
                    "difference", str(folder / f"smooth_{int(duration)}.tum"),
                    str(folder / f"smooth_graph_{int(duration)}.tum")])
            rows.append(row)
        status("long logs: a cut-off recording")
        (folder / "cut").mkdir()
        bag, leds, receiver, cut_epochs = _write_log(folder / "cut", cut_log_s, seed)
        data = next(bag.glob("*.mcap")).read_bytes()
        cut = folder / "cut.mcap"
        cut.write_bytes(data[:len(data) // 2])
        recovered, _ = run_job(["import", str(cut), str(leds), str(receiver)])
    epochs = [row["epochs"] for row in rows]
    exponents = {}
    if len(rows) >= 2:
        exponents = {name: power_law_exponent(epochs, [row[name]["command_s"] for row in rows])
                     for name in MODES}
        exponents["smooth_estimation"] = power_law_exponent(
            epochs, [row["smooth"]["seconds"] for row in rows])
        exponents["import"] = power_law_exponent(epochs, [row["import"]["seconds"] for row in rows])
    latency_ratios = {mode: max(last_over_first(row[mode]["latency_ms"]) for row in rows)
                      for mode in ("isam2", "fixed-lag", "ekf")}
    cpu_ratios = {mode: max(last_over_first(row[mode]["latency_ms"]["cpu"]) for row in rows)
                  for mode in ("isam2", "fixed-lag", "ekf")}
    corrected = {mode: max(row["drift"][mode]["drift_corrected_last_over_first"]
                           for row in rows) for mode in ("isam2", "fixed-lag")}
    longest = rows[-1]
    return {"rows": rows, "exponents": exponents,
            "cut_off": {"duration_s": cut_log_s, "epochs_in_log": cut_epochs,
                        "epochs_read": recovered["epochs"],
                        "fraction_read": recovered["epochs"] / cut_epochs,
                        "unreadable_counted": recovered["skipped"].get("unreadable_messages", 0),
                        "note": recovered["broken_off"]},
            "smooth_exponent": exponents.get("smooth", float("nan")),
            "latency_last_over_first_max": max(latency_ratios.values()),
            "graph_speedup_min": min(row["smooth_graph"]["speedup_batched"] for row in rows
                                     if "smooth_graph" in row),
            "cut_off_fraction_read": recovered["epochs"] / cut_epochs,
            "latency_last_over_first": latency_ratios,
            "cpu_last_over_first": cpu_ratios,
            "drift_corrected_last_over_first": corrected,
            "drift_corrected_last_over_first_max": max(corrected.values()),
            "longest_import_s": longest["import"]["seconds"],
            "longest_smooth_command_s": longest["smooth"]["command_s"],
            "longest_smooth_peak_mb": longest["smooth"]["peak_mb"],
            "longest_isam2_median_ms": longest["isam2"]["latency_ms"]["median"],
            "longest_fixed_lag_median_ms": longest["fixed-lag"]["latency_ms"]["median"]}


def last_over_first(latency: dict) -> float:
    """Last-minute median update time over the first minute's."""
    return latency["last_minute_median"] / latency["first_minute_median"]




def sqpnp_yardstick(problems: int = 20, seed: int = 0) -> Callable[[], object]:
    """A fixed workload to time the machine with: OpenCV's SQPnP on ``problems`` office epochs
    (the rate BENCHMARKS.md states beside every absolute time)."""
    import cv2

    from qada_gtsam.benchmarks.pose_throughput import office_path_epochs
    from qada_gtsam.per_epoch.start import normalized_image_points

    epochs, receiver = office_path_epochs(2 * problems, seed)
    k = receiver.intrinsics.as_vector()
    prepared = [(np.ascontiguousarray(e.led_positions),
                 np.ascontiguousarray(normalized_image_points(e, k, receiver.aperture_radius)))
                for e in epochs[:problems]]
    return lambda: [cv2.solvePnP(o, i, np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
                    for o, i in prepared]


