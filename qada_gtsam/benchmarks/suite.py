"""All benchmarks in one run (``qada bench``), and their targets."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable

import numpy as np

from qada_gtsam.benchmarks.as_built_calibration import as_built_calibration
from qada_gtsam.benchmarks.calibration_scaling import calibration_scaling
from qada_gtsam.benchmarks.montecarlo import montecarlo
from qada_gtsam.benchmarks.pose_throughput import pose_throughput
from qada_gtsam.benchmarks.streaming import streaming

#: (section, key, comparison, threshold) of issues 8 and 15.
TARGETS = (("calibration_scaling", "speedup_at_max_nt", ">=", 100.0),
           ("calibration_scaling", "exponent_ours", "<=", 1.2),
           ("pose_throughput", "batched_over_sqpnp", ">=", 1.0),
           ("streaming", "ekf_ms_median", "<=", 0.5),
           ("streaming", "isam2_ms_median", "<=", 10.0),
           ("streaming", "fixed_lag_ms_median", "<=", 10.0),
           ("montecarlo", "speedup_2proc", ">=", 1.7),
           ("as_built_calibration", "time_ratio", "<=", 3.0))


def machine() -> dict:
    """What the numbers were measured on."""
    from importlib.metadata import version

    return {"platform": platform.platform(), "python": platform.python_version(),
            "cpus": os.cpu_count(), "numpy": np.__version__, "gtsam": version("gtsam"),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}


def run_benchmarks(quick: bool = False, *, dense_max_nt: int | None = None, seed: int = 0,
                   status: Callable[[str], None] = lambda text: None) -> dict:
    """Every benchmark; ``quick`` shrinks them to seconds (for tests)."""
    sizes = (4, 16, 64) if quick else (4, 16, 64, 256, 1024)
    result = {"quick": quick, "machine": machine()}
    status("calibration scaling")
    result["calibration_scaling"] = calibration_scaling(
        sizes, dense_max_nt=dense_max_nt or (16 if quick else 256), seed=seed)
    status("pose throughput")
    result["pose_throughput"] = (pose_throughput(400, 100, seed=seed) if quick
                                 else pose_throughput(seed=seed))
    status("streaming")
    result["streaming"] = streaming(2.0 if quick else 20.0, seed=seed)
    status("Monte Carlo")
    result["montecarlo"] = montecarlo(4 if quick else 100, seed=seed, draws=200 if quick else 500)
    status("as-built calibration")
    result["as_built_calibration"] = (as_built_calibration(40, 1, seed=seed) if quick
                                      else as_built_calibration(seed=seed))
    result["targets"] = [
        {"section": section, "key": key, "target": f"{op} {threshold:g}",
         "value": result[section][key],
         "met": bool(result[section][key] >= threshold if op == ">="
                     else result[section][key] <= threshold)}
        for section, key, op, threshold in TARGETS]
    return result
