"""``qada montecarlo self-calibration``: calibrate from a moving log, then track with the file.

Per trial an office circle log (:func:`~qada_gtsam.simulated_logs.office_circle_log`, read by the
importer :func:`~qada_gtsam.rss_log.log_epochs`) of a receiver whose aperture height differs from
its design value (``true_h_m`` against ``design_h_m``) and whose misalignment is drawn per trial
(each of ``um, vm`` normal with ``misalignment_std_m``); with ``model="as-built"`` also quadrant
gains drawn within ``+-gain_spread``, a dead cross of ``quadrant_gap`` and luminaires of
``led_radius`` (an :class:`~qada_gtsam.simulation.AsBuiltTruth`, as ``qada montecarlo
as-built`` draws them). The log is calibrated as ``qada calibrate --kind moving`` does
(:func:`~qada_gtsam.pipelines.calibrate.calibrate_log`), the receiver file it would write is built and
read back (:func:`~qada_gtsam.pipelines.calibrate.calibrated_receiver`), and the same log is tracked
with it in each mode as ``qada track`` does (:func:`~qada_gtsam.pipelines.track.track_log`): the
poses' covariances carry the file's parameter covariance (the consider form). With
``compare_exact`` each mode also tracks with the file's parameters taken as exact (what ``qada
track`` reported before), and ``smooth`` with the true parameters (the APE of a perfect
calibration).

Per mode: the mean NEES of the 6-dof poses against the truth, the fraction in the chi-square(6)
95% band, the APE (position RMSE, m); per trial the calibrated ``h``'s error over its reported
std.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from qada_gtsam.config import ReceiverSpec
from qada_gtsam.evaluation import nees_in_band, pose_errors, pose_nees
from qada_gtsam.intrinsics import PARAMETER_NAMES, Intrinsics, ReceiverModel
from qada_gtsam.pipelines.calibrate import calibrate_log, calibrated_receiver
from qada_gtsam.pipelines.common import TRACK_MODES
from qada_gtsam.pipelines.track import track_log
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulated_logs import office_circle_log
from qada_gtsam.simulation import AsBuiltTruth
from qada_gtsam.trajectory_metrics import evaluate_trajectory

#: The acceptance of issue 24: mean NEES band (6 dof), and |h error| / std bound.
NEES_BAND = (4.5, 8.0)
H_SIGMAS = 3.0
#: An epoch whose attitude is off by more than this (rad) is a gross failure (a wrong minimum,
#: e.g. a mirrored pose), counted apart: its NEES is no measure of the covariance's scale.
GROSS_ROTATION_RAD = 0.5


@dataclass(frozen=True)
class SelfCalibrationStudy:
    """Settings (module docstring); lengths in m, durations in s, power in W."""

    trials: int = 10
    seed: int = 0
    duration_s: float = 20.0
    power_w: float = 5.0
    model: str = ReceiverModel.PAPER.value
    modes: tuple[str, ...] = TRACK_MODES
    design_h_m: float = 3.0e-3
    true_h_m: float = 3.1e-3
    misalignment_std_m: float = 0.3e-3
    wobble_deg: float = 10.0
    gain_spread: float = 0.015
    quadrant_gap: float = 40e-6
    led_radius: float = 0.03
    compare_exact: bool = True

    def __post_init__(self) -> None:
        ReceiverModel(self.model)
        unknown = sorted(set(self.modes) - set(TRACK_MODES))
        if unknown or not self.modes:
            raise ValueError(f"modes must be among {TRACK_MODES}, got {list(self.modes)}")
        if self.trials < 1 or not (self.duration_s > 0 and self.power_w > 0):
            raise ValueError("need trials >= 1, duration_s > 0 and power_w > 0")
        if not (self.design_h_m > 0 and self.true_h_m > 0 and self.misalignment_std_m >= 0):
            raise ValueError("the heights must be positive and the misalignment std >= 0")
        AsBuiltTruth((1.0 + self.gain_spread,) * 4, self.quadrant_gap, self.led_radius)


def trial_truth(study: SelfCalibrationStudy, trial: int) -> tuple[Intrinsics, AsBuiltTruth]:
    """The trial's true km and h, and its build (ideal for the paper's model)."""
    draw = np.random.default_rng([study.seed, trial, 1])
    um, vm = draw.normal(0.0, study.misalignment_std_m, size=2)
    intrinsics = Intrinsics(float(um), float(vm), study.true_h_m)
    if study.model == ReceiverModel.PAPER.value:
        return intrinsics, AsBuiltTruth()
    gains = 1.0 + draw.uniform(-study.gain_spread, study.gain_spread, size=4)
    return intrinsics, AsBuiltTruth(tuple(gains), study.quadrant_gap, study.led_radius)


def _nees(track, truth, stamps: np.ndarray) -> tuple[np.ndarray, int]:
    """Each pose's NEES (NaN without a pose or covariance) and the number of poses whose
    covariance is singular (NaN too, counted)."""
    index = np.searchsorted(truth.stamps_ns, stamps)
    nees, singular = np.full(len(track.poses), np.nan), 0
    for row, (pose, covariance) in enumerate(zip(track.poses, track.covariances, strict=True)):
        try:
            nees[row] = pose_nees([pose], [covariance], truth.world_R_rx[index[row]][None],
                                  truth.world_t_rx[index[row]][None])[0]
        except np.linalg.LinAlgError:
            singular += 1
    return nees, singular


def _mode_row(track, truth, stamps: np.ndarray) -> dict:
    """NEES (mean, median, in band), APE of one track against the truth, and the gross
    failures (:data:`GROSS_ROTATION_RAD`) with the mean NEES without them."""
    nees, singular = _nees(track, truth, stamps)
    finite = nees[np.isfinite(nees)]
    evaluation = evaluate_trajectory(track.track(), truth)
    index = np.searchsorted(truth.stamps_ns, stamps)
    _, rotation_error = pose_errors(track.poses, truth.world_R_rx[index], truth.world_t_rx[index])
    gross = np.isfinite(nees) & (rotation_error > GROSS_ROTATION_RAD)
    kept = nees[np.isfinite(nees) & ~gross]
    return {"nees_mean": float(np.mean(finite)) if finite.size else float("nan"),
            "gross_epochs": int(gross.sum()),
            "nees_mean_without_gross": float(np.mean(kept)) if kept.size else float("nan"),
            "nees_median": float(np.median(finite)) if finite.size else float("nan"),
            "nees_in_band": nees_in_band(nees), "nees_epochs": int(finite.size),
            "singular_covariances": singular,
            "ape_m": evaluation.ape_position.rmse, "coverage": track.coverage,
            "seconds": track.seconds, "considered": list(track.considered)}


def _tracked_row(data, receiver: ReceiverSpec, mode: str, truth, **options) -> dict:
    """:func:`_mode_row` of ``qada track`` in ``mode``, or the failure (counted in the summary,
    never the end of the study)."""
    try:
        track = track_log(data, receiver, mode=mode, **options)
    except Exception as error:  # a failure is a result of the study
        return {"failed": f"{type(error).__name__}: {error}"}
    return _mode_row(track, truth, data.stamps_ns)


def self_calibration_trial(study: SelfCalibrationStudy, trial: int) -> dict:
    """One log: the calibration's errors and stds, and every mode's row."""
    office = load_scenario("paper_office")
    design = office.receiver.with_intrinsics(Intrinsics(0.0, 0.0, study.design_h_m))
    design = ReceiverSpec.from_dict(design.to_dict())
    true_intrinsics, build = trial_truth(study, trial)
    simulated = office_circle_log(np.random.default_rng([study.seed, trial, 0]),
                                  power_w=study.power_w, duration_s=study.duration_s,
                                  wobble_deg=study.wobble_deg, receiver=design,
                                  true_intrinsics=true_intrinsics, as_built=build)
    data = log_epochs(simulated.log, simulated.led_map, simulated.receiver)
    start = time.perf_counter()
    calibration = calibrate_log(data, simulated.receiver, kind="moving", model=study.model)
    calibration_s = time.perf_counter() - start
    names = calibration.observability.names
    rows = [PARAMETER_NAMES.index(name) for name in names]
    error = (calibration.intrinsics.parameter_vector()[rows]
             - simulated.true_intrinsics.parameter_vector()[rows])
    std = calibration.observability.std
    receiver = ReceiverSpec.from_dict(calibrated_receiver(simulated.receiver,
                                                          calibration).to_dict())
    tracked = log_epochs(simulated.log, simulated.led_map, receiver)
    truth = simulated.log.ground_truth
    out = {"trial": trial, "true": simulated.true_intrinsics.parameters_dict(),
           "calibration": {"names": names, "error": error.tolist(), "std": std.tolist(),
                           "h_error_over_std": float(error[2] / std[2]),
                           "converged": calibration.converged, "reason": calibration.reason,
                           "poorly_observable": calibration.observability.poorly_observable,
                           "seconds": calibration_s},
           "modes": {}, "exact": {}}
    for mode in study.modes:
        out["modes"][mode] = _tracked_row(tracked, receiver, mode, truth)
        if study.compare_exact:
            out["exact"][mode] = _tracked_row(tracked, receiver, mode, truth,
                                              intrinsics=receiver.intrinsics)
    if study.compare_exact:
        out["true_parameters_smooth_ape_m"] = _mode_row(
            track_log(tracked, receiver, mode="smooth", intrinsics=simulated.true_intrinsics),
            truth, tracked.stamps_ns)["ape_m"]
    return out


def summarize(study: SelfCalibrationStudy, trials: list[dict]) -> dict:
    """Per mode the mean over all epochs' NEES of every log (and the mean of the logs' means),
    the in-band fraction and the APE RMS over the logs; the h errors within ``H_SIGMAS``."""
    summary: dict = {"modes": {}, "exact": {}}
    for key in ("modes", "exact"):
        for mode in study.modes:
            everything = [trial[key][mode] for trial in trials if mode in trial[key]]
            rows = [row for row in everything if not row.get("failed")]
            if not rows:
                continue
            epochs = np.array([row["nees_epochs"] for row in rows])
            means = np.array([row["nees_mean"] for row in rows])
            bands = np.array([row["nees_in_band"] for row in rows])
            summary[key][mode] = {
                "nees_mean": float(np.nansum(means * epochs) / epochs.sum()),
                "nees_mean_of_log_means": float(np.nanmean(means)),
                "nees_median_of_log_medians": float(np.nanmedian([r["nees_median"]
                                                                  for r in rows])),
                "nees_in_band": float(np.nansum(bands * epochs) / epochs.sum()),
                "ape_rms_m": float(np.sqrt(np.mean([r["ape_m"] ** 2 for r in rows]))),
                "worst_log_nees_mean": float(np.nanmax(means)),
                "failed_logs": len(everything) - len(rows),
                "failures": [row["failed"] for row in everything if row.get("failed")],
                "gross_epochs": int(sum(r["gross_epochs"] for r in rows)),
                "nees_mean_without_gross": float(np.nansum(
                    [r["nees_mean_without_gross"] * (r["nees_epochs"] - r["gross_epochs"])
                     for r in rows]) / (epochs.sum() - sum(r["gross_epochs"] for r in rows))),
            }
            if key == "modes":
                summary[key][mode]["nees_mean_in_band"] = bool(
                    NEES_BAND[0] <= summary[key][mode]["nees_mean"] <= NEES_BAND[1])
    ratios = np.array([trial["calibration"]["h_error_over_std"] for trial in trials])
    summary["h"] = {"error_over_std": ratios.tolist(),
                    "within_3_std": int(np.sum(np.abs(ratios) <= H_SIGMAS)),
                    "logs": len(trials), "rms_error_over_std": float(np.sqrt(np.mean(ratios**2))),
                    "rms_error_m": float(np.sqrt(np.mean([t["calibration"]["error"][2] ** 2
                                                          for t in trials]))),
                    "mean_std_m": float(np.mean([t["calibration"]["std"][2] for t in trials]))}
    summary["calibration_failures"] = sum(not t["calibration"]["converged"] for t in trials)
    summary["poorly_observable_logs"] = sum(bool(t["calibration"]["poorly_observable"])
                                            for t in trials)
    if study.compare_exact:
        summary["true_parameters_smooth_ape_rms_m"] = float(np.sqrt(np.mean(
            [t["true_parameters_smooth_ape_m"] ** 2 for t in trials])))
    return summary


def run_self_calibration_study(study: SelfCalibrationStudy,
                               progress: Callable[[int], None] | None = None) -> dict:
    """Every trial and the summary (:func:`summarize`)."""
    trials = []
    for trial in range(study.trials):
        trials.append(self_calibration_trial(study, trial))
        if progress is not None:
            progress(trial + 1)
    return {"settings": asdict(study), "summary": summarize(study, trials), "trials": trials}
