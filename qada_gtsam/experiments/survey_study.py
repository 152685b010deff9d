"""``qada montecarlo survey``: refining a surveyed LED map from simulated office logs (issue 17).

Per trial an office circle log at ``power_w`` (no ground truth used unless asked), a survey drawn
around the true map with ``map_std`` per axis and stated as each LED's ``position_std``, and:
the smoother's APE with the exact, the surveyed and the refined map; the refined LEDs' 3-D RMS
error (LEDs seen in at least :data:`~qada_gtsam.smoothing.map_survey.MIN_EPOCHS_SEEN` epochs)
against the survey's, and the ratio of their actual error to their reported std; each beside
the survey's Cramer-Rao bound at the truth (:func:`~qada_gtsam.bounds.survey_bound.survey_bound`:
the LEDs' 3-D RMS and the trajectory's position RMS).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from qada_gtsam.bounds.survey_bound import survey_bound
from qada_gtsam.epoch_table import EpochTable
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.imu.spec import load_imu
from qada_gtsam.pipelines.survey import survey_logs
from qada_gtsam.pipelines.track import track_log, track_log_inertial
from qada_gtsam.rss_log import log_epochs
from qada_gtsam.scenarios.ground_robot import GroundRobotPath
from qada_gtsam.simulated_logs import OFFICE_PATHS, office_circle_log
from qada_gtsam.smoothing.map_survey import MIN_EPOCHS_SEEN
from qada_gtsam.trajectory_metrics import umeyama_alignment

#: Std of the survey stated for an exact map (``map_std = 0``), m.
EXACT_MAP_STATED_STD = 0.005
#: The LEDs' prior std of the bound with the map known (the tracking's own), m.
KNOWN_MAP_STD = 1e-7


@dataclass(frozen=True)
class SurveyStudy:
    """Settings: ``trials`` seeds from ``seed``, logs of ``duration_s`` at ``power_w`` along
    ``path`` (:data:`~qada_gtsam.simulated_logs.OFFICE_PATHS`), survey errors of ``map_std``
    (m per axis; 0: the exact map, stated as 5 mm), ground truth as pose priors of
    ``ground_truth_std`` (m) when ``use_ground_truth``; with ``height_std`` (m, the ground
    robot's path) the level floor of ``--height`` in the survey and the tracking; with
    ``control_points`` that many LEDs the log sees (the farthest apart first) surveyed to
    ``control_std``
    (m per axis) and stated so; with ``imu`` (an IMU file) the logs carry its stream and the
    survey, the bound and the tracking use it (``qada survey --imu``, ``qada track --imu``)."""

    trials: int = 20
    seed: int = 0
    duration_s: float = 20.0
    power_w: float = 5.0
    map_std: float = 0.005
    use_ground_truth: bool = False
    ground_truth_std: float = 0.001
    path: str = "circle"
    height_std: float | None = None
    control_points: int = 0
    control_std: float = 0.001
    imu: str | None = None

    def __post_init__(self) -> None:
        if self.trials < 1 or not self.duration_s > 0 or not self.power_w > 0:
            raise ValueError("need trials >= 1, duration_s > 0 and power_w > 0")
        if self.map_std < 0 or not self.ground_truth_std > 0:
            raise ValueError("map_std must be >= 0 m and ground_truth_std > 0 m")
        if self.path not in OFFICE_PATHS:
            raise ValueError(f"path must be one of {', '.join(OFFICE_PATHS)}, got {self.path!r}")
        if self.height_std is not None and (self.path != "ground-robot"
                                            or not self.height_std > 0):
            raise ValueError("height_std (> 0 m) is the ground robot's level floor: give it "
                             "with path ground-robot")
        if self.control_points < 0 or not self.control_std > 0:
            raise ValueError("control_points must be >= 0 and control_std > 0 m")
        if self.imu is not None and self.use_ground_truth:
            raise ValueError("the inertial survey takes no ground truth")

    def level_floor(self) -> LevelFloor | None:
        """The prior of ``qada survey --height`` at the ground robot's height, if any."""
        if self.height_std is None:
            return None
        return LevelFloor(GroundRobotPath().height_m, self.height_std)


def _similarity_part(errors: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """The part of LED errors (M, 3) that an infinitesimal similarity of the map (translation,
    rotation, scale about the centroid of ``positions``) explains: what bearings cannot see."""
    centred = positions - positions.mean(axis=0)
    modes = [np.tile(np.eye(3)[axis], (len(positions), 1)) for axis in range(3)]
    modes += [np.cross(np.eye(3)[axis], centred) for axis in range(3)]
    modes.append(centred)
    basis = np.stack([mode.reshape(-1) for mode in modes], axis=1)
    coefficients, *_ = np.linalg.lstsq(basis, errors.reshape(-1), rcond=None)
    return (basis @ coefficients).reshape(-1, 3)


def position_ape(poses, truth, stamps_ns, align: bool = False) -> float:
    """Position APE (m); ``align``: after the rigid alignment of evo's ``--align``."""
    index = np.searchsorted(truth.stamps_ns, stamps_ns)
    positions = np.array([np.asarray(pose.translation()) for pose in poses])
    target = truth.world_t_rx[index]
    if align:
        rotation, translation = umeyama_alignment(positions, target)
        positions = positions @ rotation.T + translation
    return float(np.sqrt(np.mean(np.sum((positions - target) ** 2, axis=1))))


def control_point_rows(positions: np.ndarray, count: int,
                       candidates: np.ndarray | None = None) -> np.ndarray:
    """``count`` map rows spread over the map, among ``candidates`` (rows; default all): the
    two farthest apart, then each farthest from those chosen."""
    rows = np.arange(len(positions)) if candidates is None else np.asarray(candidates)
    if count <= 0 or rows.size == 0:
        return np.zeros(0, dtype=np.int64)
    distances = np.linalg.norm(positions[rows][:, None] - positions[rows][None], axis=-1)
    first, second = np.unravel_index(int(np.argmax(distances)), distances.shape)
    chosen = [int(first), int(second)][:count]
    while len(chosen) < min(count, rows.size):
        chosen.append(int(np.argmax(distances[chosen].min(axis=0))))
    return rows[chosen].astype(np.int64)


def seen_rows(epochs, led_map, min_epochs: int = MIN_EPOCHS_SEEN) -> np.ndarray:
    """The map rows that ``epochs`` (as the importer built them) use in at least ``min_epochs``
    epochs: those a survey refines."""
    ids = (epochs.column("led_ids") if isinstance(epochs, EpochTable)
           else np.concatenate([epoch.led_ids for epoch in epochs if len(epoch)]))
    counts = np.bincount(led_map.indices_of(ids), minlength=len(led_map))
    return np.flatnonzero(counts >= min_epochs)


def epoch_biases(simulated_imu, stamps_ns: np.ndarray) -> np.ndarray:
    """The simulated IMU's biases at each epoch (nearest sample), (K, 6) in the inertial
    smoother's order (accelerometer, then gyroscope)."""
    stamps = simulated_imu.track.stamps_ns
    nearest = np.clip(np.searchsorted(stamps, stamps_ns), 0, stamps.size - 1)
    biases = simulated_imu.biases[nearest]
    return np.concatenate([biases[:, 3:], biases[:, :3]], axis=1)


def survey_trial(study: SurveyStudy, trial: int) -> dict:
    """One trial's numbers (module docstring), lengths in m."""
    rng = np.random.default_rng([study.seed, trial])
    spec = load_imu(study.imu) if study.imu is not None else None
    simulated = office_circle_log(rng, power_w=study.power_w, duration_s=study.duration_s,
                                  path=study.path, imu=spec)
    true_map = simulated.led_map
    stated = study.map_std if study.map_std > 0 else EXACT_MAP_STATED_STD
    std = np.full(len(true_map), study.map_std)
    stated_std = np.full(len(true_map), stated)
    # control points among the LEDs the log sees (a point the log does not see holds nothing)
    control = control_point_rows(true_map.positions, study.control_points,
                                 seen_rows(log_epochs(simulated.log, true_map,
                                                      simulated.receiver).epochs, true_map))
    std[control] = stated_std[control] = study.control_std
    offsets = (np.random.default_rng([study.seed, trial, 1]).normal(0.0, 1.0,
                                                                    true_map.positions.shape)
               * std[:, None])
    surveyed = true_map.with_positions(true_map.positions + offsets,
                                       stated_std[:, None, None] ** 2 * np.eye(3))
    truth = simulated.log.ground_truth
    floor = study.level_floor()
    data = log_epochs(simulated.log, surveyed, simulated.receiver)
    start = time.perf_counter()
    result = survey_logs([data], simulated.receiver, surveyed,
                         ground_truths=[truth] if study.use_ground_truth else None,
                         ground_truth_std=study.ground_truth_std, level_floor=floor,
                         imu=None if spec is None else (simulated.log.imu, spec))
    survey_s = time.perf_counter() - start
    apes, flagged = {}, {}
    for name, led_map in (("exact", true_map), ("surveyed", surveyed),
                          ("refined", result.led_map)):
        epochs = log_epochs(simulated.log, led_map, simulated.receiver)
        if name == "exact":  # the bound at the truth: the true map, its stated priors
            bound, known = (survey_bound(
                epochs.epochs, epochs.stamps_ns, simulated.receiver,
                true_map.with_positions(true_map.positions, covariances),
                truth.world_R_rx, truth.world_t_rx,
                ground_truth=(truth.world_t_rx, study.ground_truth_std)
                if study.use_ground_truth else None, level_floor=floor,
                exact_map=covariances is surveyed.position_covariances,
                imu=None if spec is None
                else (simulated.log.imu, spec, epoch_biases(simulated.imu, epochs.stamps_ns)))
                for covariances in (surveyed.position_covariances,  # and with the map known
                                    np.tile(KNOWN_MAP_STD**2 * np.eye(3), (len(true_map), 1, 1))))
        tracked = (track_log(epochs, simulated.receiver, mode="smooth", level_floor=floor)
                   if spec is None else
                   track_log_inertial(epochs, simulated.log.imu, simulated.receiver, spec,
                                      level_floor=floor))
        if name == "surveyed":
            smooth_s = tracked.seconds
        apes[name] = position_ape(tracked.poses, truth, epochs.stamps_ns)
        apes[name + "_aligned"] = position_ape(tracked.poses, truth, epochs.stamps_ns, align=True)
        flagged[f"fit_flagged_{name}"] = bool(tracked.fit.flagged)
    refined = np.array([led.refined for led in result.leds])
    before = surveyed.positions[refined] - true_map.positions[refined]
    after = result.led_map.positions[refined] - true_map.positions[refined]
    reported = np.sqrt(np.trace(result.led_map.position_covariances[refined], axis1=1, axis2=2))
    gauge_part = _similarity_part(after, true_map.positions[refined])
    return {**{f"ape_{name}": value for name, value in apes.items()},
            "led_rms_before": float(np.sqrt(np.mean(np.sum(before**2, axis=1)))),
            "led_rms_after": float(np.sqrt(np.mean(np.sum(after**2, axis=1)))),
            "led_rms_reported": float(np.sqrt(np.mean(reported**2))),
            "led_rms_after_similarity": float(np.sqrt(np.mean(np.sum(gauge_part**2, axis=1)))),
            "led_rms_bound": bound.led_rms_over([led.led_id for led in result.leds
                                                 if led.refined]),
            "position_rms_bound": bound.position_rms_m,
            "position_rms_bound_known_map": known.position_rms_m,
            "led_rms_bound_exact_map": bound.led_rms_over(
                [led.led_id for led in result.leds if led.refined], exact_map=True),
            "position_rms_bound_exact_map": bound.position_rms_exact_map_m,
            "weak_directions": len(bound.weak_directions),
            "refined_leds": int(refined.sum()), "survey_s": survey_s, "smooth_s": smooth_s,
            "gauge_held_by_priors": sum(mode.held_by_priors for mode in result.gauge), **flagged}


def run_survey_study(study: SurveyStudy,
                     progress: Callable[[int], None] | None = None) -> dict:
    """Every trial and the summary over them: RMS over the trials of each length, the ratios the
    issue asks for (refined / survey LED error; refined / exact-map APE; actual / reported LED
    error), and in how many trials the fit test flagged the smoother with each map."""
    trials = []
    for trial in range(study.trials):
        trials.append(survey_trial(study, trial))
        if progress is not None:
            progress(trial + 1)

    def rms(key: str) -> float:
        return float(np.sqrt(np.mean([t[key] ** 2 for t in trials])))

    summary = {key: rms(key) for key in ("ape_exact", "ape_surveyed", "ape_refined",
                                         "ape_exact_aligned", "ape_surveyed_aligned",
                                         "ape_refined_aligned", "led_rms_before",
                                         "led_rms_after", "led_rms_reported",
                                         "led_rms_after_similarity", "led_rms_bound",
                                         "position_rms_bound", "position_rms_bound_known_map")}
    # each error beside its Cramer-Rao bound at the truth (issue 28)
    summary["led_error_over_bound"] = summary["led_rms_after"] / summary["led_rms_bound"]
    summary["ape_refined_over_bound"] = summary["ape_refined"] / summary["position_rms_bound"]
    # what refining the map costs (or gains) the trajectory, measured and as the bound predicts
    summary["ape_change"] = summary["ape_refined"] - summary["ape_exact"]
    summary["ape_change_bound"] = (summary["position_rms_bound"]
                                   - summary["position_rms_bound_known_map"])
    # an exact map stated at the survey's std: the bound's data part of the posterior (the
    # priors centred on the truth), for the LEDs and through them for the trajectory
    for key in ("led_rms_bound_exact_map", "position_rms_bound_exact_map"):
        summary[key] = rms(key)
    summary["ape_change_bound_exact_map"] = (summary["position_rms_bound_exact_map"]
                                             - summary["position_rms_bound_known_map"])
    # the same in mean squares: the excess variance refining adds, measured and bound
    summary["ape_excess_variance"] = summary["ape_refined"] ** 2 - summary["ape_exact"] ** 2
    summary["ape_excess_variance_bound_exact_map"] = (
        summary["position_rms_bound_exact_map"] ** 2
        - summary["position_rms_bound_known_map"] ** 2)
    summary["led_error_ratio"] = summary["led_rms_after"] / max(summary["led_rms_before"], 1e-300)
    summary["ape_ratio_to_exact"] = summary["ape_refined"] / summary["ape_exact"]
    summary["ape_ratio_surveyed_to_exact"] = summary["ape_surveyed"] / summary["ape_exact"]
    summary["aligned_ape_ratio_to_exact"] = (summary["ape_refined_aligned"]
                                             / summary["ape_exact_aligned"])
    for name in ("exact", "surveyed", "refined"):
        summary[f"fit_flagged_{name}"] = int(sum(t[f"fit_flagged_{name}"] for t in trials))
    summary["similarity_share"] = summary["led_rms_after_similarity"] / summary["led_rms_after"]
    summary["actual_over_reported"] = summary["led_rms_after"] / summary["led_rms_reported"]
    summary["survey_over_smooth_time"] = (float(np.median([t["survey_s"] for t in trials]))
                                          / float(np.median([t["smooth_s"] for t in trials])))
    return {"settings": asdict(study), "summary": summary, "trials": trials}
