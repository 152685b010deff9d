"""``qada montecarlo imu``: the constant-velocity smoother against the inertial one (issue 18).

Per trial an office circle log (``power_w``, 50 Hz, ``duration_s``) with an IMU stream
(:func:`~qada_gtsam.imu.simulation.simulate_imu`, the IMU file's densities and extrinsic) and a
blackout (every RSS message of ``blackout_s`` holds no LED), smoothed with the constant-velocity
prior and with the IMU, and tracked online by ISAM2 with each. Per estimator: the position RMSE
in the blackout and elsewhere, the NEES of the poses (mean, and the fraction inside the
chi-square(6) 95% band), and for ISAM2 the median update time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from qada_gtsam.estimation.inertial import smooth_inertial, track_online_inertial
from qada_gtsam.estimation.online import track_online
from qada_gtsam.estimation.trajectory import smooth_trajectory
from qada_gtsam.evaluation import nees_in_band, pose_errors, pose_nees
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.simulated_logs import office_circle_log


@dataclass(frozen=True)
class ImuStudy:
    """Settings (module docstring); ``imu`` is the IMU file's content."""

    imu: ImuSpec
    trials: int = 10
    seed: int = 0
    duration_s: float = 30.0
    power_w: float = 5.0
    blackout_s: tuple[float, float] = (12.0, 14.0)

    def __post_init__(self) -> None:
        if self.trials < 1 or not self.duration_s > 0 or not self.power_w > 0:
            raise ValueError("need trials >= 1, duration_s > 0 and power_w > 0")
        start, end = self.blackout_s
        if not 0.0 <= start < end <= self.duration_s:
            raise ValueError(f"the blackout must lie within the log: 0 <= START < END <= "
                             f"{self.duration_s}, got {self.blackout_s}")


def imu_trial(study: ImuStudy, trial: int) -> dict:
    """One trial's errors (m) and NEES for both smoothers."""
    simulated = office_circle_log(np.random.default_rng([study.seed, trial]),
                                  power_w=study.power_w, duration_s=study.duration_s,
                                  imu=study.imu)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    seconds = (data.stamps_ns - data.stamps_ns[0]) * 1e-9
    dark = (seconds >= study.blackout_s[0]) & (seconds < study.blackout_s[1])
    epochs = [epoch.subset(np.arange(0)) if blind else epoch
              for epoch, blind in zip(data.epochs, dark, strict=True)]
    truth = simulated.log.ground_truth
    index = np.searchsorted(truth.stamps_ns, data.stamps_ns)
    rotations, positions = truth.world_R_rx[index], truth.world_t_rx[index]
    row = {}
    stamps, receiver, imu = data.stamps_ns, simulated.receiver, simulated.log.imu
    solvers = {
        "cv": lambda: smooth_trajectory(epochs, stamps, receiver, pose_covariances=True),
        "imu": lambda: smooth_inertial(epochs, stamps, receiver, imu, study.imu),
        "isam2_cv": lambda: track_online(epochs, stamps, receiver, mode="isam2",
                                         covariances=True),
        "isam2_imu": lambda: track_online_inertial(epochs, stamps, receiver, imu, study.imu,
                                                   mode="isam2", covariances=True)}
    for name, solve in solvers.items():
        start = time.perf_counter()
        result = solve()
        row[f"{name}_s"] = time.perf_counter() - start
        poses = list(getattr(result, "poses", None) or result.online_poses)
        pose_covariances = list(getattr(result, "pose_covariances", None)
                                or result.online_covariances)
        if hasattr(result, "ms_per_epoch"):
            row[f"{name}_median_ms"] = float(np.nanmedian(result.ms_per_epoch))
        error, _ = pose_errors(poses, rotations, positions)
        nees = pose_nees(poses, pose_covariances, rotations, positions)
        row[f"{name}_blackout_rmse"] = float(np.sqrt(np.nanmean(error[dark] ** 2)))
        row[f"{name}_elsewhere_rmse"] = float(np.sqrt(np.nanmean(error[~dark] ** 2)))
        row[f"{name}_nees_mean"] = float(np.nanmean(nees))
        row[f"{name}_nees_in_band"] = nees_in_band(nees)
    return row


def run_imu_study(study: ImuStudy, progress: Callable[[int], None] | None = None) -> dict:
    """Every trial and the summary: RMS over the trials of each error, the ratios IMU / constant
    velocity, and the NEES."""
    trials = []
    for trial in range(study.trials):
        trials.append(imu_trial(study, trial))
        if progress is not None:
            progress(trial + 1)
    summary = {}
    for key in trials[0]:
        values = np.array([t[key] for t in trials])
        summary[key] = (float(np.sqrt(np.mean(values**2))) if key.endswith("rmse")
                        else float(np.mean(values)))
    for prefix in ("", "isam2_"):
        for where in ("blackout", "elsewhere"):
            summary[f"{prefix}{where}_ratio"] = (summary[f"{prefix}imu_{where}_rmse"]
                                                 / summary[f"{prefix}cv_{where}_rmse"])
        summary[f"{prefix}worst_trial_elsewhere_ratio"] = float(max(
            t[f"{prefix}imu_elsewhere_rmse"] / t[f"{prefix}cv_elsewhere_rmse"] for t in trials))
    settings = asdict(study)
    settings["imu"] = study.imu.to_dict()
    return {"settings": settings, "summary": summary, "trials": trials}
