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

from qada_gtsam.evaluation import nees_in_band, pose_errors, pose_nees
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.inertial.graph import smooth_inertial
from qada_gtsam.inertial.online import track_online_inertial
from qada_gtsam.online.graph_tracker import track_online
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.smoothing.trajectory import smooth_trajectory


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


@dataclass(frozen=True)
class BlackoutLog:
    """A simulated office log with an IMU whose RSS holds no LED in a stretch: the simulation,
    its epochs (``dark`` (K,) marks the blackout) and the true poses at the epochs."""

    simulated: object
    data: object
    epochs: list
    dark: np.ndarray
    rotations: np.ndarray
    positions: np.ndarray


def blackout_log(rng: np.random.Generator, imu: ImuSpec, duration_s: float,
                 blackout_s: tuple[float, float], power_w: float = 5.0) -> BlackoutLog:
    """:class:`BlackoutLog` of ``duration_s`` with the blackout ``[start, end)`` (s)."""
    simulated = office_circle_log(rng, power_w=power_w, duration_s=duration_s, imu=imu)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    seconds = (data.stamps_ns - data.stamps_ns[0]) * 1e-9
    dark = (seconds >= blackout_s[0]) & (seconds < blackout_s[1])
    epochs = [epoch.subset(np.arange(0)) if blind else epoch
              for epoch, blind in zip(data.epochs, dark, strict=True)]
    truth = simulated.log.ground_truth
    index = np.searchsorted(truth.stamps_ns, data.stamps_ns)
    return BlackoutLog(simulated, data, epochs, dark, truth.world_R_rx[index],
                       truth.world_t_rx[index])


def imu_trial(study: ImuStudy, trial: int) -> dict:
    """One trial's errors (m) and NEES for both smoothers."""
    log = blackout_log(np.random.default_rng([study.seed, trial]), study.imu, study.duration_s,
                       study.blackout_s, study.power_w)
    simulated, data, epochs, dark = log.simulated, log.data, log.epochs, log.dark
    rotations, positions = log.rotations, log.positions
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


@dataclass(frozen=True)
class ExtrinsicStudy:
    """``qada montecarlo extrinsic``: per trial an office log with the IMU of ``imu`` (the truth),
    calibrated from a guess off by ``rotation_error_deg`` about a random axis, ``lever_error_m``
    along a random direction and the time offset taken as 0."""

    imu: ImuSpec
    trials: int = 10
    seed: int = 0
    duration_s: float = 60.0
    power_w: float = 5.0
    wobble_deg: float = 10.0
    rotation_error_deg: float = 3.0
    lever_error_m: float = 0.02

    def __post_init__(self) -> None:
        if self.trials < 1 or not self.duration_s > 0 or not self.power_w > 0:
            raise ValueError("need trials >= 1, duration_s > 0 and power_w > 0")


def extrinsic_trial(study: ExtrinsicStudy, trial: int) -> dict:
    """One calibration's errors and reported stds (deg, m, s) and its warnings."""
    from dataclasses import replace

    from qada_gtsam.inertial.extrinsic_calibration import calibrate_extrinsic
    from qada_gtsam.model import so3

    rng = np.random.default_rng([study.seed, trial])
    simulated = office_circle_log(rng, power_w=study.power_w, duration_s=study.duration_s,
                                  wobble_deg=study.wobble_deg, imu=study.imu)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    draw = np.random.default_rng([study.seed, trial, 1])
    axis, direction = draw.normal(size=3), draw.normal(size=3)
    guess = study.imu.rx_T_imu.copy()
    guess[:3, :3] = guess[:3, :3] @ so3.exp(
        (np.radians(study.rotation_error_deg) * axis / np.linalg.norm(axis))[None])[0]
    guess[:3, 3] += study.lever_error_m * direction / np.linalg.norm(direction)
    start = time.perf_counter()
    result = calibrate_extrinsic(data.epochs, data.stamps_ns, simulated.receiver,
                                 simulated.log.imu, replace(study.imu, rx_T_imu=guess,
                                                            time_offset=0.0))
    rotation_error = so3.log((result.spec.rx_R_imu.T @ study.imu.rx_R_imu)[None])[0]
    # the rotation error in the estimate's frame, as the covariance's right perturbation
    return {"seconds": time.perf_counter() - start,
            "rotation_error_deg": np.degrees(rotation_error).tolist(),
            "rotation_std_deg": result.rotation_std_deg.tolist(),
            "lever_arm_error_m": (result.spec.rx_t_imu - study.imu.rx_t_imu).tolist(),
            "lever_arm_std_m": result.lever_arm_std_m.tolist(),
            "time_offset_error_s": result.spec.time_offset - study.imu.time_offset,
            "time_offset_std_s": result.time_offset_std_s,
            "nees": float(_extrinsic_nees(result, rotation_error, study.imu)),
            "warnings": result.warnings, "converged": result.converged}


def _extrinsic_nees(result, rotation_error, truth: ImuSpec) -> float:
    error = np.concatenate([-rotation_error, result.spec.rx_t_imu - truth.rx_t_imu,
                            [result.spec.time_offset - truth.time_offset]])
    if not np.all(np.isfinite(result.covariance)):  # indeterminate: no covariance reported
        return float("nan")
    return float(error @ np.linalg.solve(result.covariance, error))


def run_extrinsic_study(study: ExtrinsicStudy,
                        progress: Callable[[int], None] | None = None) -> dict:
    """Every trial; the summary: largest rotation error (deg), RMS time-offset error (s), RMS
    lever-arm error per axis (m), the fraction of components within 3 sigma, the mean NEES (7
    degrees of freedom) and the warnings' count."""
    trials = []
    for trial in range(study.trials):
        trials.append(extrinsic_trial(study, trial))
        if progress is not None:
            progress(trial + 1)
    rotation = np.array([t["rotation_error_deg"] for t in trials])
    rotation_std = np.array([t["rotation_std_deg"] for t in trials])
    lever = np.array([t["lever_arm_error_m"] for t in trials])
    lever_std = np.array([t["lever_arm_std_m"] for t in trials])
    offset = np.array([t["time_offset_error_s"] for t in trials])
    offset_std = np.array([t["time_offset_std_s"] for t in trials])
    within = np.concatenate([(np.abs(rotation) <= 3 * rotation_std).ravel(),
                             (np.abs(lever) <= 3 * lever_std).ravel(),
                             np.abs(offset) <= 3 * offset_std])
    summary = {"max_rotation_error_deg": float(np.max(np.linalg.norm(rotation, axis=1))),
               "rms_time_offset_error_s": float(np.sqrt(np.mean(offset**2))),
               "max_time_offset_error_s": float(np.max(np.abs(offset))),
               "rms_lever_arm_error_m": np.sqrt(np.mean(lever**2, axis=0)).tolist(),
               "mean_lever_arm_std_m": lever_std.mean(axis=0).tolist(),
               "within_3_sigma": float(np.mean(within)),
               "mean_nees_7": float(np.nanmean([t["nees"] for t in trials])),
               "trials_with_warnings": int(sum(bool(t["warnings"]) for t in trials)),
               "mean_seconds": float(np.mean([t["seconds"] for t in trials]))}
    settings = asdict(study)
    settings["imu"] = study.imu.to_dict()
    return {"settings": settings, "summary": summary, "trials": trials}
