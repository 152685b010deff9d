"""``qada montecarlo consistency``: are the trackers' poses and covariances honest (issue 24)?

Per power and trial an office-circle log (:func:`~qada_gtsam.simulated_logs.office_circle_log`:
50 Hz, the paper's 25 LEDs, wobble, a random start on the circle and random wobble phases),
imported as a bag would be (:func:`~qada_gtsam.rss_log.log_epochs`, with its dark rule), then
tracked by :func:`~qada_gtsam.pipelines.track.track_log` in every mode, as ``qada track`` does.
Against the truth, per mode:

- the error along the boresight (the estimate's z axis, estimate minus truth, m) beside the
  reported std along it: its mean over the epochs of all logs, that mean over the RMS reported
  std, and the t statistic of the per-log means across the logs (a bias that the logs share);
- the NEES of the 6-dof pose (mean, and the fraction inside the chi-square(6) 95% band);
- the position RMSE, the epochs with a pose, and the logs that failed (an exception, named).

The receiver file either states the noise level (``noise_known``) or not, in which case the
importer's dark-quadrant level serves, as for a log from an unknown receiver.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np

from qada_gtsam.evaluation import nees_in_band
from qada_gtsam.pipelines.common import TRACK_MODES
from qada_gtsam.pipelines.track import track_log
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.simulated_logs import office_circle_log


@dataclass(frozen=True)
class ConsistencyStudy:
    """Settings (module docstring): ``trials`` logs of ``duration_s`` at each of ``powers_w``."""

    powers_w: tuple[float, ...] = (5.0, 1.0, 0.5)
    trials: int = 8
    seed: int = 0
    duration_s: float = 20.0
    modes: tuple[str, ...] = TRACK_MODES
    wobble_deg: float = 10.0
    noise_known: bool = True

    def __post_init__(self) -> None:
        if self.trials < 1 or not self.duration_s > 0 or not self.powers_w:
            raise ValueError("need trials >= 1, duration_s > 0 and at least one power")
        if any(not power > 0 for power in self.powers_w):
            raise ValueError(f"every power must be positive, got {self.powers_w}")
        unknown = [mode for mode in self.modes if mode not in TRACK_MODES]
        if unknown or not self.modes:
            raise ValueError(f"modes must be among {', '.join(TRACK_MODES)}, got {self.modes}")


def consistency_log(study: ConsistencyStudy, power_w: float, trial: int):
    """The trial's simulated log (its own stream ``[seed, trial, power in mW]``), its epochs and
    the true poses at them."""
    rng = np.random.default_rng([study.seed, trial, round(power_w * 1000)])
    lap_phase = float(rng.uniform(0.0, 2 * np.pi))
    simulated = office_circle_log(rng, power_w=power_w, duration_s=study.duration_s,
                                  wobble_deg=study.wobble_deg, lap_phase_rad=lap_phase)
    receiver = simulated.receiver if study.noise_known else replace(simulated.receiver,
                                                                    noise_std=None)
    data = log_epochs(simulated.log, simulated.led_map, receiver)
    truth = simulated.log.ground_truth
    index = np.searchsorted(truth.stamps_ns, data.stamps_ns)
    return data, receiver, truth.world_R_rx[index], truth.world_t_rx[index]


def track_errors(poses: Sequence, covariances: Sequence, world_R_rx: np.ndarray,
                 world_t_rx: np.ndarray) -> dict[str, np.ndarray]:
    """Per epoch: the tangent error ``Log(estimate^-1 truth)`` (``[omega, v]``, NaN without a
    pose), the boresight error (estimate minus truth along the estimate's z, m), the reported
    boresight std (m) and the NEES (NaN without a covariance)."""
    import gtsam

    count = len(poses)
    tangent = np.full((count, 6), np.nan)
    boresight_std = np.full(count, np.nan)
    nees = np.full(count, np.nan)
    for index, (pose, covariance) in enumerate(zip(poses, covariances, strict=True)):
        if pose is None:
            continue
        truth = gtsam.Pose3(gtsam.Rot3(world_R_rx[index]), gtsam.Point3(*world_t_rx[index]))
        tangent[index] = pose.localCoordinates(truth)
        if covariance is not None and np.all(np.isfinite(covariance)):
            boresight_std[index] = np.sqrt(max(covariance[5, 5], 0.0))
            try:
                nees[index] = tangent[index] @ np.linalg.solve(covariance, tangent[index])
            except np.linalg.LinAlgError:  # a singular covariance claims a zero std somewhere
                nees[index] = np.inf
    position = np.array([np.nan if pose is None else
                         np.linalg.norm(np.asarray(pose.translation()) - world_t_rx[i])
                         for i, pose in enumerate(poses)])
    return {"tangent": tangent, "boresight": -tangent[:, 5], "boresight_std": boresight_std,
            "nees": nees, "position": position}


def consistency_trial(study: ConsistencyStudy, power_w: float, trial: int) -> dict:
    """One log tracked in every mode: per mode its per-epoch sums (module docstring) or the
    failure."""
    data, receiver, rotations, positions = consistency_log(study, power_w, trial)
    row: dict = {"power_w": power_w, "trial": trial, "epochs": len(data.epochs)}
    for mode in study.modes:
        start = time.perf_counter()
        try:
            track = track_log(data, receiver, mode=mode, with_fit=False)
        except Exception as error:
            row[mode] = {"failed": f"{type(error).__name__}: {error}"}
            continue
        errors = track_errors(track.poses, track.covariances, rotations, positions)
        boresight, std, nees = errors["boresight"], errors["boresight_std"], errors["nees"]
        rated = np.isfinite(boresight) & np.isfinite(std)
        row[mode] = {
            "failed": None, "seconds": time.perf_counter() - start,
            "posed": int(np.count_nonzero(np.isfinite(boresight))),
            "boresight_mean_m": float(np.mean(boresight[rated])) if rated.any() else None,
            "boresight_sum_m": float(np.sum(boresight[rated])),
            "boresight_std_sq_sum_m2": float(np.sum(std[rated] ** 2)),
            "rated": int(np.count_nonzero(rated)),
            "position_sq_sum_m2": float(np.nansum(errors["position"] ** 2)),
            "nees": [float(v) for v in nees[np.isfinite(nees)]],
            "singular_covariances": int(np.count_nonzero(np.isinf(nees))),
            "withheld": track.withheld, "ambiguous": track.ambiguous, "curved": track.curved,
            "start_waited": track.start_waited, "dark_rule_dropped": track.dark_rule_dropped,
            "warnings": list(track.warnings)}
    return row


def summarize(trials: list[dict], modes: Sequence[str]) -> dict:
    """Per power and mode: failed logs, epochs with a pose, boresight bias (mm, over its std,
    and its t across logs), NEES (mean, in the 95% band) and position RMSE (cm)."""
    summary: dict = {}
    for power in sorted({row["power_w"] for row in trials}, reverse=True):
        rows = [row for row in trials if row["power_w"] == power]
        per_power = {}
        for mode in modes:
            runs = [row[mode] for row in rows]
            good = [run for run in runs if run["failed"] is None and run["rated"] > 0]
            failed = [run["failed"] for run in runs if run["failed"] is not None]
            if not good:
                per_power[mode] = {"logs": len(runs), "failed": len(runs), "failures": failed}
                continue
            rated = sum(run["rated"] for run in good)
            mean = sum(run["boresight_sum_m"] for run in good) / rated
            std = np.sqrt(sum(run["boresight_std_sq_sum_m2"] for run in good) / rated)
            log_means = np.array([run["boresight_mean_m"] for run in good])
            spread = np.std(log_means, ddof=1) if log_means.size > 1 else np.nan
            nees = np.concatenate([np.asarray(run["nees"]) for run in good])
            singular = sum(run["singular_covariances"] for run in good)
            in_band = nees_in_band(nees) * nees.size / max(nees.size + singular, 1)
            posed = sum(run["posed"] for run in good)
            epochs = sum(row["epochs"] for row, run in zip(rows, runs, strict=True)
                         if run["failed"] is None)
            per_power[mode] = {
                "logs": len(runs), "failed": len(failed), "failures": failed,
                "coverage": posed / epochs,
                "boresight_bias_mm": mean * 1e3, "boresight_std_mm": float(std) * 1e3,
                "bias_over_std": float(mean / std),
                "bias_t": float(np.mean(log_means) / (spread / np.sqrt(log_means.size))),
                "nees_mean": float(np.mean(nees)) if nees.size else float("nan"),
                "nees_in_band": float(in_band), "singular_covariances": singular,
                "position_rmse_cm": 100 * float(np.sqrt(
                    sum(run["position_sq_sum_m2"] for run in good) / posed)),
                **{key: sum(run[key] for run in good) for key in
                   ("withheld", "ambiguous", "curved", "start_waited", "dark_rule_dropped")},
                "seconds_per_log": float(np.mean([run["seconds"] for run in good]))}
        summary[f"{power:g}"] = per_power
    return summary


def passes(entry: dict) -> dict[str, bool]:
    """The issue's acceptance per (power, mode) entry: no log failed, the boresight bias below
    0.1 of its std or not significant (|t| < 3), mean NEES in [4.5, 8] and >= 0.93 in band."""
    if entry.get("failed", 0) or "nees_mean" not in entry:
        return {"no_failure": False}
    return {"no_failure": True,
            "bias": abs(entry["bias_over_std"]) < 0.1 or abs(entry["bias_t"]) < 3,
            "nees_mean": 4.5 <= entry["nees_mean"] <= 8.0,
            "nees_in_band": entry["nees_in_band"] >= 0.93}


def run_consistency_study(study: ConsistencyStudy,
                          progress: Callable[[int], None] | None = None) -> dict:
    """Every trial at every power, and the summary with the acceptance per entry."""
    trials = []
    for power in study.powers_w:
        for trial in range(study.trials):
            trials.append(consistency_trial(study, power, trial))
            if progress is not None:
                progress(len(trials))
    summary = summarize(trials, study.modes)
    verdicts = {power: {mode: passes(entry) for mode, entry in modes.items()}
                for power, modes in summary.items()}
    for row in trials:  # the NEES lists are summarized; keep the JSON small
        for mode in study.modes:
            if isinstance(row.get(mode), dict):
                values = np.asarray(row[mode].pop("nees", []), dtype=float)
                row[mode]["nees_mean"] = float(values.mean()) if values.size else None
    return {"settings": asdict(study), "summary": summary, "acceptance": verdicts,
            "trials": trials}
