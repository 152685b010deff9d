"""The smoothers at scale with an IMU (issue 27): office logs of a minute to an hour at 50 Hz
with the shipped 200 Hz MEMS IMU, written as mcap and smoothed by the real ``qada track``, each
run in its own process (its time and peak resident memory its own; the jobs are
:mod:`qada_gtsam.tools.long_log_jobs`).

Per log: ``qada track --imu --mode smooth`` (the banded inertial smoother), on the logs up to
:data:`GRAPH_MAX_S` also with ``--solver graph`` (GTSAM's graph, the reference: the largest
position and rotation difference between the two), and the constant-velocity ``--mode smooth``
on the same log, and ``qada survey`` (the map moved by 1 cm per axis, stated at 1 cm) against it;
peak memory per epoch; the exponents of the wall times against the epochs.
On the logs of :data:`EXTRINSIC_DURATIONS`, ``qada calibrate --imu --estimate-extrinsic`` from a
guess 3 deg and 2 cm off with an offset of 0 (banded; on the logs up to ``graph_max_s`` also
GTSAM's graph, and the two estimates' difference in the graph's std). The OpenCV SQPnP rate
before and after states how fast the machine was.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

from qada_gtsam.benchmarks.long_logs import run_job
from qada_gtsam.benchmarks.timing import power_law_exponent, sqpnp_rate

#: Log lengths of the full run, s.
IMU_SCALE_DURATIONS = (60.0, 300.0, 3600.0)
#: Longest log the GTSAM-graph inertial smoother runs on (0.3 s per second of log and more).
GRAPH_MAX_S = 60.0
#: Log lengths of the extrinsic calibration's rows, s.
EXTRINSIC_DURATIONS = (60.0, 300.0, 600.0)


def _calibrate(folder: Path, written: dict, name: str, solver: str) -> dict:
    answer, wall = run_job(["extrinsic", written["bag"], written["leds"], written["receiver"],
                            written["imu"], solver, str(folder / f"{name}.yaml")])
    return {"command_s": wall, **answer}


def _difference_in_std(first: dict, second: dict) -> float:
    """The largest difference of two calibrations (rotation, lever arm, offset) in the second's
    std."""
    import numpy as np

    from qada_gtsam.model import so3

    a_T, b_T = np.asarray(first["T_rx_imu"]), np.asarray(second["T_rx_imu"])
    difference = np.concatenate([so3.log((a_T[:3, :3].T @ b_T[:3, :3])[None])[0],
                                 a_T[:3, 3] - b_T[:3, 3],
                                 [first["time_offset"] - second["time_offset"]]])
    std = np.sqrt(np.diag(np.asarray(second["covariance"])))
    # the covariance is over the rotation, the lever arm in the receiver frame and the offset
    return float(np.max(np.abs(difference / std)))


def _smooth(folder: Path, written: dict, name: str, solver: str, imu: bool) -> dict:
    output = folder / f"{name}.tum"
    answer, wall = run_job(["track", written["bag"], written["leds"], written["receiver"],
                            "smooth", solver, str(output), written["imu"] if imu else ""])
    return {"command_s": wall, "seconds": answer["seconds"], "peak_mb": answer["peak_mb"],
            "peak_kb_per_epoch": answer["peak_mb"] * 1e3 / written["epochs"],
            "output": str(output)}


def imu_scale(durations: Sequence[float] = IMU_SCALE_DURATIONS, *, seed: int = 0,
              graph_max_s: float = GRAPH_MAX_S,
              extrinsic_durations: Sequence[float] = EXTRINSIC_DURATIONS,
              status: Callable[[str], None] = lambda text: None) -> dict:
    """The study of the module docstring."""
    rows, calibrations = [], []
    result = {"sqpnp_per_s_before": sqpnp_rate()}
    with tempfile.TemporaryDirectory() as temporary:
        folder = Path(temporary)
        for duration in sorted(set(durations) | set(extrinsic_durations)):
            status(f"IMU at scale: writing {duration:g} s")
            written, _ = run_job(["write", str(folder), str(duration), str(seed), "imu"])
            if duration in extrinsic_durations:
                status(f"IMU at scale: the extrinsic calibration on {duration:g} s")
                calibration = {"duration_s": duration, "epochs": written["epochs"],
                               "batched": _calibrate(folder, written, f"x_{int(duration)}",
                                                     "auto")}
                if duration <= graph_max_s:
                    status(f"IMU at scale: the GTSAM-graph calibration on {duration:g} s")
                    calibration["graph"] = _calibrate(folder, written, f"xg_{int(duration)}",
                                                      "graph")
                    calibration["difference_in_graph_std"] = _difference_in_std(
                        calibration["batched"]["estimate"], calibration["graph"]["estimate"])
                calibrations.append(calibration)
            if duration not in durations:
                continue
            row = {"duration_s": duration, "epochs": written["epochs"]}
            status(f"IMU at scale: the inertial smoother on {duration:g} s")
            row["inertial"] = _smooth(folder, written, f"inertial_{int(duration)}", "auto", True)
            if duration <= graph_max_s:
                status(f"IMU at scale: the GTSAM-graph inertial smoother on {duration:g} s")
                row["inertial_graph"] = _smooth(folder, written, f"graph_{int(duration)}",
                                                "graph", True)
                row["inertial_graph"]["difference"], _ = run_job([
                    "difference", row["inertial"]["output"], row["inertial_graph"]["output"]])
                row["inertial_graph"]["speedup_batched"] = (
                    row["inertial_graph"]["seconds"] / row["inertial"]["seconds"])
            status(f"IMU at scale: the constant-velocity smoother on {duration:g} s")
            row["smooth"] = _smooth(folder, written, f"smooth_{int(duration)}", "auto", False)
            status(f"IMU at scale: the survey on {duration:g} s")
            answer, wall = run_job(["survey", written["bag"], written["leds"],
                                    written["receiver"], str(folder / f"s_{int(duration)}.yaml")])
            row["survey"] = {"command_s": wall, **answer,
                             "time_over_smooth": wall / row["smooth"]["command_s"],
                             "peak_over_smooth": answer["peak_mb"] / row["smooth"]["peak_mb"]}
            rows.append(row)
    result["sqpnp_per_s_after"] = sqpnp_rate()
    epochs = [row["epochs"] for row in rows]
    longest = rows[-1]
    graphs = [row["inertial_graph"] for row in rows if "inertial_graph" in row]
    compared = [c["difference_in_graph_std"] for c in calibrations
                if "difference_in_graph_std" in c]
    first_calibration = next((c for c in calibrations if c["duration_s"] == 60.0),
                             calibrations[0] if calibrations else None)
    result.update({
        "calibrations": calibrations,
        "extrinsic_difference_in_std_max": max(compared, default=float("nan")),
        "extrinsic_60s_command_s": (first_calibration["batched"]["command_s"]
                                    if first_calibration else float("nan")),
        "extrinsic_exponent": (power_law_exponent([c["epochs"] for c in calibrations],
                                                  [c["batched"]["command_s"]
                                                   for c in calibrations])
                               if len(calibrations) >= 2 else float("nan")),
        "rows": rows,
        "inertial_exponent": (power_law_exponent(epochs, [r["inertial"]["command_s"]
                                                          for r in rows])
                              if len(rows) >= 2 else float("nan")),
        "smooth_exponent": (power_law_exponent(epochs, [r["smooth"]["command_s"] for r in rows])
                            if len(rows) >= 2 else float("nan")),
        "inertial_graph_max_position_m": max((g["difference"]["max_position_m"] for g in graphs),
                                             default=float("nan")),
        "inertial_graph_max_rotation_rad": max((g["difference"]["max_rotation_rad"]
                                                for g in graphs), default=float("nan")),
        "inertial_300s_command_s": next((r["inertial"]["command_s"] for r in rows
                                         if r["duration_s"] == 300.0), float("nan")),
        "inertial_longest_command_s": longest["inertial"]["command_s"],
        "inertial_longest_peak_mb": longest["inertial"]["peak_mb"],
        "survey_longest_time_over_smooth": longest["survey"]["time_over_smooth"],
        "survey_longest_peak_over_smooth": longest["survey"]["peak_over_smooth"],
        "smooth_longest_command_s": longest["smooth"]["command_s"],
        "smooth_longest_peak_mb": longest["smooth"]["peak_mb"]})
    return result


def main(argv: list[str] | None = None) -> None:
    """The command line: ``python -m qada_gtsam.benchmarks.imu_scale --durations 60,300,3600``
    prints the study's JSON (``qada bench`` runs it too)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--durations", default=",".join(f"{d:g}" for d in IMU_SCALE_DURATIONS),
                        type=lambda text: [float(value) for value in text.split(",") if value],
                        help="log lengths, s (comma-separated)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--graph-max-s", type=float, default=GRAPH_MAX_S,
                        help="longest log the GTSAM-graph smoother and calibration run on, s")
    parser.add_argument("--extrinsic-durations",
                        default=",".join(f"{d:g}" for d in EXTRINSIC_DURATIONS),
                        type=lambda text: [float(value) for value in text.split(",") if value],
                        help="log lengths of the extrinsic calibration's rows, s")
    args = parser.parse_args(argv)
    print(json.dumps(imu_scale(args.durations, seed=args.seed, graph_max_s=args.graph_max_s,
                               extrinsic_durations=args.extrinsic_durations,
                               status=lambda text: print(text, file=sys.stderr, flush=True)),
                     indent=2))


if __name__ == "__main__":
    main()
