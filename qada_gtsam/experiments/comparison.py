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
    CalibrationTrial,
    add_intrinsics_bounds,
    calibration_trials,
)
from qada_gtsam.experiments.parallel import run_chunks, trial_chunks
from qada_gtsam.experiments.pose_study import (
    PoseSample,
    PoseStudy,
    Variant,
    add_pose_bounds,
    pose_trials,
)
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


def _calibration_chunk(study: CalibrationStudy, methods: tuple[str, ...],
                       trials: range) -> list[CalibrationTrial]:
    return list(calibration_trials(study, methods, trials=trials))


def pose_chunk(study: PoseStudy, variants: dict[str, Variant], trials: range,
               bounds: bool = True) -> list[list[PoseSample]]:
    """The samples of the draws ``trials`` (a task for :func:`run_chunks`)."""
    return [samples for samples, _, _ in pose_trials(study, variants, trials=trials,
                                                     bounds=bounds)]


def _tasks(studies: dict, extra: tuple) -> tuple[list[tuple], list[int], list[int]]:
    """Chunked tasks of every study, their trial counts, and the number of chunks per study."""
    tasks, weights, counts = [], [], []
    for study in studies.values():
        chunks = trial_chunks(study.trials)
        tasks += [(study, *extra, chunk) for chunk in chunks]
        weights += [len(chunk) for chunk in chunks]
        counts.append(len(chunks))
    return tasks, weights, counts


def sweep_calibration(studies: dict[str, CalibrationStudy], methods: Sequence[str] = FIG5A_METHODS,
                      *, jobs: int = 1, progress: Callable[[int], None] | None = None,
                      scheduler: str | None = None) -> dict:
    """One row (see the module docstring) per calibration study; ``progress`` gets trials done;
    ``jobs`` processes or a Dask ``scheduler`` address (:func:`run_chunks`)."""
    methods = tuple(methods)
    tasks, weights, counts = _tasks(studies, (methods,))
    results = run_chunks(_calibration_chunk, tasks, jobs=jobs, weights=weights, progress=progress,
                         scheduler=scheduler)
    rows, start = {}, 0
    for (key, _), count in zip(studies.items(), counts, strict=True):
        trials = [trial for chunk in results[start:start + count] for trial in chunk]
        start += count
        errors = {method: [trial.errors[method] for trial in trials] for method in methods}
        bounds = [trial.bounds for trial in trials]
        row = _row(errors, bounds, {"km": slice(0, 2), "h": slice(2, 3)}, add_intrinsics_bounds)
        row["mean_received_snr_db"] = _mean_snr_db(bounds)
        _ratios(row, ("km", "h"), [("lsm", "bas"), ("lsm-weighted", "bas")])
        rows[key] = row
    return rows


def sweep_pose(studies: dict[str, PoseStudy], variants: dict[str, Variant] | None = None, *,
               jobs: int = 1, progress: Callable[[int], None] | None = None,
               scheduler: str | None = None) -> dict:
    """One row per pose study (all samples of all draws); ``progress`` gets path draws done."""
    variants = variants or FIG7_VARIANTS
    tasks, weights, counts = _tasks(studies, (variants,))
    results = run_chunks(pose_chunk, tasks, jobs=jobs, weights=weights, progress=progress,
                         scheduler=scheduler)
    rows, start = {}, 0
    for (key, _), count in zip(studies.items(), counts, strict=True):
        samples = [sample for chunk in results[start:start + count] for draw in chunk
                   for sample in draw]
        start += count
        errors = {label: [sample.errors[label] for sample in samples] for label in variants}
        bounds = [sample.bounds for sample in samples]
        row = _row(errors, bounds, {"position": slice(3, 6), "orientation": slice(0, 3)},
                   add_pose_bounds)
        row["mean_received_snr_db"] = _mean_snr_db(bounds)
        pairs = [(a, b) for a in ("LSM", "LSM-weighted") for b in ("PnP", "BAS")]
        _ratios(row, ("position", "orientation"), pairs)
        rows[key] = row
    return rows


def _mean_snr_db(bounds: list) -> float | None:
    snrs = [b.mean_snr for b in bounds if b is not None]
    return float(10 * np.log10(np.mean(snrs))) if snrs else None


def compare_calibration(snrs: Sequence[float] = FIG5A_SNR_DB,
                        methods: Sequence[str] = FIG5A_METHODS, *, trials: int = 100,
                        seed: int = 0, jobs: int = 1,
                        progress: Callable[[int], None] | None = None,
                        scheduler: str | None = None) -> dict:
    """Fig. 5a setting (NL = 25, NT = 4, theta_beta = pi/9): one row per effective SNR (dB).

    ``progress`` is called with the number of draws done (of ``len(snrs) * trials``).
    """
    studies = {f"{snr:g}": CalibrationStudy(snr_db=snr, trials=trials, seed=seed,
                                            exact_bounds=False) for snr in snrs}
    return {"setting": "fig5a", "trials": trials, "seed": seed,
            "rows": sweep_calibration(studies, methods, jobs=jobs, progress=progress,
                                      scheduler=scheduler),
            "units": "m", "row_key": "effective SNR, dB"}


def compare_pose(powers: Sequence[float] = FIG7_POWERS_W,
                 variants: dict[str, Variant] | None = None, *, trials: int = 5,
                 samples: int = 100, seed: int = 0, jobs: int = 1,
                 progress: Callable[[int], None] | None = None,
                 scheduler: str | None = None) -> dict:
    """Fig. 7 setting (office path, receiver up): one row per LED power (W).

    ``progress`` is called with the number of path draws done (of ``len(powers) * trials``).
    """
    studies = {f"{power:g}": PoseStudy(power_w=power, trials=trials, samples=samples, seed=seed,
                                       exact_bounds=False) for power in powers}
    return {"setting": "fig7", "trials": trials, "samples": samples, "seed": seed,
            "rows": sweep_pose(studies, variants, jobs=jobs, progress=progress,
                               scheduler=scheduler),
            "units": "m, rad", "row_key": "LED power, W"}
