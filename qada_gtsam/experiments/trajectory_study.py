"""``qada montecarlo trajectory``: every tracking mode on simulated logs of the office circle."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from qada_gtsam.evaluation import nees_in_band, pose_errors, pose_nees
from qada_gtsam.experiments.calibration_study import trial_generators
from qada_gtsam.experiments.measurement import (
    MeasurementSettings,
    check_measurement_settings,
    rss_settings,
    true_led_map,
)
from qada_gtsam.experiments.receiver_build import ReceiverBuildSettings, check_receiver_build
from qada_gtsam.experiments.summary import METHODS, StudySettings
from qada_gtsam.factors.motion import MOTION_MODELS, motion_prior
from qada_gtsam.factors.normdiff import Robust
from qada_gtsam.faults import FaultSettings, fault_generator, logged_stamps
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.online.ekf import GATE_ALPHA, run_ekf
from qada_gtsam.online.graph_tracker import track_online
from qada_gtsam.per_epoch.estimate import estimate_poses
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.scenarios.trajectory import office_circle_trajectory
from qada_gtsam.simulation import apply_outages, simulate_observations, simulated_epochs
from qada_gtsam.smoothing.trajectory import SELF_CALIBRATION_PRIOR, smooth_trajectory

MODES = ("epoch", "smooth", "isam2", "fixed-lag", "ekf")
#: The misaligned receiver of ``--calibrate`` (the design is km = 0, h = 2.8 mm).
MISALIGNED = Intrinsics(0.5e-3, -0.3e-3, 2.9e-3)


@dataclass(frozen=True)
class TrajectoryStudy(StudySettings, MeasurementSettings, ReceiverBuildSettings):
    """Settings: the office circle at ``speed_m_s``, ``rate_hz``, ``wobble_deg``, ``duration_s``;
    ``dropout_fraction`` of the (epoch, LED) observations lost at random and, within
    ``blackout_s`` (start, end seconds), at most 2 LEDs per epoch (see ``apply_outages``);
    ``motion``, the motion prior of smooth, isam2 and fixed-lag (the EKF is constant velocity).

    With ``calibrate`` the receiver is misaligned (:data:`MISALIGNED`) and self-calibrated from each
    log by batch smoothing with free intrinsics (that run is the ``smooth`` mode); the other modes
    then track the same log with the estimate and its covariance (isam2, fixed-lag and the EKF
    carry the intrinsics as a variable under that prior, so their covariances include its
    uncertainty; the per-epoch estimator takes them as exact). Using the log twice makes those
    covariances a little conservative.

    ``power_sigma`` is the LED power fluctuation (Fig. 8); ``faults`` (:mod:`qada_gtsam.faults`)
    are injected into the RSS and the timestamps; ``robust`` is the per-LED loss of every factor
    graph mode and of the per-epoch estimator (with its outlier test), and turns on the EKF's
    innovation gating (``GATE_ALPHA``). The measurement fields
    (:class:`~qada_gtsam.experiments.measurement.MeasurementSettings`) apply to every mode but the
    EKF, whose state has no LED gains: it stays on the normalized differences. The receiver
    fields (:class:`~qada_gtsam.experiments.receiver_build.ReceiverBuildSettings`) build the
    simulated receiver and luminaires; without ``calibrate`` the trackers know its parameters,
    with it ``model`` says which ones the self-calibration estimates."""

    trials: int = 20
    power_w: float = 1.0
    speed_m_s: float = 0.5
    rate_hz: float = 50.0
    wobble_deg: float = 10.0
    duration_s: float = 60.0
    lag_s: float = 1.0
    calibrate: bool = False
    dropout_fraction: float = 0.0
    blackout_s: tuple[float, float] | None = None
    motion: str = "constant-velocity"
    robust: str = "none"
    power_sigma: float = 0.0
    faults: FaultSettings = field(default_factory=FaultSettings)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_measurement_settings(self)
        check_receiver_build(self)
        if self.robust not in tuple(Robust):
            raise ValueError(f"robust must be one of {[r.value for r in Robust]}, "
                             f"got {self.robust!r}")
        if self.motion not in MOTION_MODELS:
            raise ValueError(f"motion must be one of {MOTION_MODELS}, got {self.motion!r}")
        if not (self.power_w > 0 and self.speed_m_s > 0 and self.rate_hz > 0
                and self.duration_s > 0 and self.lag_s > 0):
            raise ValueError("power, speed, rate, duration and lag must be positive")
        if not 0.0 <= self.dropout_fraction < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout_fraction}")
        if self.blackout_s is not None and not 0.0 <= self.blackout_s[0] < self.blackout_s[1]:
            raise ValueError(f"blackout must be START END with 0 <= START < END, got "
                             f"{self.blackout_s}")


def run_trajectory_study(study: TrajectoryStudy,
                         progress: Callable[[int], None] | None = None) -> dict:
    """Per mode ``{"position": {"rmse"}, "orientation": {"rmse"}, "coverage", "ms_per_epoch"}``
    over all epochs of all trials (m, rad, ms; coverage = fraction of epochs with a pose), and with
    ``calibrate`` the self-calibrated intrinsics' errors under ``"intrinsics"``."""
    office = load_scenario("paper_office")
    receiver = office.receiver
    build = study.as_built()
    leds = build.luminaires(office.led_map(study.power_w))
    measured = {"measurement": study.measurement, "rss": rss_settings(study), "led_map": leds}
    noise = office.noise_std()
    weighting = METHODS[study.method]
    prior = motion_prior(study.motion)
    squared = {mode: {"position": [], "orientation": []} for mode in MODES}
    nees = {mode: {"all": [], "sparse": []} for mode in MODES if mode != "epoch"}
    covered = {mode: [] for mode in MODES}
    times = {mode: [] for mode in MODES}
    intrinsics_errors, weak = [], 0
    removed = {"dropout": 0, "blackout": 0}
    logged = {"epochs": 0, "not_in_log": 0}
    ekf_gating = {"gated_leds": 0, "restarts": 0}
    flagged = {"isam2": 0, "fixed-lag": 0}
    robust = study.robust
    gate_alpha = GATE_ALPHA if robust != "none" else None
    for trial in range(study.trials):
        rng, _ = trial_generators(study.seed, trial)
        simulated_leds = true_led_map(leds, study, study.seed, trial)
        truth = build.receiver_intrinsics(MISALIGNED if study.calibrate else receiver.intrinsics)
        trajectory = office_circle_trajectory(speed_m_s=study.speed_m_s, rate_hz=study.rate_hz,
                                              duration_s=study.duration_s,
                                              wobble_deg=study.wobble_deg, rng=rng)
        fault_rng = fault_generator(study.seed, trial)
        sim = simulate_observations(trajectory.world_R_rx, trajectory.world_t_rx, simulated_leds,
                                    receiver, truth, noise, rng, power_sigma=study.power_sigma,
                                    faults=study.faults, fault_rng=fault_rng)
        epochs = simulated_epochs(sim, leds, receiver, noise)
        stamps, kept = logged_stamps(trajectory.stamps_ns, study.faults, fault_rng)
        logged["epochs"] += kept.size
        logged["not_in_log"] += int(np.count_nonzero(~kept))
        epochs = [epoch for epoch, keep in zip(epochs, kept, strict=True) if keep]
        stamps = stamps[kept]
        world_R_rx, world_t_rx = trajectory.world_R_rx[kept], trajectory.world_t_rx[kept]
        if sim.faults is not None:
            for key, count in sim.faults.counts().items():
                logged[key] = logged.get(key, 0) + count
        if study.dropout_fraction or study.blackout_s:
            epochs, lost = apply_outages(epochs, stamps, rng,
                                         dropout_fraction=study.dropout_fraction,
                                         blackout_s=study.blackout_s)
            removed = {key: removed[key] + lost[key] for key in removed}
        used, used_covariance, calibration = truth, None, None
        if study.calibrate:
            start = _now()
            calibration = smooth_trajectory(epochs, stamps, receiver,
                                            intrinsics_mode="free", prior=SELF_CALIBRATION_PRIOR,
                                            weighting=weighting, robust=robust,
                                            pose_covariances=True, model=study.model, **measured)
            calibration_ms = (_now() - start) / len(epochs)
            used, used_covariance = calibration.intrinsics, calibration.intrinsics_covariance
            intrinsics_errors.append(used.as_vector() - truth.as_vector())
            weak += bool(calibration.observability.poorly_observable)
        estimates, covariances = {}, {}
        start = _now()
        per_epoch = estimate_poses(epochs, receiver, intrinsics=used, weighting=weighting,
                                   robust=robust, **measured)
        estimates["epoch"] = ([e.world_T_rx if e.ok else None for e in per_epoch],
                              (_now() - start) / len(epochs))
        if calibration is not None:  # the self-calibrating smoother is the batch solution
            estimates["smooth"] = (calibration.poses, calibration_ms)
            covariances["smooth"] = calibration.pose_covariances
        else:
            start = _now()
            smoothed = smooth_trajectory(epochs, stamps, receiver, intrinsics=used,
                                         prior=prior, weighting=weighting, robust=robust,
                                         **measured)
            estimates["smooth"] = (smoothed.poses, (_now() - start) / len(epochs))
            covariances["smooth"] = smooth_trajectory(  # again, untimed, with the marginals
                epochs, stamps, receiver, intrinsics=used, prior=prior,
                weighting=weighting, robust=robust, pose_covariances=True,
                **measured).pose_covariances
        for mode in ("isam2", "fixed-lag"):
            online = track_online(epochs, stamps, receiver, mode=mode,
                                  lag_s=study.lag_s, intrinsics=used, prior=prior,
                                  weighting=weighting, robust=robust, covariances=True,
                                  intrinsics_covariance=used_covariance, **measured)
            estimates[mode] = (online.online_poses, float(np.nanmedian(online.ms_per_epoch)))
            covariances[mode] = online.online_covariances
            flagged[mode] += online.flagged_epochs
        filtered = run_ekf(epochs, stamps, receiver, intrinsics=used,
                           intrinsics_covariance=used_covariance, gate_alpha=gate_alpha)
        ekf_gating["gated_leds"] += filtered.gated_leds
        ekf_gating["restarts"] += filtered.restarts
        estimates["ekf"] = (filtered.poses, float(np.nanmedian(filtered.ms_per_epoch)))
        covariances["ekf"] = filtered.covariances
        sparse = np.array([len(epoch) < 3 for epoch in epochs])
        for mode, mode_covariances in covariances.items():
            values = pose_nees(estimates[mode][0], mode_covariances, world_R_rx,
                               world_t_rx)
            nees[mode]["all"] += list(values)
            nees[mode]["sparse"] += list(values[sparse])
        for mode, (poses, ms) in estimates.items():
            position, orientation = pose_errors(poses, world_R_rx,
                                                world_t_rx)
            finite = np.isfinite(position)
            squared[mode]["position"] += list(position[finite] ** 2)
            squared[mode]["orientation"] += list(orientation[finite] ** 2)
            covered[mode].append(float(finite.mean()))
            times[mode].append(ms)
        if progress:
            progress(trial + 1)
    out = {mode: {"position": {"rmse": float(np.sqrt(np.mean(squared[mode]["position"])))},
                  "orientation": {"rmse": float(np.sqrt(np.mean(squared[mode]["orientation"])))},
                  "coverage": float(np.mean(covered[mode])),
                  "ms_per_epoch": float(np.median(times[mode]))}
           for mode in MODES}
    for mode, values in nees.items():
        out[mode]["consistency"] = {
            "nees_in_band": nees_in_band(np.array(values["all"])),
            "nees_in_band_sparse": nees_in_band(np.array(values["sparse"])),
            "sparse_epochs": len(values["sparse"])}
    out["consistency_note"] = ("fraction of epochs whose pose NEES lies in the 95% chi-square(6) "
                               "band; _sparse: epochs with fewer than 3 usable LEDs")
    out["timing_note"] = ("ms_per_epoch: median update time for isam2, fixed-lag and ekf; "
                          "total time / epochs for epoch and smooth")
    out["settings"] = asdict(study)
    for mode in MODES:  # the EKF's state has no LED gains: it stays on normdiff
        out[mode]["measurement"] = "normdiff" if mode == "ekf" else study.measurement
    out["removed_observations"] = removed
    out["log"] = logged
    if gate_alpha is not None:
        out["ekf"]["gating"] = ekf_gating
        for mode, count in flagged.items():
            out[mode]["flagged_diverged_epochs"] = count
    if study.calibrate:
        errors = np.array(intrinsics_errors)
        out["intrinsics"] = {
            "km": {"rmse": float(np.sqrt(np.mean(np.sum(errors[:, :2] ** 2, axis=1))))},
            "h": {"rmse": float(np.sqrt(np.mean(errors[:, 2] ** 2)))},
            "poorly_observable_trials": weak,
            "truth": MISALIGNED.to_dict(), "start": receiver.intrinsics.to_dict()}
    return out


def _now() -> float:
    """Wall clock, ms."""
    return time.perf_counter() * 1e3
