"""Surveying an LED map from logs (the library behind ``qada survey`` and ``--refine-map``)."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.fit_test import FitTest, residual_fit
from qada_gtsam.bounds.survey_bound import SurveyBound, survey_bound
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch_table import concatenated
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.pipelines.common import with_log_noise_level
from qada_gtsam.pipelines.track import LogTrack
from qada_gtsam.rss_log import ImuTrack, LogEpochs, RssLog, log_epochs
from qada_gtsam.smoothing.batch_smoother import batch_start
from qada_gtsam.smoothing.map_survey import (
    MIN_EPOCHS_SEEN,
    START_TOLERANCE,
    SURVEY_REFERENCE_SOLVES,
    SurveyResult,
    survey_map,
)
from qada_gtsam.trajectory_metrics import PoseTrack

#: Gap inserted between the logs of one survey, s: the constant-velocity prior's information
#: across it (``~ 1 / (q dt^3)``) is negligible, so the logs share only the LEDs.
LOG_GAP_S = 1.0e6
#: Largest stamp difference for a ground-truth pose to serve an epoch, s.
GROUND_TRUTH_TOLERANCE_S = 0.01


def _truth_positions(stamps_ns: NDArray[np.int64], truth: PoseTrack) -> NDArray[np.float64]:
    """The ground-truth position at each stamp (nearest within the tolerance; NaN else)."""
    nearest = np.clip(np.searchsorted(truth.stamps_ns, stamps_ns), 1, len(truth.stamps_ns) - 1)
    before = nearest - 1
    closer = np.where(np.abs(truth.stamps_ns[before] - stamps_ns)
                      <= np.abs(truth.stamps_ns[nearest] - stamps_ns), before, nearest)
    positions = truth.world_t_rx[closer].astype(float)
    far = np.abs(truth.stamps_ns[closer] - stamps_ns) > GROUND_TRUTH_TOLERANCE_S * 1e9
    positions[far] = np.nan
    return positions


def joined_stamps(stamps_ns: Sequence[NDArray[np.int64]]
                  ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The stamps (ns) of logs joined in one survey: each log's own, shifted to follow the one
    before by :data:`LOG_GAP_S` (K,), and the first epoch of each log (L,)."""
    shifted, offset = [], 0
    for stamps in stamps_ns:
        shifted.append(np.asarray(stamps, dtype=np.int64) - stamps[0] + offset)
        offset = int(shifted[-1][-1] + LOG_GAP_S * 1e9)
    return np.concatenate(shifted), np.cumsum([0] + [len(s) for s in stamps_ns[:-1]])


def survey_logs(logs: Sequence[LogEpochs], receiver: ReceiverSpec, led_map: LedMap, *,
                position_std: float | None = None,
                ground_truths: Sequence[PoseTrack | None] | None = None,
                ground_truth_std: float = 0.001, calibrate: bool = False,
                min_epochs_seen: int = MIN_EPOCHS_SEEN,
                level_floor: LevelFloor | None = None,
                imu: tuple[ImuTrack, ImuSpec] | None = None,
                reference_solves: int = SURVEY_REFERENCE_SOLVES) -> SurveyResult:
    """Refine ``led_map`` from one or more logs of one installation (their epochs built with it).

    The logs are smoothed jointly, one trajectory each, sharing the LED positions
    (:data:`LOG_GAP_S` apart; each log's first velocity with the motion prior's weak prior).
    ``ground_truths`` (one per log, ``None`` for none) add position priors of
    ``ground_truth_std`` (m) on the epochs they cover; a log without ground truth in a survey
    with it raises. ``calibrate`` also estimates the receiver's ``[um, vm, h]``;
    ``level_floor`` puts a prior on every pose's height and tilt (``--height``: the receiver of
    every log on a ground robot); ``imu`` (the log's IMU samples and the IMU file) surveys with
    the inertial smoother (:func:`~qada_gtsam.inertial.survey.survey_map_inertial`; one log,
    no ground truth, no calibration).
    """
    if not logs:
        raise ValueError("no log to survey from")
    if imu is not None:
        if len(logs) != 1 or ground_truths is not None or calibrate:
            raise ValueError("--imu surveys one log at a time, without --use-ground-truth or "
                             "--calibrate")
        from qada_gtsam.inertial.survey import survey_map_inertial

        return survey_map_inertial(logs[0].epochs, logs[0].stamps_ns, receiver, led_map, *imu,
                                   position_std=position_std, level_floor=level_floor,
                                   min_epochs_seen=min_epochs_seen)
    ground_truth = None
    if ground_truths is not None:
        truths = []
        for index, (data, truth) in enumerate(zip(logs, ground_truths, strict=True)):
            if truth is None:
                raise ValueError(f"log {index + 1} holds no ground truth (--use-ground-truth needs "
                                 "it in every bag)")
            truths.append(_truth_positions(data.stamps_ns, truth))
        ground_truth = (np.concatenate(truths), ground_truth_std)
    stamps, log_starts = joined_stamps([data.stamps_ns for data in logs])
    epochs = concatenated([data.epochs for data in logs])  # a table, not 180 000 objects an hour
    initial = None
    if len(logs) > 1:  # each log's per-epoch starts its own (none held across a join)
        k = receiver.intrinsics.model_vector()
        starts = []
        for data in logs:
            starts += batch_start(absolute_epochs(data.epochs, receiver, k), receiver,
                                  receiver.intrinsics, data.stamps_ns,
                                  relative_tolerance=START_TOLERANCE)
        initial = (starts, led_map.positions)
    return survey_map(epochs, stamps, receiver, led_map, initial=initial,
                      log_starts=log_starts,
                      reference_solves=reference_solves,
                      position_std=position_std, ground_truth=ground_truth,
                      min_epochs_seen=min_epochs_seen, calibrate=calibrate,
                      level_floor=level_floor)


def survey_with_bound(data: LogEpochs, receiver: ReceiverSpec, led_map: LedMap, *,
                      position_std: float | None = None,
                      level_floor: LevelFloor | None = None
                      ) -> tuple[SurveyResult, SurveyBound]:
    """``qada bound survey``: the survey of one log and its Cramer-Rao bound
    (:func:`~qada_gtsam.bounds.survey_bound.survey_bound`) at the survey's estimate (its
    trajectory and refined positions, with the map's survey priors and the ``level_floor``)."""
    result = survey_logs([data], receiver, led_map, position_std=position_std,
                         level_floor=level_floor)
    stated = led_map.with_positions(result.led_map.positions,
                                    led_map.survey_covariances(position_std))
    bound = survey_bound(data.epochs, data.stamps_ns, receiver, stated,
                         np.array([pose.rotation().matrix() for pose in result.poses]),
                         np.array([np.asarray(pose.translation()) for pose in result.poses]),
                         level_floor=level_floor)
    return result, bound


def refined_map_document(result: SurveyResult, surveyed: LedMap) -> dict:
    """The refined map's YAML mapping (DESIGN section 4, each LED's ``position_covariance``),
    with per LED the ``surveyed_position``, the ``epochs_seen`` and whether it was ``refined``
    (keys the map readers ignore; ``qada report --leds`` plots them), and the survey's summary
    under ``survey``."""
    document = result.led_map.to_dict()
    for entry, led, position in zip(document["leds"], result.leds, surveyed.positions,
                                    strict=True):
        entry["surveyed_position"] = [float(v) for v in position]
        entry["epochs_seen"] = led.epochs_seen
        entry["refined"] = led.refined
    document["survey"] = {"kept_led_ids": result.kept_led_ids,
                          "calibration": result.to_dict()["calibration"],
                          "gauge": [mode.to_dict() for mode in result.gauge],
                          "converged": result.converged, "iterations": result.iterations}
    return document


def track_refining_map(data: LogEpochs, log: RssLog, receiver: ReceiverSpec, led_map: LedMap, *,
                       position_std: float | None = None, with_fit: bool = True,
                       level_floor: LevelFloor | None = None) -> tuple[LogTrack, SurveyResult]:
    """``qada track --mode smooth --refine-map``: the log smoothed jointly with its LED positions.

    The poses' covariances include the map's uncertainty; the track carries the fit test
    (:func:`refined_map_fit`) unless ``with_fit=False``.
    """
    data = with_log_noise_level(data)
    start = time.perf_counter()
    result = survey_logs([data], receiver, led_map, position_std=position_std,
                         level_floor=level_floor)
    seconds = time.perf_counter() - start
    fit = refined_map_fit(data, log, receiver, result) if with_fit else None
    track = LogTrack("smooth", data.stamps_ns, list(result.poses),
                     list(result.pose_covariances), seconds, fit)
    return track, result


def refined_map_fit(data: LogEpochs, log: RssLog, receiver: ReceiverSpec,
                    survey: SurveyResult) -> FitTest:
    """The fit test of :func:`track_refining_map`'s solution ``survey``, on its own (the command
    runs it after writing): on the epochs rebuilt with the refined map, with the LED variables
    counted as fitted parameters.

    Parameters
    ----------
    data : LogEpochs
        The log that was tracked (with the surveyed map).
    log : RssLog
        The same log as read from the bag.
    receiver : ReceiverSpec
    survey : SurveyResult

    Returns
    -------
    FitTest
    """
    refined = with_log_noise_level(log_epochs(log, survey.led_map, receiver))
    variables = 3 * sum(led.epochs_seen > 0 for led in survey.leds)
    return residual_fit(refined.epochs, survey.poses, survey.conditional_pose_covariances,
                        receiver.intrinsics, [], receiver.aperture_radius,
                        receiver.noise_correlation, data.noise_level,
                        parameters=variables,
                        parameter_covariance=receiver.parameter_covariance)
