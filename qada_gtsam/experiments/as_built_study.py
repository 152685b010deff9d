"""``qada montecarlo as-built``: calibrating a receiver as built, and what the fit test sees.

Per seed a receiver with random quadrant gains (each within ``+-gain_spread``) and a dead cross of
``quadrant_gap`` records a bench log (``bench_poses`` poses at ``snr_db``) and a 20 s office circle
under luminaires of ``led_radius``; its twin, the ideal receiver with the same km and h under point
sources, records the same poses with the same noise draws. Both are read as logs (the importer's
rules apply) and calibrated on the bench with ``qada calibrate``'s library call, with the paper's
model and the as-built one; the office log is then smoothed with each calibration.

It reports, per estimated parameter, the RMSE against the mean reported std and the share of seeds
within 3 sigma; the office APE of each calibration beside the twin's; how often the fit test flags
each model; and, on ``ideal_logs`` logs of the ideal receiver, the fit test's false alarms and the
price of the as-built model (km and h RMSE, office APE) on the same draws.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import numpy as np

from qada_gtsam.assessment.fit_test import FIT_ALPHA
from qada_gtsam.experiments.parallel import run_chunks, trial_chunks
from qada_gtsam.intrinsics import PARAMETER_NAMES, full_covariance
from qada_gtsam.pipelines.calibrate import calibrate_log
from qada_gtsam.pipelines.track import track_log
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.scenarios import load_scenario
from qada_gtsam.simulated_logs import bench_log, office_circle_log
from qada_gtsam.simulation import AsBuiltTruth
from qada_gtsam.trajectory_metrics import evaluate_trajectory

MODELS = ("paper", "as-built")


@dataclass(frozen=True)
class AsBuiltStudy:
    """Settings of :func:`run_as_built_study` (module docstring); lengths in m.
    ``ideal_office_logs`` defaults to ``min(20, ideal_logs)``."""

    seeds: int = 20
    office_seeds: int | None = None
    ideal_logs: int = 200
    ideal_office_logs: int | None = None
    seed: int = 0
    bench_poses: int = 200
    snr_db: float = 55.0
    gain_spread: float = 0.015
    quadrant_gap: float = 40e-6
    led_radius: float = 0.03
    office_power_w: float = 5.0
    office_duration_s: float = 20.0

    def __post_init__(self) -> None:
        if self.ideal_office_logs is None:
            object.__setattr__(self, "ideal_office_logs", min(20, self.ideal_logs))
        if self.seeds < 0 or self.ideal_logs < 0 or self.ideal_office_logs < 0:
            raise ValueError("the numbers of logs must be >= 0")
        if self.office_seeds is not None and not 0 <= self.office_seeds <= self.seeds:
            raise ValueError("--office-seeds must lie in [0, --seeds]")
        if self.ideal_office_logs > self.ideal_logs:
            raise ValueError("--ideal-office-logs cannot exceed --ideal-logs")
        if self.bench_poses < 2:
            raise ValueError("the bench needs at least 2 poses")
        AsBuiltTruth((1.0 + self.gain_spread,) * 4, self.quadrant_gap, self.led_radius)


def _truth(study: AsBuiltStudy, seed: int) -> AsBuiltTruth:
    rng = np.random.default_rng([study.seed, seed, 2])
    gains = 1.0 + rng.uniform(-study.gain_spread, study.gain_spread, size=4)
    return AsBuiltTruth(tuple(gains), study.quadrant_gap, study.led_radius)


def _bench(study: AsBuiltStudy, stream: list[int], truth: AsBuiltTruth, models: tuple[str, ...],
           noise_known: bool = True) -> tuple[dict, dict]:
    """Calibrate one bench log with each model; returns the per-model summaries and results."""
    simulated = bench_log(np.random.default_rng(stream), poses=study.bench_poses,
                          epochs_per_pose=1, snr_db=study.snr_db, as_built=truth)
    receiver = simulated.receiver if noise_known else replace(simulated.receiver, noise_std=None)
    data = log_epochs(simulated.log, simulated.led_map, receiver)
    true_vector = simulated.true_intrinsics.parameter_vector()
    summaries, results = {}, {}
    for model in models:
        start = time.perf_counter()
        result = calibrate_log(data, receiver, kind="bench", model=model)
        seconds = time.perf_counter() - start
        names = result.observability.names
        rows = [PARAMETER_NAMES.index(name) for name in names]
        error = result.intrinsics.parameter_vector()[rows] - true_vector[rows]
        summaries[model] = {"names": names, "error": error.tolist(),
                            "std": result.observability.std.tolist(),
                            "converged": result.converged, "fit": result.fit.to_dict(),
                            "seconds": seconds}
        results[model] = result
    return summaries, results


def _office_ape(study: AsBuiltStudy, stream: list[int], truth: AsBuiltTruth,
                calibrations: dict, *, map_states_radius: bool = True,
                noise_known: bool = True) -> dict:
    """Office smooth APE (m) and fit test with each calibrated receiver (as the calibrated
    receiver file holds it: the as-built one with its parameter covariance). Without
    ``noise_known`` the receiver states no noise level: the fit takes the dark quadrants'."""
    office = load_scenario("paper_office")
    bench = load_scenario("paper_bench")
    simulated = office_circle_log(np.random.default_rng(stream), power_w=study.office_power_w,
                                  duration_s=study.office_duration_s, receiver=office.receiver,
                                  true_intrinsics=bench.receiver.intrinsics, as_built=truth)
    led_map = simulated.led_map if map_states_radius else simulated.led_map.with_radii(0.0)
    out = {}
    for name, calibration in calibrations.items():
        receiver = (office.receiver.with_intrinsics(calibration.intrinsics) if name == "paper"
                    else office.receiver.with_intrinsics(
                        calibration.intrinsics, parameter_covariance=full_covariance(
                            calibration.observability.names, calibration.covariance)))
        if not noise_known:
            receiver = replace(receiver, noise_std=None)
        data = log_epochs(simulated.log, led_map, receiver)
        track = track_log(data, receiver, mode="smooth")
        evaluation = evaluate_trajectory(track.track(), simulated.log.ground_truth)
        out[name] = {"ape_m": evaluation.ape_position.rmse, "fit": track.fit.to_dict()}
    return out


def as_built_trials(study: AsBuiltStudy, seeds: range) -> list[dict]:
    """The as-built seeds (module docstring)."""
    out = []
    for seed in seeds:
        truth = _truth(study, seed)
        bench_truth = replace(truth, led_radius=0.0)  # the luminaires are the office's
        bench, results = _bench(study, [study.seed, seed, 0], bench_truth, MODELS)
        twin, twin_results = _bench(study, [study.seed, seed, 0], AsBuiltTruth(), ("paper",))
        entry = {"seed": seed, "truth": truth.to_dict(), "bench": bench,
                 "twin_bench": twin["paper"]}
        if study.office_seeds is not None and seed >= study.office_seeds:
            out.append(entry)
            continue
        office = _office_ape(study, [study.seed, seed, 1], truth, results)
        office_point_map = _office_ape(study, [study.seed, seed, 1], truth,
                                       {"as-built": results["as-built"]}, map_states_radius=False)
        office_twin = _office_ape(study, [study.seed, seed, 1], AsBuiltTruth(), twin_results)
        out.append({**entry, "office": office, "office_map_without_radius": office_point_map,
                    "office_twin": office_twin["paper"]})
    return out


def ideal_trials(study: AsBuiltStudy, logs: range) -> list[dict]:
    """Logs of the ideal receiver: the fit test's false alarms (noise level from the receiver
    file and from the dark quadrants) and, on the first ``ideal_office_logs``, the price of the
    as-built model."""
    out = []
    for log in logs:
        stream = [study.seed + 1_000_003, log, 0]
        priced = log < study.ideal_office_logs
        bench, results = _bench(study, stream, AsBuiltTruth(), MODELS if priced else ("paper",))
        dark, _ = _bench(study, stream, AsBuiltTruth(), ("paper",), noise_known=False)
        entry = {"log": log, "bench": bench, "fit_dark_quadrants": dark["paper"]["fit"]}
        if priced:
            office_stream = [study.seed + 1_000_003, log, 1]
            entry["office"] = _office_ape(study, office_stream, AsBuiltTruth(), results)
            entry["office_dark_quadrants"] = _office_ape(
                study, office_stream, AsBuiltTruth(), {"paper": results["paper"]},
                noise_known=False)["paper"]
        out.append(entry)
    return out


def _rmse(values: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values else float("nan")


def _parameter_table(rows: list[dict], model: str) -> dict:
    """Per parameter: RMSE, RMS of the reported std, their ratio, share within 3 sigma."""
    converged = [row["bench"][model] for row in rows if row["bench"][model]["converged"]]
    if not converged:
        return {}
    names = converged[0]["names"]
    errors = np.array([entry["error"] for entry in converged])
    stds = np.array([entry["std"] for entry in converged])
    table = {}
    for column, name in enumerate(names):
        rmse = _rmse(errors[:, column].tolist())
        reported = float(np.sqrt(np.mean(stds[:, column] ** 2)))
        table[name] = {"rmse": rmse, "reported_std": reported, "std_over_rmse": reported / rmse,
                       "within_3_sigma": float(np.mean(np.abs(errors[:, column])
                                                       <= 3 * stds[:, column]))}
    return table


def _flag_rate(fits: list[dict]) -> dict:
    """How many fits were flagged, of how many logs, and how many could be tested at all."""
    tested = [fit for fit in fits if fit["noise_source"] != "unknown"]
    return {"flagged": sum(bool(fit["flagged"]) for fit in tested), "logs": len(fits),
            "tested": len(tested),
            "median_chi2_per_dof": float(np.median([fit["chi2_per_dof"] for fit in tested]))
            if tested else None,
            "model_test_flagged": sum(fit["model_test"] is not None
                                      and fit["model_test"]["p_value"] < FIT_ALPHA
                                      for fit in tested)}


def _office_summary(offices: list[dict]) -> dict:
    """The office APE of each calibration against the twin's, and the tracks' fit tests."""
    ape = {name: [row["office"][name]["ape_m"] for row in offices] for name in MODELS}
    twin = [row["office_twin"]["ape_m"] for row in offices]
    point_map = [row["office_map_without_radius"]["as-built"]["ape_m"] for row in offices]
    return {
        "fit_office": {model: _flag_rate([row["office"][model]["fit"] for row in offices])
                       for model in MODELS},
        "office_ape_rmse_m": {"paper": _rmse(ape["paper"]), "as-built": _rmse(ape["as-built"]),
                              "as-built, map without luminaire radius": _rmse(point_map),
                              "ideal twin": _rmse(twin)},
        "office_ape_ratio_to_twin": {
            "paper": _rmse(ape["paper"]) / _rmse(twin),
            "as-built": _rmse(ape["as-built"]) / _rmse(twin),
            "as-built, map without luminaire radius": _rmse(point_map) / _rmse(twin),
            "worst seed, as-built": float(np.max(np.array(ape["as-built"]) / np.array(twin)))},
    }


def summarize(study: AsBuiltStudy, seeds: list[dict], ideal: list[dict]) -> dict:
    """The study's JSON (module docstring)."""
    out: dict = {"settings": asdict(study)}
    if seeds:
        offices = [row for row in seeds if "office" in row]
        out["as_built"] = {
            "seeds": len(seeds), "office_seeds": len(offices),
            "failures": {model: sum(not row["bench"][model]["converged"] for row in seeds)
                         for model in MODELS},
            "parameters": {model: _parameter_table(seeds, model) for model in MODELS},
            "fit_bench": {model: _flag_rate([row["bench"][model]["fit"] for row in seeds])
                          for model in MODELS},
            "bench_seconds": {model: float(np.median([row["bench"][model]["seconds"]
                                                      for row in seeds])) for model in MODELS},
        }
        if offices:
            out["as_built"].update(_office_summary(offices))
    if ideal:
        priced = [row for row in ideal if "office" in row]
        out["ideal"] = {
            "logs": len(ideal),
            "false_alarms_receiver_file": _flag_rate([row["bench"]["paper"]["fit"]
                                                      for row in ideal]),
            "false_alarms_dark_quadrants": _flag_rate([row["fit_dark_quadrants"] for row in ideal]),
        }
        if priced:
            out["ideal"]["price"] = {
                "logs": len(priced),
                "km_rmse_m": {model: _rmse([float(np.hypot(*row["bench"][model]["error"][:2]))
                                            for row in priced]) for model in MODELS},
                "h_rmse_m": {model: _rmse([row["bench"][model]["error"][2] for row in priced])
                             for model in MODELS},
                "office_ape_rmse_m": {model: _rmse([row["office"][model]["ape_m"]
                                                    for row in priced]) for model in MODELS},
                "as_built_false_alarms": _flag_rate([row["bench"]["as-built"]["fit"]
                                                     for row in priced]),
                "office_false_alarms": {model: _flag_rate([row["office"][model]["fit"]
                                                           for row in priced])
                                        for model in MODELS},
                "office_false_alarms_dark_quadrants": _flag_rate(
                    [row["office_dark_quadrants"]["fit"] for row in priced]),
            }
    return out


def run_as_built_study(study: AsBuiltStudy, *, jobs: int = 1,
                       progress: Callable[[int], None] | None = None) -> dict:
    """Run the seeds and the ideal logs (``jobs`` processes; same results for any ``jobs``)."""
    seed_chunks = trial_chunks(study.seeds, 2)
    ideal_chunks = trial_chunks(study.ideal_logs, 10)
    tasks = ([(as_built_trials, study, chunk) for chunk in seed_chunks]
             + [(ideal_trials, study, chunk) for chunk in ideal_chunks])
    weights = [len(chunk) for chunk in seed_chunks] + [len(chunk) for chunk in ideal_chunks]
    results = run_chunks(_run_task, tasks, jobs=jobs, weights=weights, progress=progress)
    seeds = [row for chunk in results[:len(seed_chunks)] for row in chunk]
    ideal = [row for chunk in results[len(seed_chunks):] for row in chunk]
    return summarize(study, seeds, ideal)


def _run_task(function, study: AsBuiltStudy, chunk: range) -> list[dict]:
    return function(study, chunk)
