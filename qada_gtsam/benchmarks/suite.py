"""All benchmarks in one run (``qada bench``), and their targets."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Sequence

import numpy as np

from qada_gtsam.benchmarks.as_built_calibration import as_built_calibration
from qada_gtsam.benchmarks.calibration_scaling import calibration_scaling
from qada_gtsam.benchmarks.hall_survey import HALL_DURATION_S, HALL_LOGS, hall_survey
from qada_gtsam.benchmarks.imu_scale import EXTRINSIC_DURATIONS, IMU_SCALE_DURATIONS, imu_scale
from qada_gtsam.benchmarks.inertial import inertial
from qada_gtsam.benchmarks.long_logs import CUT_LOG_S, LONG_LOG_DURATIONS, long_logs
from qada_gtsam.benchmarks.montecarlo import montecarlo
from qada_gtsam.benchmarks.pose_throughput import pose_throughput
from qada_gtsam.benchmarks.streaming import streaming

#: (section, key, comparison, threshold) of issues 8, 15, 16, 18, 27 and 28 (the long-log and IMU-scale
#: ones are for the full run's hour; a shorter --long-durations run states them for its longest
#: log).
TARGETS = (("calibration_scaling", "speedup_at_max_nt", ">=", 100.0),
           ("calibration_scaling", "exponent_ours", "<=", 1.2),
           ("pose_throughput", "batched_over_sqpnp", ">=", 1.0),
           ("streaming", "ekf_ms_median", "<=", 0.5),
           ("streaming", "isam2_ms_median", "<=", 10.0),
           ("streaming", "fixed_lag_ms_median", "<=", 10.0),
           ("montecarlo", "speedup_2proc", ">=", 1.7),
           ("as_built_calibration", "time_ratio", "<=", 3.0),
           ("long_logs", "smooth_exponent", "<=", 1.1),
           ("long_logs", "graph_speedup_min", ">=", 5.0),
           ("long_logs", "latency_last_over_first_max", "<=", 1.3),
           ("long_logs", "drift_corrected_last_over_first_max", "<=", 1.3),
           ("long_logs", "longest_isam2_median_ms", "<=", 10.0),
           ("long_logs", "longest_fixed_lag_median_ms", "<=", 10.0),
           ("long_logs", "longest_import_s", "<=", 15.0),
           ("long_logs", "longest_smooth_command_s", "<=", 300.0),
           ("long_logs", "longest_smooth_peak_mb", "<=", 4096.0),
           ("long_logs", "cut_off_fraction_read", ">=", 0.4),
           ("inertial", "isam2_imu_ms_median", "<=", 10.0),
           ("inertial", "isam2_imu_last_over_first", "<=", 1.3),
           ("inertial", "ekf_imu_real_time_factor", ">=", 1.0),
           ("imu_scale", "inertial_graph_max_position_m", "<=", 1e-6),
           ("imu_scale", "inertial_graph_max_rotation_rad", "<=", 1e-6),
           ("imu_scale", "inertial_exponent", "<=", 1.1),
           ("imu_scale", "inertial_300s_command_s", "<=", 15.0),
           ("imu_scale", "inertial_longest_command_s", "<=", 180.0),
           ("imu_scale", "inertial_longest_peak_mb", "<=", 2048.0),
           ("imu_scale", "smooth_longest_command_s", "<=", 45.0),
           ("imu_scale", "smooth_longest_peak_mb", "<=", 1024.0),
           ("imu_scale", "extrinsic_difference_in_std_max", "<=", 0.01),
           ("imu_scale", "extrinsic_60s_command_s", "<=", 20.0),
           ("imu_scale", "extrinsic_exponent", "<=", 1.1),
           ("imu_scale", "survey_longest_time_over_smooth", "<=", 2.0),
           ("imu_scale", "survey_longest_peak_over_smooth", "<=", 1.5),
           ("hall_survey", "max_led_difference_m", "<=", 1e-6),
           ("hall_survey", "speedup_2_workers", ">=", 1.7))


def machine() -> dict:
    """What the numbers were measured on."""
    from importlib.metadata import version

    return {"platform": platform.platform(), "python": platform.python_version(),
            "cpus": os.cpu_count(), "numpy": np.__version__, "gtsam": version("gtsam"),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}


def run_benchmarks(quick: bool = False, *, dense_max_nt: int | None = None, seed: int = 0,
                   long_durations: Sequence[float] | None = None,
                   status: Callable[[str], None] = lambda text: None) -> dict:
    """Every benchmark; ``quick`` shrinks them to seconds (for tests). ``long_durations`` are the
    long logs' lengths, s (default :data:`LONG_LOG_DURATIONS`; 4 and 8 s with ``quick``)."""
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
    status("long logs")
    result["long_logs"] = long_logs(long_durations or ((4.0, 8.0) if quick else LONG_LOG_DURATIONS),
                                    seed=seed, cut_log_s=120.0 if quick else CUT_LOG_S,
                                    status=status)
    status("inertial")
    result["inertial"] = (inertial(20.0, 5.0, seed=seed) if quick else inertial(seed=seed))
    result["imu_scale"] = imu_scale(long_durations or ((4.0, 8.0) if quick
                                                       else IMU_SCALE_DURATIONS),
                                    seed=seed, graph_max_s=4.0 if quick else 60.0,
                                    extrinsic_durations=(4.0, 8.0) if quick
                                    else EXTRINSIC_DURATIONS, status=status)
    status("hall survey")
    result["hall_survey"] = (hall_survey(2, 20.0, interleaved=False, status=status) if quick
                             else hall_survey(HALL_LOGS, HALL_DURATION_S, status=status))
    result["targets"] = [
        {"section": section, "key": key, "target": f"{op} {threshold:g}",
         "value": result[section][key],
         "met": bool(result[section][key] >= threshold if op == ">="
                     else result[section][key] <= threshold)}
        for section, key, op, threshold in TARGETS]
    return result
