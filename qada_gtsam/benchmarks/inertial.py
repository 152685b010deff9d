"""The trackers with an IMU (issue 18): ISAM2 on the inertial graph over a long office log, its
update time at the start and the end, and the inertial EKF's time per IMU sample against the
IMU's period (real time at its rate)."""

from __future__ import annotations

import numpy as np

from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.inertial.ekf import run_inertial_ekf
from qada_gtsam.inertial.online import track_online_inertial
from qada_gtsam.inertial.preintegration import SUBSTEPS
from qada_gtsam.pipelines.track import Latency
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.simulated_logs import office_circle_log


def sample_imu_path():
    """Where the shipped MEMS IMU file is (``datasets/imu/mems_200hz.yaml``)."""
    from importlib.resources import files

    return files("qada_gtsam.datasets") / "imu" / "mems_200hz.yaml"


def sample_imu() -> ImuSpec:
    """The shipped MEMS IMU file (``datasets/imu/mems_200hz.yaml``)."""
    from qada_gtsam.imu.spec import load_imu

    return load_imu(sample_imu_path())


def inertial(duration_s: float = 300.0, ekf_duration_s: float = 30.0, *, seed: int = 0) -> dict:
    """ISAM2 with the IMU on a ``duration_s`` office log (5 W, 50 Hz, 200 Hz IMU): median, first-
    and last-minute median update (ms); the inertial EKF on its first ``ekf_duration_s``: ms per
    IMU sample and the real-time factor (the sample period over that)."""
    spec = sample_imu()
    simulated = office_circle_log(np.random.default_rng(seed), duration_s=duration_s, imu=spec)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    tracked = track_online_inertial(data.epochs, data.stamps_ns, simulated.receiver,
                                    simulated.log.imu, spec, mode="isam2")
    latency = Latency.of(data.stamps_ns, tracked.ms_per_epoch, tracked.cpu_ms_per_epoch)
    short = data.stamps_ns <= data.stamps_ns[0] + int(ekf_duration_s * 1e9)
    filtered = run_inertial_ekf([e for e, keep in zip(data.epochs, short, strict=True) if keep],
                                data.stamps_ns[short], simulated.receiver, simulated.log.imu,
                                spec)
    ms_per_sample = filtered.us_per_imu_step * SUBSTEPS * 1e-3
    return {"epochs": len(data.epochs), "duration_s": duration_s, "imu_rate_hz": spec.update_rate,
            "isam2_imu_ms_median": latency.median, "isam2_imu_ms_p99": latency.p99,
            "isam2_imu_first_minute_ms": latency.first_minute_median,
            "isam2_imu_last_minute_ms": latency.last_minute_median,
            "isam2_imu_last_over_first": (latency.last_minute_median
                                          / latency.first_minute_median),
            "isam2_imu_cpu_last_over_first": (latency.cpu.last_minute_median
                                              / latency.cpu.first_minute_median),
            "isam2_imu_dark_rule_dropped": tracked.dark_rule_dropped,
            "ekf_imu_ms_per_sample": ms_per_sample,
            "ekf_imu_ms_per_epoch_median": float(np.nanmedian(filtered.ms_per_epoch)),
            "ekf_imu_real_time_factor": 1e3 / spec.update_rate / ms_per_sample}
