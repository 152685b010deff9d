"""``qada montecarlo survey --scenario hall``: surveying the synthetic hall's map from several
ground-robot logs (issue 28), beside the survey's Cramer-Rao bound.

Per trial ``logs`` logs of the hall (:mod:`~qada_gtsam.scenarios.hall`: 200 LEDs over
40 m x 20 m at 4 m, a robot at 0.30 m along its aisles; each log's noise from its own stream and
the trial's seed), a survey drawn around the true map with ``map_std`` per axis and stated so,
and: the survey of all the logs together (:func:`~qada_gtsam.pipelines.survey.survey_logs`, or
with ``jobs`` on a Dask ``LocalCluster`` of that many workers, each log a part:
:mod:`~qada_gtsam.smoothing.distributed_survey`); the refined LEDs' 3-D RMS error against the
survey's and against the bound of the joint problem at the truth (every log's trajectory and the
map, :func:`~qada_gtsam.bounds.survey_bound.survey_bound` with the logs joined as the survey
joins them); and the smoother's APE over the logs with the exact and the refined map against
the bound's position RMS.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from qada_gtsam.bounds.survey_bound import survey_bound
from qada_gtsam.epoch_table import concatenated
from qada_gtsam.experiments.survey_study import position_ape
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.pipelines.survey import joined_stamps, survey_logs
from qada_gtsam.pipelines.track import track_log
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.scenarios.hall import hall_led_map
from qada_gtsam.simulated_logs import HallLogSource, hall_log


@dataclass(frozen=True)
class HallStudy:
    """Settings: ``trials`` seeds from ``seed``; per trial ``logs`` hall logs of ``duration_s``
    at ``power_w`` (each log ``i`` of ``logs`` its lap, :func:`~qada_gtsam.scenarios.hall.
    hall_lap`); survey errors of ``map_std`` (m per axis); with ``height_std`` (m) the level
    floor of ``--height`` at the robot's 0.30 m in the survey and the tracking; ``jobs`` > 0
    surveys on a ``LocalCluster`` of that many worker processes (0: in this process)."""

    trials: int = 10
    seed: int = 0
    logs: int = 4
    duration_s: float = 20.0
    power_w: float = 5.0
    map_std: float = 0.01
    height_std: float | None = None
    jobs: int = 0

    def __post_init__(self) -> None:
        if self.trials < 1 or self.logs < 1 or not self.duration_s > 0 or not self.power_w > 0:
            raise ValueError("need trials >= 1, logs >= 1, duration_s > 0 and power_w > 0")
        if not self.map_std > 0:
            raise ValueError("map_std must be > 0 m (the hall's survey error per axis)")
        if self.height_std is not None and not self.height_std > 0:
            raise ValueError("height_std must be > 0 m")
        if self.jobs < 0:
            raise ValueError("jobs must be >= 0 (0: in this process)")

    def level_floor(self) -> LevelFloor | None:
        """The prior of ``qada survey --height`` at the robot's height, if any."""
        if self.height_std is None:
            return None
        from qada_gtsam.scenarios.hall import AisleLap

        return LevelFloor(AisleLap.height_m, self.height_std)


def _survey(study: HallStudy, sources, data, receiver, surveyed, floor):
    """The survey of the trial's logs: in this process, or on a local Dask cluster."""
    if not study.jobs:
        return survey_logs(data, receiver, surveyed, level_floor=floor)
    from dask.distributed import Client, LocalCluster

    from qada_gtsam.smoothing.distributed_survey import dask_parts, survey_distributed

    with (LocalCluster(n_workers=study.jobs, threads_per_worker=1, processes=True,
                       dashboard_address=None) as cluster, Client(cluster) as client):
        parts = dask_parts(client, sources, receiver, surveyed, level_floor=floor)
        return survey_distributed(parts, surveyed)


def hall_trial(study: HallStudy, trial: int) -> dict:
    """One trial's numbers (module docstring), lengths in m."""
    true_map = hall_led_map(study.power_w)
    noise_seed = (study.seed, trial)
    sources = [HallLogSource(log, study.logs, study.duration_s, study.power_w, noise_seed)
               for log in range(study.logs)]
    simulated = [hall_log(log, logs=study.logs, duration_s=study.duration_s,
                          power_w=study.power_w, noise_seed=noise_seed)
                 for log in range(study.logs)]
    receiver = simulated[0].receiver
    offsets = np.random.default_rng([study.seed, trial, 1]).normal(
        0.0, study.map_std, true_map.positions.shape)
    surveyed = true_map.with_positions(true_map.positions + offsets,
                                       np.tile(study.map_std**2 * np.eye(3),
                                               (len(true_map), 1, 1)))
    floor = study.level_floor()
    data = [log_epochs(s.log, surveyed, receiver) for s in simulated]
    start = time.perf_counter()
    result = _survey(study, sources, data, receiver, surveyed, floor)
    survey_s = time.perf_counter() - start
    # the bound at the truth, the logs joined as the survey joins them
    exact = [log_epochs(s.log, true_map, receiver) for s in simulated]
    truths = [s.log.ground_truth for s in simulated]
    stamps, log_starts = joined_stamps([log.stamps_ns for log in exact])
    bound = survey_bound(concatenated([log.epochs for log in exact]), stamps,
                         receiver, true_map.with_positions(true_map.positions,
                                                           surveyed.position_covariances),
                         np.concatenate([truth.world_R_rx for truth in truths]),
                         np.concatenate([truth.world_t_rx for truth in truths]),
                         level_floor=floor, log_starts=log_starts)
    squared = {}
    for name, led_map in (("exact", true_map), ("refined", result.led_map)):
        errors = []
        for simulated_log, truth in zip(simulated, truths, strict=True):
            epochs = log_epochs(simulated_log.log, led_map, receiver)
            tracked = track_log(epochs, receiver, mode="smooth", level_floor=floor)
            errors.append(position_ape(tracked.poses, truth, epochs.stamps_ns) ** 2
                          * len(epochs.stamps_ns))
        squared[name] = float(np.sqrt(np.sum(errors) / len(stamps)))
    refined = np.array([led.refined for led in result.leds])
    before = surveyed.positions[refined] - true_map.positions[refined]
    after = result.led_map.positions[refined] - true_map.positions[refined]
    return {"ape_exact": squared["exact"], "ape_refined": squared["refined"],
            "led_rms_before": float(np.sqrt(np.mean(np.sum(before**2, axis=1)))),
            "led_rms_after": float(np.sqrt(np.mean(np.sum(after**2, axis=1)))),
            "led_rms_bound": bound.led_rms_over([led.led_id for led in result.leds
                                                 if led.refined]),
            "position_rms_bound": bound.position_rms_m,
            "refined_leds": int(refined.sum()), "iterations": result.iterations,
            "dark_rule_dropped": result.dark_rule_dropped, "survey_s": survey_s,
            "epochs": len(stamps)}


def run_hall_study(study: HallStudy, progress: Callable[[int], None] | None = None) -> dict:
    """Every trial and the summary over them: RMS over the trials of each length and the ratios
    to the bound (module docstring)."""
    trials = []
    for trial in range(study.trials):
        trials.append(hall_trial(study, trial))
        if progress is not None:
            progress(trial + 1)
    summary = {key: float(np.sqrt(np.mean([t[key] ** 2 for t in trials])))
               for key in ("ape_exact", "ape_refined", "led_rms_before", "led_rms_after",
                           "led_rms_bound", "position_rms_bound")}
    summary["led_error_over_bound"] = summary["led_rms_after"] / summary["led_rms_bound"]
    summary["ape_refined_over_bound"] = summary["ape_refined"] / summary["position_rms_bound"]
    summary["led_error_ratio"] = summary["led_rms_after"] / summary["led_rms_before"]
    summary["ape_ratio_to_exact"] = summary["ape_refined"] / summary["ape_exact"]
    summary["refined_leds"] = float(np.mean([t["refined_leds"] for t in trials]))
    summary["survey_s"] = float(np.median([t["survey_s"] for t in trials]))
    return {"study": asdict(study), "summary": summary, "trials": trials}
