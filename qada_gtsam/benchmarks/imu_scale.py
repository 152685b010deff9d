"""The smoothers at scale with an IMU (issue 27): office logs of a minute to an hour at 50 Hz
with the shipped 200 Hz MEMS IMU, written as mcap and smoothed by the real ``qada track``, each
run in its own process (its time and peak resident memory its own; the jobs are
:mod:`qada_gtsam.tools.long_log_jobs`).

Per log: ``qada track --imu --mode smooth`` (the banded inertial smoother), on the logs up to
:data:`GRAPH_MAX_S` also with ``--solver graph`` (GTSAM's graph, the reference: the largest
position and rotation difference between the two), and the constant-velocity ``--mode smooth``
on the same log; peak memory per epoch; the exponents of the wall times against the epochs. The
OpenCV SQPnP rate before and after states how fast the machine was.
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


def _smooth(folder: Path, written: dict, name: str, solver: str, imu: bool) -> dict:
    output = folder / f"{name}.tum"
    answer, wall = run_job(["track", written["bag"], written["leds"], written["receiver"],
                            "smooth", solver, str(output), written["imu"] if imu else ""])
    return {"command_s": wall, "seconds": answer["seconds"], "peak_mb": answer["peak_mb"],
            "peak_kb_per_epoch": answer["peak_mb"] * 1e3 / written["epochs"],
            "output": str(output)}


def imu_scale(durations: Sequence[float] = IMU_SCALE_DURATIONS, *, seed: int = 0,
              graph_max_s: float = GRAPH_MAX_S,
              status: Callable[[str], None] = lambda text: None) -> dict:
    """The study of the module docstring."""
    rows = []
    result = {"sqpnp_per_s_before": sqpnp_rate()}
    with tempfile.TemporaryDirectory() as temporary:
        folder = Path(temporary)
        for duration in durations:
            status(f"IMU at scale: writing {duration:g} s")
            written, _ = run_job(["write", str(folder), str(duration), str(seed), "imu"])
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
            rows.append(row)
    result["sqpnp_per_s_after"] = sqpnp_rate()
    epochs = [row["epochs"] for row in rows]
    longest = rows[-1]
    graphs = [row["inertial_graph"] for row in rows if "inertial_graph" in row]
    result.update({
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
                        help="longest log the GTSAM-graph inertial smoother runs on, s")
    args = parser.parse_args(argv)
    print(json.dumps(imu_scale(args.durations, seed=args.seed, graph_max_s=args.graph_max_s,
                               status=lambda text: print(text, file=sys.stderr, flush=True)),
                     indent=2))


if __name__ == "__main__":
    main()
