"""The LED map surveyed with the IMU (``qada survey --imu``): the inertial smoother's banded
problem (:mod:`~qada_gtsam.inertial.banded`: per epoch the IMU's pose, velocity and bias,
GTSAM's preintegrated IMU factors between epochs) with the seen LEDs' world positions as border
variables (:class:`~qada_gtsam.smoothing.survey_problem.SurveyTerms`, the survey's block-arrow
solve).

Bearings alone fix the map and the trajectory only up to a similarity of the scene; the
accelerometer sees gravity and metric acceleration, which fix the scene's tilt (rotation about x
and y) and, where the trajectory accelerates, its scale: of the seven directions the priors held,
translation and yaw remain (a visual-inertial estimator's four-dimensional gauge).

An LED moved by ``delta`` moves in the receiver's frame as the IMU translated by ``-delta`` does
(the receiver rides on the IMU at a fixed lever arm), so the LEDs' Jacobian is the pose
Jacobian's translation part rotated by ``world_R_imu``, as with the receiver's own pose. As
the inertial smoother, the survey solves :data:`~qada_gtsam.inertial.graph.SOLVES` times, each
after the first, as the plain survey's, on the LEDs clear of the importer's dark rule (its selection
corrected) at the held-out poses of the solve before (each without its own epoch's measurement:
:func:`~qada_gtsam.smoothing.map_survey.held_out_reference`; the LEDs where it put them) and its
weights there. At the last solution itself (the inertial smoother's reference), with the
uncorrected guard, the refined LEDs were 1.03-1.21 x their bound over the eight 20 s rows of 20
logs (issue 28's study), against 0.96-1.08 x for the survey without the IMU; at the held-out
poses 0.98-1.12 x.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.dark_rule import at_reference
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.imu.validation import validate_imu
from qada_gtsam.inertial.banded import InertialBatchProblem, receiver_poses
from qada_gtsam.inertial.graph import (
    MAX_IMU_GAP_SAMPLES,
    SOLVES,
    prepared,
    smooth_inertial,
)
from qada_gtsam.inertial.preintegrated import NavigationStates, preintegrated_intervals
from qada_gtsam.inertial.preintegration import imu_intervals
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.rss_log import ImuTrack
from qada_gtsam.smoothing.map_survey import (
    MIN_EPOCHS_SEEN,
    SURVEY_RELATIVE_TOLERANCE,
    SolveReport,
    SurveyResult,
    held_out_reference,
    solve_survey,
    survey_result,
    with_led_positions,
)
from qada_gtsam.smoothing.survey_problem import LedVariables, SurveyTerms, survey_setup
from qada_gtsam.smoothing.trajectory import REFERENCE_RELATIVE_TOLERANCE


@dataclass
class InertialSurveyState(NavigationStates):
    """The IMU's states and the free LEDs' world positions (M, 3), m."""

    leds: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))

    def retract(self, step) -> InertialSurveyState:
        """``step`` = (state step (K, 15), LED step (3M,))."""
        state_step, led_step = step
        moved = NavigationStates.retract(self, state_step)
        return InertialSurveyState(moved.rotations, moved.positions, moved.velocities,
                                   moved.biases, self.leds + led_step.reshape(-1, 3))


class InertialSurveyProblem(SurveyTerms, InertialBatchProblem):
    """:class:`~qada_gtsam.inertial.banded.InertialBatchProblem` with the LED variables
    ``leds`` (no model vector: with the IMU the receiver's parameters stay fixed)."""

    def __init__(self, epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 receiver: ReceiverSpec, k: NDArray[np.float64], imu_T_rx: gtsam.Pose3,
                 intervals, spec: ImuSpec, motion, leds: LedVariables, weights_mu=None,
                 level_floor: LevelFloor | None = None) -> None:
        InertialBatchProblem.__init__(self, epochs, stamps_ns, receiver, k, imu_T_rx, intervals,
                                      spec, motion, weights_mu, level_floor)
        self._with_leds(leds)

    def base_cost(self, state: InertialSurveyState) -> float:
        return InertialBatchProblem.cost(self, state)

    def base_linearize(self, state: InertialSurveyState, on_chunk):
        return InertialBatchProblem.linearize(self, state, on_chunk)


def survey_map_inertial(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                        receiver: ReceiverSpec, led_map: LedMap, imu: ImuTrack, spec: ImuSpec, *,
                        intrinsics: Intrinsics | None = None,
                        position_std: float | None = None,
                        level_floor: LevelFloor | None = None,
                        min_epochs_seen: int = MIN_EPOCHS_SEEN, max_iterations: int = 50,
                        covariances: bool = True) -> SurveyResult:
    """Refine the map's LED positions from a log and its IMU (module docstring).

    Parameters
    ----------
    epochs, stamps_ns
        The log (its epochs built with the surveyed map; point sources) and its receiver-clock
        stamps, ns.
    receiver : ReceiverSpec
    led_map : LedMap
        The surveyed map; its ``position_covariances``, or ``position_std`` for LEDs without.
    imu : ImuTrack
        The IMU samples (validated first, as ``qada track --imu``).
    spec : ImuSpec
        The IMU file: noise densities, rate, ``T_rx_imu``, ``time_offset``.
    intrinsics : Intrinsics, optional
        Fixed receiver parameters (default: the receiver file's).
    position_std, level_floor, min_epochs_seen, max_iterations, covariances
        As :func:`~qada_gtsam.smoothing.map_survey.survey_map`'s.

    Returns
    -------
    SurveyResult
    """
    stamps, intrinsics, k, epochs, motion = prepared(epochs, stamps_ns, receiver, intrinsics,
                                                     None)
    validation = validate_imu(imu, spec.update_rate, MAX_IMU_GAP_SAMPLES)
    intervals = imu_intervals(validation.track, spec, stamps)
    # the start: the inertial smoother with the surveyed map (its dark-rule solves included)
    track = smooth_inertial(epochs, stamps, receiver, imu, spec, intrinsics=intrinsics,
                            pose_covariances=False, intervals=intervals,
                            level_floor=level_floor)
    preintegrated = preintegrated_intervals(intervals, spec)
    intervals = None
    rx_T_imu = gtsam.Pose3(spec.rx_T_imu)
    imu_T_rx = rx_T_imu.inverse()
    bodies = [pose.compose(rx_T_imu) for pose in track.poses]
    state = InertialSurveyState(np.array([body.rotation().matrix() for body in bodies]),
                                np.array([np.asarray(body.translation()) for body in bodies]),
                                np.asarray(track.velocities, dtype=float).copy(),
                                np.asarray(track.biases, dtype=float).copy(),
                                led_map.positions.copy())

    def problem_of(solved_epochs, leds: LedVariables, weights):
        return InertialSurveyProblem(solved_epochs, stamps, receiver, k, imu_T_rx, preintegrated,
                                     spec, motion, leds, weights, level_floor)

    iterations, dropped, used, weights = 0, track.dark_rule_dropped, epochs, None
    positions = led_map.positions.copy()
    for solve in range(SOLVES):
        last = solve == SOLVES - 1
        setup = survey_setup(used, stamps, receiver, led_map, k, motion, position_std,
                             weights_mu=weights, problem_of=problem_of)
        state = replace(state, leds=positions[setup.free])
        outcome = solve_survey(setup.problem, state, max_iterations,
                               SURVEY_RELATIVE_TOLERANCE if last
                               else REFERENCE_RELATIVE_TOLERANCE)
        iterations += outcome.iterations
        state, system = outcome.state, outcome.system
        if system is None:
            system = setup.problem.linearize_survey(state)
        positions = positions.copy()
        positions[setup.free] = state.leds
        if last:
            break
        # the dark rule's reference, as the plain survey's: each pose without its own epoch's
        # measurement (the IMU's, composed to the receiver's), the LEDs where the solve put them
        at = [pose.compose(imu_T_rx) for pose in held_out_reference(setup.problem, state, system)]
        absolute = setup.epochs
        system = setup = None
        used, weights, dropped = at_reference(
            with_led_positions(absolute, led_map, positions), stamps, at, k,
            receiver.aperture_radius, receiver.noise_correlation, raw=False)
    rotations, translations = receiver_poses(state, imu_T_rx)
    poses = [gtsam.Pose3(gtsam.Rot3(rotation), translation)
             for rotation, translation in zip(rotations, translations, strict=True)]
    return survey_result(led_map, setup, state.leds, system, poses, SolveReport(
        iterations, outcome.cost, outcome.converged, outcome.reason, dropped),
        min_epochs_seen, covariances=covariances, gauge=True,
        pose_adjoint=imu_T_rx.inverse().AdjointMap())
