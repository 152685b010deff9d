"""The LED map as installed: LED positions refined jointly with the trajectory (bundle adjustment).

The batch smoother's problem (:class:`~qada_gtsam.smoothing.batch_smoother.BatchProblem`: a pose
and a velocity per epoch, the QADA factors, the constant-velocity prior) gains one world position
per LED seen in the log, with a Gaussian prior at its surveyed position (the map's
``position_std`` or ``position_covariance``, or ``--position-std``); those seen in fewer than
:data:`MIN_EPOCHS_SEEN` epochs keep their surveyed positions in the refined map. The QADA
factors' Jacobian with respect to an LED's position comes from the measurement model
(:func:`~qada_gtsam.model.measurement.d_mu_d_led_positions`). Optional position priors on the
poses (a motion-capture ground truth) enter per epoch.

The normal matrix is block-arrow: the epochs' banded part ``A`` (9 unknowns each, bandwidth 17),
the LEDs' block-diagonal part ``C`` (3 per LED) and their coupling ``B``, stored sparse (each
epoch's rows hold the LEDs it saw). Each damped step eliminates the epochs (banded Cholesky of
``A``, solved for the gradient and for ``B`` a few columns at a time), solves the LEDs' Schur
complement ``C - B^T A^-1 B`` (dense, 3 per LED), and substitutes back: linear in the epochs,
and no array of the log's length times the LEDs'. The LEDs' covariance is the inverse of that
Schur complement; a pose's marginal is its block of ``A^-1`` (the RTS recursion) plus that of
``X S^-1 X^T`` (``X = A^-1 B``), also a few columns at a time.

As the smoother, the survey solves more than once (:data:`SURVEY_REFERENCE_SOLVES`): each
solve after the first leaves out the LED observations near the importer's dark rule at a
reference (each pose of the solve before without its own epoch, the LEDs where it put them) and
evaluates the weights there; the problem itself is
:mod:`~qada_gtsam.smoothing.survey_problem`'s.

Bearings fix a map only up to a similarity (translation, rotation, scale): without pose priors
the LED priors hold that gauge, and :class:`~qada_gtsam.smoothing.survey_gauge.GaugeMode`
reports how much of it they hold (:mod:`~qada_gtsam.smoothing.survey_gauge`, with the
eigen-directions the log leaves to the priors).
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
from qada_gtsam.epoch_table import EpochTable, stacked
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.smoothing.banded_algebra import (
    CHUNK_EPOCHS,
    arrow_loop,
    marginal_blocks,
)
from qada_gtsam.smoothing.batch_smoother import batch_start
from qada_gtsam.smoothing.leave_one_out import held_out_poses
from qada_gtsam.smoothing.survey_gauge import GaugeMode, WeakDirection, gauge_report
from qada_gtsam.smoothing.survey_problem import (
    SurveyProblem,
    SurveyState,
    arrow_covariances,
    survey_setup,
)
from qada_gtsam.smoothing.trajectory import REFERENCE_RELATIVE_TOLERANCE

#: An LED seen in fewer epochs keeps its surveyed position (and is named in the report).
MIN_EPOCHS_SEEN = 50
#: Levenberg-Marquardt stops when a step decreases the cost by less than this fraction. The
#: survey's last steps shrink slowly along the directions its priors hold: on an hour-long
#: office log the three before the last decreased the cost (8.0e5) by 7e-4, 6e-6 and 1e-6; this
#: tolerance stops one step earlier than the smoothers' 1e-12, the map within 5.5e-7 m (2e-4 of
#: the LEDs' std) of its; on a 60 s log the same map to 4e-16 m.
SURVEY_RELATIVE_TOLERANCE = 1e-10
#: Solves of a survey (as the smoother's :data:`~qada_gtsam.smoothing.trajectory.
#: REFERENCE_SOLVES`, one fewer): each after the first at the dark rule's reference. On six
#: 20 s ground-robot logs at 5 W the refined LEDs were 1.69 x their bound after one solve,
#: 0.97394 x after two and 0.97393 x after three, which took 35% more time.
SURVEY_REFERENCE_SOLVES = 2
#: The per-epoch starts' relative tolerance: a start, which the survey's first step moves by
#: far more than this leaves (the hour's 180 001 starts in 9.0 s instead of 10.5 s at 1e-10).
START_TOLERANCE = 1e-6


@dataclass(frozen=True)
class LedCorrection:
    """One LED's refinement: ``correction`` (refined - surveyed, m) and its ``std`` per axis (m),
    the epochs that saw it, and whether it was refined (False: seen too little, kept)."""

    led_id: int
    correction: NDArray[np.float64]
    std: NDArray[np.float64]
    epochs_seen: int
    refined: bool

    def to_dict(self) -> dict:
        return {"id": self.led_id, "correction_m": self.correction.tolist(),
                "std_m": self.std.tolist(), "epochs_seen": self.epochs_seen,
                "refined": self.refined}


@dataclass(frozen=True)
class SurveyResult:
    """Outcome of :func:`survey_map`.

    Attributes
    ----------
    led_map : LedMap
        The refined map (the surveyed positions where not refined), with each LED's covariance
        (refined: the posterior marginal; kept: the survey's).
    leds : list of LedCorrection
    gauge : list of GaugeMode
        The seven similarity directions (empty with pose priors, which fix them).
    weak_directions : list of WeakDirection
        The eigen-directions of the map the log leaves to the priors, weakest first.
    dark_rule_dropped : int
        LED observations the last solve left out (the importer's dark rule at the reference).
    poses : list of gtsam.Pose3
    pose_covariances : list of ndarray (6, 6), optional
        Marginals (the LEDs' uncertainty included).
    conditional_pose_covariances : list of ndarray (6, 6), optional
        With the LEDs held at the estimate (for the fit test's leverage).
    intrinsics, intrinsics_covariance : optional
        With ``calibrate``: the estimated ``[um, vm, h]`` and their covariance (3, 3), m^2.
    iterations, final_cost, converged, reason
        The solver's.
    led_covariance : ndarray, shape (3M, 3M)
        Joint covariance of the LED variables (every LED the log saw, in map order).
    """

    led_map: LedMap
    leds: list[LedCorrection]
    gauge: list[GaugeMode]
    poses: list[gtsam.Pose3]
    pose_covariances: list[NDArray[np.float64]] | None
    iterations: int
    final_cost: float
    converged: bool
    reason: str
    led_covariance: NDArray[np.float64]
    conditional_pose_covariances: list[NDArray[np.float64]] | None = None
    intrinsics: Intrinsics | None = None
    intrinsics_covariance: NDArray[np.float64] | None = None
    weak_directions: list[WeakDirection] = field(default_factory=list)
    dark_rule_dropped: int = 0

    @property
    def kept_led_ids(self) -> list[int]:
        """LEDs seen too little to refine."""
        return [led.led_id for led in self.leds if not led.refined]

    def to_dict(self) -> dict:
        calibration = None
        if self.intrinsics is not None:
            calibration = {"intrinsics": self.intrinsics.parameters_dict(),
                           "std_m": np.sqrt(np.diag(self.intrinsics_covariance)).tolist()}
        return {"leds": [led.to_dict() for led in self.leds], "calibration": calibration,
                "gauge": [mode.to_dict() for mode in self.gauge],
                "weak_directions": [weak.to_dict() for weak in self.weak_directions],
                "kept_led_ids": self.kept_led_ids, "iterations": self.iterations,
                "dark_rule_dropped": self.dark_rule_dropped,
                "final_cost": self.final_cost, "converged": self.converged,
                "reason": self.reason}


def _state_of(poses: Sequence[gtsam.Pose3], leds: NDArray[np.float64],
              k: NDArray[np.float64]) -> SurveyState:
    """A survey state at rest from poses and every map row's LED position (N_map, 3)."""
    return SurveyState(np.array([pose.rotation().matrix() for pose in poses]),
                       np.array([np.asarray(pose.translation()) for pose in poses]),
                       np.zeros((len(poses), 3)), leds.copy(), k.copy())


def solve_survey(problem, state, max_iterations: int,
           relative_tolerance: float):
    """Levenberg-Marquardt on the arrow system; each candidate's linearization is the next
    step's."""

    def evaluate(candidate: SurveyState):
        system = problem.linearize_survey(candidate)
        return system[0].cost, system

    return arrow_loop(state, problem.cost(state), problem.linearize_survey, evaluate,
                      max_iterations=max_iterations, relative_tolerance=relative_tolerance,
                      linearizes_on_evaluate=True)


def held_out_reference(problem: SurveyProblem, state: SurveyState, system) -> list[gtsam.Pose3]:
    """Each pose of a solved survey without its own epoch's measurement, the LEDs held
    (:func:`~qada_gtsam.smoothing.leave_one_out.held_out_poses`): the poses of the state's
    ``rotations`` and ``positions`` (the receiver's; the IMU's in the inertial survey), whose
    tangent the first six unknowns of each epoch of ``system`` and ``problem.own_terms`` are."""
    marginals = marginal_blocks(system[0], keep=6)
    poses = [gtsam.Pose3(gtsam.Rot3(rotation), np.asarray(position))
             for rotation, position in zip(state.rotations, state.positions, strict=True)]
    held = []
    for start in range(0, len(poses), CHUNK_EPOCHS):
        rows = slice(start, min(start + CHUNK_EPOCHS, len(poses)))
        information, gradient, _ = problem.own_terms(state, rows)
        held += held_out_poses(poses[rows], marginals[rows], information, -gradient)
    return held


def with_led_positions(epochs: Sequence[EpochObservation], led_map: LedMap,
                        positions: NDArray[np.float64]) -> Sequence[EpochObservation]:
    """The epochs with each LED at ``positions`` (N_map, 3) of its map row."""
    table = stacked(epochs)
    if table is None:
        return [replace(epoch, led_positions=positions[led_map.indices_of(epoch.led_ids)])
                for epoch in epochs]
    return replace(table, led_positions=positions[led_map.indices_of(table.led_ids)])


def survey_map(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
               receiver: ReceiverSpec, led_map: LedMap, *,
               intrinsics: Intrinsics | None = None,
               prior: ConstantVelocityPrior | None = None, position_std: float | None = None,
               ground_truth: tuple[NDArray[np.float64], float] | None = None,
               min_epochs_seen: int = MIN_EPOCHS_SEEN, max_iterations: int = 50,
               relative_tolerance: float = SURVEY_RELATIVE_TOLERANCE,
               covariances: bool = True, calibrate: bool = False,
               initial: tuple[Sequence[gtsam.Pose3], NDArray[np.float64]] | None = None,
               level_floor: LevelFloor | None = None, weights_mu=None,
               reference_solves: int = SURVEY_REFERENCE_SOLVES,
               reference_tolerance: float = REFERENCE_RELATIVE_TOLERANCE,
               log_starts: Sequence[int] = (0,)) -> SurveyResult:
    """Refine the map's LED positions from a log (module docstring).

    Parameters
    ----------
    epochs, stamps_ns
        The log (its epochs built with the surveyed map; sigma weighting, point sources).
    receiver : ReceiverSpec
    led_map : LedMap
        The surveyed map; its ``position_covariances``, or ``position_std`` for LEDs without.
    intrinsics : Intrinsics, optional
        Fixed receiver parameters (default: the receiver file's).
    prior : ConstantVelocityPrior, optional
    position_std : float, optional
        Isotropic survey std (m) for LEDs whose map entry states none.
    ground_truth : (world_t_rx (K, 3), std), optional
        Position priors on every epoch's pose (m; NaN rows: none), e.g. motion capture.
    min_epochs_seen : int
    max_iterations : int
    relative_tolerance : float
        Levenberg-Marquardt's (:data:`SURVEY_RELATIVE_TOLERANCE`).
    covariances : bool
        Also the poses' marginals.
    calibrate : bool
        Also estimate the receiver's ``[um, vm, h]`` (free, from ``intrinsics``; the paper's
        model: an as-built receiver's other parameters stay fixed).
    initial : (poses, LED positions (N_map, 3)), optional
        Where to start (default: the batched per-epoch poses and the surveyed positions).
    level_floor : LevelFloor, optional
        A prior on every pose's height (and tilt): a receiver on a ground robot.
    weights_mu : sequence of ndarray (N_i, 2), optional
        Where each epoch's ``Sigma`` is evaluated, in one solve (default: at the measured ``t``,
        and ``reference_solves`` solves).
    reference_solves : int
        :data:`SURVEY_REFERENCE_SOLVES`, as the smoother's: each solve after the first
        uses the LEDs clear of the importer's dark rule at a reference (each pose of the solve
        before without its own epoch's measurement, the LEDs at their refined positions) and
        evaluates the weights there (:func:`~qada_gtsam.assessment.dark_rule.at_reference`).
        The rule's selection biased the single solve: on 20 s ground-robot logs at 5 W,
        refined LEDs 1.7 x their bound.
    reference_tolerance : float
        Levenberg-Marquardt's relative tolerance in the solves before the last.
    log_starts : sequence of int
        The epochs that begin a log (logs joined in one survey): each log's first velocity has
        the motion prior's weak prior.

    Returns
    -------
    SurveyResult
    """
    if (epochs.luminaires is not None if isinstance(epochs, EpochTable)
            else any(epoch.luminaires is not None for epoch in epochs)):
        raise ValueError("the survey models point sources and the map gives luminaire radii: "
                         "survey with a copy of the map without the radius keys (the discs' "
                         "centres are what it refines), then put the radii back")
    prior = prior or ConstantVelocityPrior()
    intrinsics = intrinsics or receiver.intrinsics
    k = intrinsics.model_vector()
    options = {"position_std": position_std, "ground_truth": ground_truth,
               "calibrate": calibrate, "level_floor": level_floor}
    start = None
    if initial is not None:
        start = _state_of(initial[0], np.asarray(initial[1], dtype=float), k)
    iterations, dropped = 0, 0
    solves = 1 if weights_mu is not None else reference_solves
    for solve in range(solves):
        last = solve == solves - 1
        setup = survey_setup(epochs, stamps_ns, receiver, led_map, k, prior,
                             weights_mu=weights_mu, log_starts=log_starts, **options)
        if start is None:  # per-epoch starts: from the coarse-to-fine start (the trajectory
            # fitted to the surveyed map, :mod:`~qada_gtsam.smoothing.coarse_start`) the hour's
            # survey took 13 steps, not 10
            starts = batch_start(setup.epochs, receiver, intrinsics, stamps_ns,
                                 relative_tolerance=START_TOLERANCE)
            start = _state_of(starts, led_map.positions, k)
        state = SurveyState(start.rotations, start.positions, start.velocities,
                            start.leds[setup.free] if start.leds.shape[0] == len(led_map)
                            else start.leds, start.k)
        outcome = solve_survey(setup.problem, state, max_iterations,
                         relative_tolerance if last else reference_tolerance)
        iterations += outcome.iterations
        state, system = outcome.state, outcome.system
        if system is None:
            system = setup.problem.linearize_survey(state)
        if last:
            break
        # the reference of the importer's dark rule (as the smoother's): each pose without its
        # own epoch's measurement, the LEDs at their refined positions
        reference = held_out_reference(setup.problem, state, system)
        positions = led_map.positions.copy()
        positions[setup.free] = state.leds
        epochs = with_led_positions(setup.epochs, led_map, positions)  # at the noise level
        system = setup = None
        epochs, weights_mu, dropped = at_reference(
            epochs, stamps_ns, reference,
            state.k if calibrate else k, receiver.aperture_radius, receiver.noise_correlation,
            raw=False)
        start = replace(state, leds=positions)
    poses = [gtsam.Pose3(gtsam.Rot3(rotation), position)
             for rotation, position in zip(state.rotations, state.positions, strict=True)]
    return survey_result(led_map, setup, state.leds, system, poses, SolveReport(
        iterations, outcome.cost, outcome.converged, outcome.reason, dropped),
        min_epochs_seen, covariances=covariances, gauge=ground_truth is None,
        k=state.k if calibrate else None)


@dataclass(frozen=True)
class SolveReport:
    """What a survey's solves report: their steps, the last cost, whether and why they stopped,
    and the observations the last left out (the dark rule at its reference)."""

    iterations: int
    cost: float
    converged: bool
    reason: str
    dark_rule_dropped: int


def refined_leds(led_map: LedMap, free: NDArray[np.int64], seen: NDArray[np.int64],
                 survey_covariances: NDArray[np.float64], leds: NDArray[np.float64],
                 led_covariance: NDArray[np.float64], min_epochs_seen: int
                 ) -> tuple[LedMap, list[LedCorrection]]:
    """The refined map and each LED's correction: the ``free`` map rows' estimates ``leds``
    (M, 3) with their blocks of ``led_covariance`` (3M, 3M) where ``seen`` (N_map,) reaches
    ``min_epochs_seen``; the survey's positions and ``survey_covariances`` elsewhere."""
    reported = seen >= min_epochs_seen
    positions = led_map.positions.copy()
    covariances = survey_covariances.copy()
    for slot, row in enumerate(free):
        if reported[row]:
            positions[row] = leds[slot]
            covariances[row] = led_covariance[3 * slot:3 * slot + 3, 3 * slot:3 * slot + 3]
    corrections = [LedCorrection(int(led_map.ids[row]), positions[row] - led_map.positions[row],
                                 np.sqrt(np.diag(covariances[row])), int(seen[row]),
                                 bool(reported[row])) for row in range(len(led_map))]
    return led_map.with_positions(positions, covariances), corrections


def survey_result(led_map: LedMap, setup, leds: NDArray[np.float64], system,
                  poses: list[gtsam.Pose3], report: SolveReport, min_epochs_seen: int, *,
                  covariances: bool, gauge: bool, k: NDArray[np.float64] | None = None,
                  pose_adjoint: NDArray[np.float64] | None = None) -> SurveyResult:
    """The :class:`SurveyResult` of a solved survey: ``setup`` its last
    :class:`~qada_gtsam.smoothing.survey_problem.SurveySetup`, ``leds`` (M, 3) its free LEDs,
    ``system`` its arrow system at the solution (released here), ``poses`` the receiver's; with
    ``covariances`` the poses' marginals (their state's, mapped by ``pose_adjoint`` (6, 6) to
    the receiver's), ``gauge`` the similarity report, ``k`` the estimated model vector."""
    free, survey_covariances, seen = setup.free, setup.survey_covariances, setup.seen
    setup = None  # its padded epochs and coupling pattern (0.2 GB of an hour)
    shared_covariance, blocks, added = arrow_covariances(system, covariances)
    system = None
    led_covariance = shared_covariance[:3 * free.size, :3 * free.size]
    pose_covariances = conditional = None
    if covariances:
        if pose_adjoint is not None:
            blocks, added = (pose_adjoint @ blocks @ pose_adjoint.T,
                             pose_adjoint @ added @ pose_adjoint.T)
        conditional, pose_covariances = list(blocks), list(added)  # the lists hold views
    refined_map, corrections = refined_leds(led_map, free, seen, survey_covariances, leds,
                                            led_covariance, min_epochs_seen)
    modes, weak = gauge_report(leds, led_covariance, survey_covariances[free],
                               led_map.ids[free], with_gauge=gauge)
    return SurveyResult(refined_map, corrections, modes, poses, pose_covariances, report.iterations,
                        report.cost, report.converged, report.reason, led_covariance,
                        conditional, None if k is None else Intrinsics.from_vector(k),
                        None if k is None
                        else shared_covariance[3 * free.size:, 3 * free.size:],
                        weak, report.dark_rule_dropped)

