"""The paper's section 4 figures as sweeps of the Monte Carlo studies (``qada reproduce``).

Each figure sweeps one setting, runs every method on the same draws (see
:mod:`qada_gtsam.experiments.comparison`) and returns its curves: per panel (``km``/``h`` or
``position``/``orientation``), per curve, the points ``(x, y)``. RMSEs are over the draws on which
every method of the figure succeeded; failures are kept per method. ``rMCRB`` is eq. 35 (the exact
form of eq. 30-34 agrees within 0.1% from 45 dB up, REPRODUCTION.md), ``rMCRB-LS`` the bound of the
unweighted estimators (the sandwich), ``rCRB`` eq. 36. Curves named ``*-W`` are this project's
Sigma-weighted estimator, which the paper does not have. Fig. 10/11 give distributions instead:
the CDF of the errors on the office grid, and the probability of small errors, failures counted as
infinite errors.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from qada_gtsam.experiments.calibration_study import CalibrationStudy
from qada_gtsam.experiments.comparison import (
    FIG7_POWERS_W,
    FIG7_VARIANTS,
    pose_chunk,
    sweep_calibration,
    sweep_pose,
)
from qada_gtsam.experiments.parallel import run_chunks, trial_chunks
from qada_gtsam.experiments.pose_study import PoseStudy

#: Paper names of the calibration methods.
CALIBRATION_CURVES = {"CAL": "lsm", "CAL-W": "lsm-weighted", "BAS": "bas"}
POSE_CURVES = {"LSM": "LSM", "LSM-W": "LSM-weighted", "LSM-K": "LSM-K", "LSM-X": "LSM-X",
               "BAS": "BAS", "PnP": "PnP"}
BOUND_CURVES = {"rMCRB": "rmcrb_high_snr", "rMCRB-LS": "rsandwich", "rCRB": "rcrb"}


@dataclass(frozen=True)
class FigureSpec:
    """How to compute and draw one figure."""

    name: str
    title: str
    x_label: str
    panels: tuple[str, ...]
    units: dict[str, str]
    default_trials: int
    quick_trials: int
    x_log: bool = False
    y_log: bool = True
    y_label: str = "RMSE {panel} ({unit})"


@dataclass
class FigureData:
    """Computed curves of a figure, with the rows they came from (plain data for JSON)."""

    spec: FigureSpec
    curves: dict[str, dict[str, list[tuple[float, float]]]]
    rows: dict[str, dict]
    settings: dict = field(default_factory=dict)


def _curves(rows: dict[str, dict], x_of: Callable[[str, dict], float], panels: tuple[str, ...],
            method_curves: dict[str, str]) -> dict[str, dict[str, list[tuple[float, float]]]]:
    curves: dict[str, dict[str, list[tuple[float, float]]]] = {p: {} for p in panels}
    for key, row in rows.items():
        x = x_of(key, row)
        for panel in panels:
            for name, method in method_curves.items():
                if method in row["methods"]:
                    value = row["methods"][method][panel]["rmse_common"]
                    curves[panel].setdefault(name, []).append((x, value))
            for name, bound in BOUND_CURVES.items():
                if bound in row["bounds"][panel]:
                    curves[panel].setdefault(name, []).append((x, row["bounds"][panel][bound]))
    return curves


def _snr_x(_: str, row: dict) -> float:
    return float(row["mean_received_snr_db"])


def _key_x(key: str, _: dict) -> float:
    return float(key)


@dataclass(frozen=True)
class Execution:
    """Where the trials run: ``jobs`` local processes or a Dask ``scheduler`` address."""

    jobs: int = 1
    scheduler: str | None = None


def _calibration_figure(spec: FigureSpec, studies: dict[str, CalibrationStudy],
                        x_of: Callable[[str, dict], float], run: Execution, progress) -> FigureData:
    rows = sweep_calibration(studies, tuple(CALIBRATION_CURVES.values()), jobs=run.jobs,
                             progress=progress, scheduler=run.scheduler)
    return FigureData(spec, _curves(rows, x_of, spec.panels, CALIBRATION_CURVES), rows)


def _pose_figure(spec: FigureSpec, studies: dict[str, PoseStudy], variants: dict,
                 x_of: Callable[[str, dict], float], run: Execution, progress) -> FigureData:
    rows = sweep_pose(studies, variants, jobs=run.jobs, progress=progress,
                      scheduler=run.scheduler)
    curves = {name: label for name, label in POSE_CURVES.items() if label in variants}
    return FigureData(spec, _curves(rows, x_of, spec.panels, curves), rows)


CAL_PANELS = ("km", "h")
POSE_PANELS = ("position", "orientation")
CAL_UNITS = {"km": "m", "h": "m"}
POSE_UNITS = {"position": "m", "orientation": "rad"}

SPECS = {
    "fig5a": FigureSpec("fig5a", "Calibration RMSE against SNR (NL = 25, NT = 4, theta_beta = pi/9)",
                        "mean received SNR (dB)", CAL_PANELS, CAL_UNITS, 300, 6),
    "fig5b": FigureSpec("fig5b", "Calibration RMSE against NL (45 dB, NT = 3, theta_beta = pi/9)",
                        "number of LEDs NL", CAL_PANELS, CAL_UNITS, 300, 6, x_log=True),
    "fig5c": FigureSpec("fig5c", "Calibration RMSE against NT (45 dB, NL = 25, theta_beta = pi/9)",
                        "number of poses NT", CAL_PANELS, CAL_UNITS, 300, 6, x_log=True),
    "fig5d": FigureSpec("fig5d", "Calibration RMSE against tilt (45 dB, NL = 25, NT = 4)",
                        "tilt theta_beta (rad)", CAL_PANELS, CAL_UNITS, 300, 6),
    "fig7": FigureSpec("fig7", "Pose RMSE on the office path against SNR (Pt = 1 ... 90 W)",
                       "mean received SNR (dB)", POSE_PANELS, POSE_UNITS, 20, 1),
    "fig8": FigureSpec("fig8", "Pose RMSE against LED power fluctuation sigma_kappa (Pt,m = 5 W)",
                       "sigma_kappa", POSE_PANELS, POSE_UNITS, 20, 1),
    "fig9": FigureSpec("fig9", "Pose RMSE against the calibration uncertainty (Pt = 5 W)",
                       "sigma_uv (m), with sigma_h = 2.22 sigma_uv", POSE_PANELS, POSE_UNITS, 20, 1,
                       x_log=True),
}
SPECS["fig10"] = FigureSpec(
    "fig10", "CDF of the pose error on the grid at zd = 2 m (up: tilt 0, tilted: up to pi/3)",
    "error (m, rad)", POSE_PANELS, POSE_UNITS, 4, 1, x_log=True, y_log=False,
    y_label="CDF of the {panel} error")
SPECS["fig11"] = FigureSpec(
    "fig11", "Probability of a position error < 1 m and an orientation error < 0.2 rad",
    "vertical distance zd (m)", POSE_PANELS, POSE_UNITS, 2, 1, y_log=False,
    y_label="P({panel} error below threshold)")
FIGURES = tuple(SPECS)
SIGMA_UV_55DB = 1.17e-5
#: Fig. 10/11: methods, tilt scenarios (degrees) and the thresholds of Fig. 11.
GRID_VARIANTS = {k: FIG7_VARIANTS[k] for k in ("LSM", "LSM-weighted", "BAS", "PnP")}
GRID_TILTS_DEG = {"up": 0.0, "tilted": 60.0}
GRID_THRESHOLDS = {"position": 1.0, "orientation": 0.2}
GRID_DISTANCES_M = (1.0, 1.5, 2.0, 2.5, 3.0)
_CDF_GRID = {"position": np.logspace(-4, 1, 61), "orientation": np.logspace(-5, 0.5, 61)}


def _grid_errors(study: PoseStudy, run: Execution, progress, done_before: int = 0
                 ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict]]:
    """Per method: position and orientation errors of every grid sample of every draw (inf where
    the method failed), and the failures by reason."""
    tasks = [(study, GRID_VARIANTS, chunk, False) for chunk in trial_chunks(study.trials, 1)]
    ticker = (lambda done: progress(done_before + done)) if progress else None
    draws = run_chunks(pose_chunk, tasks, jobs=run.jobs, progress=ticker, scheduler=run.scheduler)
    errors = {label: {"position": [], "orientation": []} for label in GRID_VARIANTS}
    failures: dict[str, dict] = {label: {} for label in GRID_VARIANTS}
    for chunk in draws:
        for samples in chunk:
            for sample in samples:
                for label, error in sample.errors.items():
                    if isinstance(error, str):
                        errors[label]["position"].append(np.inf)
                        errors[label]["orientation"].append(np.inf)
                        failures[label][error] = failures[label].get(error, 0) + 1
                    else:
                        errors[label]["position"].append(float(np.linalg.norm(error[3:])))
                        errors[label]["orientation"].append(float(np.linalg.norm(error[:3])))
    arrays = {label: {q: np.asarray(v) for q, v in e.items()} for label, e in errors.items()}
    return arrays, failures


def _grid_study(base: PoseStudy, quick: bool, tilt_deg: float, distance: float) -> PoseStudy:
    return replace(base, geometry="grid", tilt_max_deg=tilt_deg, vertical_distance_m=distance,
                   grid_spacing_m=0.5 if quick else 0.2, intrinsics="calibrated")


def _within(errors: dict[str, np.ndarray]) -> dict[str, float]:
    both = (errors["position"] < GRID_THRESHOLDS["position"]) & (
        errors["orientation"] < GRID_THRESHOLDS["orientation"])
    return {f"{q}_below_{GRID_THRESHOLDS[q]:g}": float(np.mean(errors[q] < GRID_THRESHOLDS[q]))
            for q in GRID_THRESHOLDS} | {"both_below": float(np.mean(both))}


def _fig10(spec: FigureSpec, base: PoseStudy, quick: bool, run: Execution, progress) -> FigureData:
    curves: dict[str, dict[str, list[tuple[float, float]]]] = {p: {} for p in spec.panels}
    rows = {}
    for index, (scenario, tilt) in enumerate(GRID_TILTS_DEG.items()):
        study = _grid_study(base, quick, tilt, 2.0)
        errors, failures = _grid_errors(study, run, progress, index * study.trials)
        for label, per in errors.items():
            name = f"{label} ({scenario})"
            for panel in spec.panels:
                values = per[panel]
                curves[panel][name] = [(float(x), float(np.mean(values <= x)))
                                       for x in _CDF_GRID[panel]]
            rows[name] = {"samples": int(per["position"].size), "failures": failures[label],
                          **_within(per)}
    return FigureData(spec, curves, rows)


def _fig11(spec: FigureSpec, base: PoseStudy, quick: bool, run: Execution, progress) -> FigureData:
    curves: dict[str, dict[str, list[tuple[float, float]]]] = {p: {} for p in spec.panels}
    rows = {}
    done = 0
    for scenario, tilt in GRID_TILTS_DEG.items():
        for distance in GRID_DISTANCES_M:
            study = _grid_study(base, quick, tilt, distance)
            errors, failures = _grid_errors(study, run, progress, done)
            done += study.trials
            for label, per in errors.items():
                name = f"{label} ({scenario})"
                fractions = _within(per)
                for panel in spec.panels:
                    key = f"{panel}_below_{GRID_THRESHOLDS[panel]:g}"
                    curves[panel].setdefault(name, []).append((distance, fractions[key]))
                rows[f"{name} zd={distance:g}"] = {"samples": int(per["position"].size),
                                                   "failures": failures[label], **fractions}
    return FigureData(spec, curves, rows)


def compute_figure(name: str, *, trials: int | None = None, seed: int = 0, jobs: int = 1,
                   quick: bool = False, progress: Callable[[int], None] | None = None,
                   scheduler: str | None = None) -> FigureData:
    """Compute one figure with the paper's settings; ``quick`` uses few draws and samples.

    Trials run on ``jobs`` local processes or on the Dask cluster at ``scheduler``; the result
    is the same either way for a given ``seed``.
    """
    run = Execution(jobs, scheduler)
    if name not in SPECS:
        raise ValueError(f"unknown figure {name!r}; choose from {', '.join(FIGURES)}")
    spec = SPECS[name]
    count = trials or (spec.quick_trials if quick else spec.default_trials)
    samples = 20 if quick else 100
    base_cal = CalibrationStudy(trials=count, seed=seed, exact_bounds=False, snr_db=45.0)
    base_pose = PoseStudy(trials=count, seed=seed, exact_bounds=False, samples=samples)
    if name == "fig5a":
        studies = {f"{snr:g}": replace(base_cal, snr_db=snr) for snr in range(25, 70, 5)}
        data = _calibration_figure(spec, studies, _snr_x, run, progress)
    elif name == "fig5b":
        studies = {f"{n * n}": replace(base_cal, leds_per_side=n, poses=3) for n in range(2, 10)}
        data = _calibration_figure(spec, studies, _key_x, run, progress)
    elif name == "fig5c":
        studies = {f"{nt}": replace(base_cal, poses=nt) for nt in range(2, 17, 2)}
        data = _calibration_figure(spec, studies, _key_x, run, progress)
    elif name == "fig5d":
        studies = {f"{np.radians(deg):.6f}": replace(base_cal, tilt_deg=float(deg))
                   for deg in range(0, 51, 5)}
        data = _calibration_figure(spec, studies, _key_x, run, progress)
    elif name == "fig7":
        studies = {f"{p:g}": replace(base_pose, power_w=p) for p in FIG7_POWERS_W}
        data = _pose_figure(spec, studies, FIG7_VARIANTS, _snr_x, run, progress)
    elif name == "fig8":
        variants = {k: FIG7_VARIANTS[k] for k in ("LSM", "LSM-weighted", "LSM-K")}
        studies = {f"{s:.4f}": replace(base_pose, power_sigma=float(s))
                   for s in np.linspace(0.0, 0.0667, 6)}
        data = _pose_figure(spec, studies, variants, _key_x, run, progress)
    elif name == "fig10":
        data = _fig10(spec, base_pose, quick, run, progress)
    elif name == "fig11":
        data = _fig11(spec, base_pose, quick, run, progress)
    else:
        variants = {k: FIG7_VARIANTS[k] for k in ("LSM", "LSM-weighted", "LSM-K", "BAS")}
        studies = {f"{SIGMA_UV_55DB * s:.4g}": replace(base_pose, calibration_sigma_scale=float(s))
                   for s in np.logspace(-1, 1, 5)}
        data = _pose_figure(spec, studies, variants, _key_x, run, progress)
    data.settings = {"trials": count, "seed": seed, "quick": quick,
                     "samples": samples if name in ("fig7", "fig8", "fig9") else None}
    if name in ("fig10", "fig11"):
        data.settings["grid_spacing_m"] = 0.5 if quick else 0.2
        data.settings["thresholds"] = GRID_THRESHOLDS
    return data


def figure_work(name: str, *, trials: int | None = None, quick: bool = False) -> int:
    """Draws a figure will run (the total of its progress callback)."""
    spec = SPECS[name]
    count = trials or (spec.quick_trials if quick else spec.default_trials)
    points = {"fig5a": 9, "fig5b": 8, "fig5c": 8, "fig5d": 11, "fig7": len(FIG7_POWERS_W),
              "fig8": 6, "fig9": 5, "fig10": len(GRID_TILTS_DEG),
              "fig11": len(GRID_TILTS_DEG) * len(GRID_DISTANCES_M)}[name]
    return points * count
