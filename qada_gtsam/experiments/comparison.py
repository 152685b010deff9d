"""``qada compare``: the proposed estimators against the camera baselines in the settings of the
paper's Fig. 5a (calibration against SNR) and Fig. 7 (pose against LED power).

Every method runs on the same draws. Each row gives, per method, the RMSE over the draws it
succeeded on, its failure count, and the RMSE over the draws on which every method succeeded
(``common``), which compares them without one method's failures favouring it. Bounds (the
closed-form ones: eq. 35, the sandwich and the raw-RSS CRB) are over the common draws.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from qada_gtsam.experiments.calibration_study import (
    CalibrationStudy,
    add_intrinsics_bounds,
    calibration_trials,
)
from qada_gtsam.experiments.pose_study import PoseStudy, Variant, add_pose_bounds, pose_trials
from qada_gtsam.experiments.summary import ErrorAndBounds, Failures

FIG5A_SNR_DB = (25.0, 35.0, 45.0, 55.0, 65.0)
FIG5A_METHODS = ("lsm", "lsm-weighted", "bas")
#: Fig. 7's powers: (1 + 2m) 10^n W, m = 0..4, n = 0..1.
FIG7_POWERS_W = tuple(float((1 + 2 * m) * 10**n) for n in (0, 1) for m in range(5))
#: Fig. 7's methods with the paper's names: (method, intrinsics, PnP solver).
FIG7_VARIANTS: dict[str, Variant] = {
    "LSM": ("lsm", "calibrated", "sqpnp"),
    "LSM-weighted": ("lsm-weighted", "calibrated", "sqpnp"),
    "LSM-K": ("lsm", "exact", "sqpnp"),
    "LSM-X": ("lsm", "design", "sqpnp"),
    "BAS": ("bas", "calibrated", "sqpnp"),
    "PnP": ("pnp", "calibrated", "sqpnp"),
}


def _row(errors: dict[str, list], bounds: list, quantities: dict[str, slice],
         add_bounds: Callable) -> dict:
    """Summaries of one setting from per-draw errors (vectors or failure reasons) per method."""
    labels = list(errors)
    count = len(next(iter(errors.values())))
    common = [i for i in range(count) if all(not isinstance(errors[m][i], str) for m in labels)]
    row: dict = {"methods": {}, "common_draws": len(common), "draws": count}
    for label in labels:
        failures = Failures()
        own = {q: ErrorAndBounds() for q in quantities}
        shared = {q: ErrorAndBounds() for q in quantities}
        for index, error in enumerate(errors[label]):
            if isinstance(error, str):
                failures.add(error)
                continue
            for quantity, part in quantities.items():
                value = float(error[part] @ error[part])
                own[quantity].squared_errors.append(value)
                if index in common:
                    shared[quantity].squared_errors.append(value)
        row["methods"][label] = {
            quantity: {"rmse": own[quantity].to_dict()["rmse"],
                       "rmse_common": shared[quantity].to_dict()["rmse"]}
            for quantity in quantities}
        row["methods"][label]["failures"] = failures.to_dict()
    summaries = {q: ErrorAndBounds() for q in quantities}
    for index in common:
        add_bounds(*summaries.values(), bounds[index])
    row["bounds"] = {q: summaries[q].to_dict(with_rmse=False) for q in quantities}
    return row


def _ratios(row: dict, quantities: Sequence[str], pairs: Sequence[tuple[str, str]]) -> None:
    """``rmse_common`` ratios ``proposed / baseline`` (below 1: the proposed method is better)."""
    methods = row["methods"]
    row["ratios"] = {
        f"{a}/{b}": {q: methods[a][q]["rmse_common"] / methods[b][q]["rmse_common"]
                     for q in quantities}
        for a, b in pairs if a in methods and b in methods}


def compare_calibration(snrs: Sequence[float] = FIG5A_SNR_DB,
                        methods: Sequence[str] = FIG5A_METHODS, *, trials: int = 100,
                        seed: int = 0, progress: Callable[[int], None] | None = None) -> dict:
    """Fig. 5a setting (NL = 25, NT = 4, theta_beta = pi/9): one row per effective SNR (dB).

    ``progress`` is called with the number of draws done (of ``len(snrs) * trials``).
    """
    rows = {}
    done = 0
    for snr in snrs:
        study = CalibrationStudy(snr_db=snr, trials=trials, seed=seed, exact_bounds=False)
        errors: dict[str, list] = {method: [] for method in methods}
        bounds = []
        for trial in calibration_trials(study, methods):
            for method in methods:
                errors[method].append(trial.errors[method])
            bounds.append(trial.bounds)
            done += 1
            if progress:
                progress(done)
        row = _row(errors, bounds, {"km": slice(0, 2), "h": slice(2, 3)}, add_intrinsics_bounds)
        _ratios(row, ("km", "h"), [("lsm", "bas"), ("lsm-weighted", "bas")])
        rows[f"{snr:g}"] = row
    return {"setting": "fig5a", "trials": trials, "seed": seed, "rows": rows,
            "units": "m", "row_key": "effective SNR, dB"}


def compare_pose(powers: Sequence[float] = FIG7_POWERS_W,
                 variants: dict[str, Variant] | None = None, *, trials: int = 5,
                 samples: int = 100, seed: int = 0,
                 progress: Callable[[int], None] | None = None) -> dict:
    """Fig. 7 setting (office path, receiver up): one row per LED power (W).

    ``progress`` is called with the number of path draws done (of ``len(powers) * trials``).
    """
    variants = variants or FIG7_VARIANTS
    rows = {}
    done = 0
    for power in powers:
        study = PoseStudy(power_w=power, trials=trials, samples=samples, seed=seed,
                          exact_bounds=False)
        errors: dict[str, list] = {label: [] for label in variants}
        bounds = []
        snrs = []
        for draw, _, _ in pose_trials(study, variants):
            for sample in draw:
                for label in variants:
                    errors[label].append(sample.errors[label])
                bounds.append(sample.bounds)
                if sample.bounds is not None:
                    snrs.append(sample.bounds.mean_snr)
            done += 1
            if progress:
                progress(done)
        row = _row(errors, bounds, {"position": slice(3, 6), "orientation": slice(0, 3)},
                   add_pose_bounds)
        row["mean_received_snr_db"] = float(10 * np.log10(np.mean(snrs))) if snrs else None
        _ratios(row, ("position", "orientation"),
                [("LSM", "PnP"), ("LSM-weighted", "PnP"), ("LSM", "BAS"), ("LSM-weighted", "BAS")])
        rows[f"{power:g}"] = row
    return {"setting": "fig7", "trials": trials, "samples": samples, "seed": seed,
            "rows": rows, "units": "m, rad", "row_key": "LED power, W"}
