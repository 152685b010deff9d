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

Bearings fix a map only up to a similarity (translation, rotation, scale): without pose priors
the LED priors hold that gauge, and :class:`GaugeMode` reports how much of it they hold.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np
import scipy.linalg
import scipy.sparse
from numpy.typing import NDArray

from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.epoch_table import EpochTable, epoch_sizes
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.factors.normdiff import Weighting
from qada_gtsam.intrinsics import Intrinsics
from qada_gtsam.model.measurement import d_mu_d_led_positions
from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.smoothing.banded_algebra import (
    arrow_loop,
    arrow_shared_part,
    arrow_step,
    marginal_blocks,
)
from qada_gtsam.smoothing.batch_smoother import BLOCK, BatchProblem, BatchState, batch_start
from qada_gtsam.smoothing.survey_coupling import CouplingPattern, summed_by
from qada_gtsam.smoothing.survey_gauge import GaugeMode, WeakDirection, gauge_report

#: An LED seen in fewer epochs keeps its surveyed position (and is named in the report).
MIN_EPOCHS_SEEN = 50
#: Levenberg-Marquardt stops when a step decreases the cost by less than this fraction. The
#: survey's last steps shrink slowly along the directions its priors hold: on an hour-long
#: office log the three before the last decreased the cost (8.0e5) by 7e-4, 6e-6 and 1e-6; this
#: tolerance stops one step earlier than the smoothers' 1e-12, the map within 5.5e-7 m (2e-4 of
#: the LEDs' std) of its; on a 60 s log the same map to 4e-16 m.
SURVEY_RELATIVE_TOLERANCE = 1e-10
#: The per-epoch starts' relative tolerance: a start, which the survey's first step moves by
#: far more than this leaves (the hour's 180 001 starts in 9.0 s instead of 10.5 s at 1e-10).
START_TOLERANCE = 1e-6


@dataclass
class SurveyState(BatchState):
    """The trajectory, the LEDs' world positions (M, 3), m, and the receiver's model vector
    ``k`` (estimated with ``--calibrate``)."""

    leds: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    k: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    def retract(self, step) -> SurveyState:
        """``step`` = (pose step (K, 9), shared step (3M [+ 3],))."""
        pose_step, shared_step = step
        moved = BatchState.retract(self, pose_step)
        count = self.leds.size
        k = self.k + shared_step[count:] if shared_step.size > count else self.k
        return SurveyState(moved.rotations, moved.positions, moved.velocities,
                            self.leds + shared_step[:count].reshape(-1, 3), k)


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
                "final_cost": self.final_cost, "converged": self.converged,
                "reason": self.reason}


class SurveyProblem(BatchProblem):
    """The trajectory problem with the free LEDs' positions as variables (module docstring).

    ``led_rows`` (K, N) is each padded observation's row in ``led_map`` (-1 on padding);
    ``free`` the map rows refined, with their prior information ``(M, 3, 3)`` around
    ``surveyed``; ``position_priors`` optional ``(world_t_rx (K, 3), information (K,))`` per
    epoch (0 information: no prior); ``calibrate`` makes the model vector ``[um, vm, h]`` a
    variable too (free: no prior); ``weights_mu`` is where ``Sigma`` is evaluated (default: at
    the measured ``t``; a bound evaluates it at the predicted ``mu``); ``level_floor`` a prior
    on every pose's height and tilt (:mod:`~qada_gtsam.factors.level_floor`).
    """

    def __init__(self, epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 receiver: ReceiverSpec, k: NDArray[np.float64], prior: ConstantVelocityPrior,
                 led_rows: NDArray[np.int64], free: NDArray[np.int64],
                 surveyed: NDArray[np.float64], prior_information: NDArray[np.float64],
                 position_priors: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
                 calibrate: bool = False, weights_mu=None,
                 level_floor: LevelFloor | None = None) -> None:
        super().__init__(epochs, stamps_ns, receiver, k, prior, Weighting.SIGMA, weights_mu,
                         level_floor)
        self.calibrate = calibrate
        variable = np.full(int(led_rows.max(initial=-1)) + 2, -1, dtype=np.int64)
        variable[free] = np.arange(free.size)
        self.variable_of = np.where(self.padded.mask, variable[led_rows], -1)  # (K, N)
        self.pattern = CouplingPattern.of(self.variable_of, free.size, 3 if calibrate else 0)
        self.surveyed = surveyed
        self.prior_information = prior_information
        self.position_priors = position_priors

    def model_vector(self, state: SurveyState) -> NDArray[np.float64]:
        return state.k if self.calibrate else self.k

    def led_positions(self, state: SurveyState, rows: slice) -> NDArray[np.float64]:
        positions = self.padded.led_positions[rows].copy()
        variable = self.variable_of[rows]
        free = variable >= 0
        positions[free] = state.leds[variable[free]]
        return positions

    def _prior_terms(self, state: SurveyState):
        """LED priors: whitened residuals (M, 3) via the information's Cholesky; pose priors."""
        offset = state.leds - self.surveyed
        led_cost = float(np.einsum("mi,mij,mj->", offset, self.prior_information, offset))
        pose_cost = 0.0
        if self.position_priors is not None:
            target, information = self.position_priors
            pose_cost = float(np.sum(information * np.sum((state.positions - target) ** 2, axis=1)))
        return led_cost + pose_cost

    def cost(self, state: SurveyState) -> float:
        return BatchProblem.cost(self, state) + 0.5 * self._prior_terms(state)

    def linearize_survey(self, state: SurveyState):
        """The arrow system: the epochs' :class:`BatchSystem` (priors included), their coupling
        ``B`` (9K, S) to the shared variables (the LEDs' 3M coordinates, then with ``calibrate``
        the model vector's 3) as a sparse matrix (each epoch's rows hold only the LEDs it saw),
        the shared block ``C`` (S, S) and its gradient (S,)."""
        count, leds = self.count, state.leds.shape[0]
        parameters = 3 if self.calibrate else 0
        coupling_k = np.zeros((count, BLOCK, parameters))
        led_blocks = np.array(self.prior_information, dtype=float, copy=True)
        cross = np.zeros((leds, 3, parameters))
        k_block, k_gradient = np.zeros((parameters, parameters)), np.zeros(parameters)
        offset = state.leds - self.surveyed
        led_gradient = np.einsum("mij,mj->mi", self.prior_information, offset)
        data = np.empty(self.pattern.indices.size)  # B's entries, in the pattern's order
        observed = 0  # observations of free LEDs before the chunk (row-major, as the pattern)

        def on_chunk(rows: slice, error, d_pose, d_k):
            nonlocal k_block, k_gradient, observed
            variable = self.variable_of[rows]
            b_index, n_index = np.nonzero(variable >= 0)  # the free LEDs' observations, (O_c,)
            slots = variable[b_index, n_index]
            d_obs = d_pose[b_index, n_index]  # (O_c, 2, 6)
            d_led = d_mu_d_led_positions(d_obs[:, None], state.rotations[rows][b_index])[:, 0]
            d_led_t = np.swapaxes(d_led, 1, 2)  # (O_c, 3, 2)
            data[self.pattern.positions(slice(observed, observed + slots.size))] = (
                np.swapaxes(d_obs, 1, 2) @ d_led)
            observed += slots.size
            led_blocks[...] += summed_by(slots, d_led_t @ d_led, leds)
            led_gradient[...] += summed_by(slots, (d_led_t @ error[b_index, n_index, :, None])
                                            [..., 0], leds)
            if parameters:
                d_k = d_k[..., :parameters]
                coupling_k[rows, :6] += np.einsum("bnri,bnrj->bij", d_pose, d_k)
                k_block = k_block + np.einsum("bnri,bnrj->ij", d_k, d_k)
                k_gradient = k_gradient + np.einsum("bnri,bnr->i", d_k, error)
                cross[...] += summed_by(slots, d_led_t @ d_k[b_index, n_index], leds)

        system = BatchProblem.linearize(self, state, on_chunk, model_jacobian=self.calibrate)
        if self.position_priors is not None:  # information * |t - target|^2, d t / d v = R
            target, information = self.position_priors
            rotation_t = np.swapaxes(state.rotations, 1, 2)
            system.main_diagonal()[:, 3:6] += information[:, None]
            system.gradient[:, 3:6] += information[:, None] * np.einsum(
                "kij,kj->ki", rotation_t, state.positions - target)
        system.cost += 0.5 * self._prior_terms(state)
        shared = np.zeros((3 * leds + parameters, 3 * leds + parameters))
        shared[:3 * leds, :3 * leds] = scipy.linalg.block_diag(*led_blocks) if leds else 0.0
        if parameters:
            shared[:3 * leds, 3 * leds:] = cross.reshape(3 * leds, parameters)
            shared[3 * leds:, :3 * leds] = shared[:3 * leds, 3 * leds:].T
            shared[3 * leds:, 3 * leds:] = k_block
        coupling = self.pattern.matrix(data, coupling_k)
        return (system, coupling, shared,
                np.concatenate([led_gradient.reshape(-1), k_gradient]))


@dataclass(frozen=True)
class SurveySetup:
    """A log's survey problem (:func:`survey_setup`): the epochs at their absolute noise level,
    the problem, the map rows that are variables (``free``, every LED seen), the epochs each map
    row was seen in, and the map's survey covariances (N_map, 3, 3)."""

    epochs: Sequence[EpochObservation]
    problem: SurveyProblem
    free: NDArray[np.int64]
    seen: NDArray[np.int64]
    survey_covariances: NDArray[np.float64]


def survey_setup(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 receiver: ReceiverSpec, led_map: LedMap, k: NDArray[np.float64],
                 prior: ConstantVelocityPrior, position_std: float | None = None,
                 ground_truth: tuple[NDArray[np.float64], float] | None = None,
                 calibrate: bool = False, weights_mu=None,
                 level_floor: LevelFloor | None = None) -> SurveySetup:
    """The survey problem of :func:`survey_map` (its parameters), with ``Sigma`` evaluated at
    ``weights_mu`` where given (per epoch, :func:`~qada_gtsam.per_epoch.padding.pad_epochs`)."""
    survey_covariances = led_map.survey_covariances(position_std)
    epochs = absolute_epochs(epochs, receiver, k)
    sizes = epoch_sizes(epochs)
    width = max(1, int(sizes.max(initial=0)))
    led_rows = np.full((len(epochs), width), -1, dtype=np.int64)
    mask = np.arange(width) < sizes[:, None]
    if sizes.sum():
        led_rows[mask] = led_map.indices_of(
            epochs.column("led_ids") if isinstance(epochs, EpochTable)
            else np.concatenate([e.led_ids for e in epochs if len(e)]))
    seen = np.bincount(led_rows[mask], minlength=len(led_map))
    # every LED seen at all is a variable: an LED held at its surveyed position would anchor the
    # gauge at its survey error as if it were exact (on a 10 s log the refined LEDs' error was
    # then 2.5 x their reported std); those seen too little are reported at their survey
    free = np.flatnonzero(seen > 0)
    information = np.linalg.inv(survey_covariances[free])
    priors = None
    if ground_truth is not None:
        target, std = ground_truth
        known = np.all(np.isfinite(target), axis=1)
        priors = (np.where(known[:, None], target, 0.0), np.where(known, 1.0 / std**2, 0.0))
    if calibrate and k.size != 3:
        raise ValueError("--calibrate in the survey estimates the paper's [um, vm, h]; the "
                         "receiver file is as built: calibrate it with qada calibrate")
    problem = SurveyProblem(epochs, stamps_ns, receiver, k, prior, led_rows, free,
                            led_map.positions[free], information, priors, calibrate,
                            weights_mu, level_floor)
    return SurveySetup(epochs, problem, free, seen, survey_covariances)


def arrow_covariances(system, poses: bool = True):
    """From an arrow system linearized at a solution (:meth:`SurveyProblem.linearize_survey`):
    the shared variables' covariance (S, S), and with ``poses`` each pose's marginal with the
    shared variables held (K, 6, 6) and with their uncertainty added (K, 6, 6) (else ``None``)."""
    _, schur = arrow_step(system, 0.0)
    shared_covariance = np.linalg.inv(schur)
    if not poses:
        return shared_covariance, None, None
    blocks = marginal_blocks(system[0], keep=6)
    added = arrow_shared_part(system, shared_covariance, keep=6)
    added += blocks
    return shared_covariance, blocks, added


def survey_map(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
               receiver: ReceiverSpec, led_map: LedMap, *,
               intrinsics: Intrinsics | None = None,
               prior: ConstantVelocityPrior | None = None, position_std: float | None = None,
               ground_truth: tuple[NDArray[np.float64], float] | None = None,
               min_epochs_seen: int = MIN_EPOCHS_SEEN, max_iterations: int = 50,
               relative_tolerance: float = SURVEY_RELATIVE_TOLERANCE,
               covariances: bool = True, calibrate: bool = False,
               initial: tuple[Sequence[gtsam.Pose3], NDArray[np.float64]] | None = None,
               level_floor: LevelFloor | None = None) -> SurveyResult:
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
    setup = survey_setup(epochs, stamps_ns, receiver, led_map, k, prior, position_std,
                         ground_truth, calibrate, level_floor=level_floor)
    epochs, problem, free = setup.epochs, setup.problem, setup.free
    survey_covariances, seen = setup.survey_covariances, setup.seen
    reported = seen >= min_epochs_seen
    start_leds = led_map.positions if initial is None else np.asarray(initial[1], dtype=float)
    # per-epoch starts: from the coarse-to-fine start (the trajectory fitted to the surveyed
    # map, :mod:`~qada_gtsam.smoothing.coarse_start`) the hour's survey took 13 steps, not 10
    starts = (batch_start(epochs, receiver, intrinsics, relative_tolerance=START_TOLERANCE)
              if initial is None else initial[0])
    state = SurveyState(np.array([pose.rotation().matrix() for pose in starts]),
                         np.array([np.asarray(pose.translation()) for pose in starts]),
                         np.zeros((len(starts), 3)), start_leds[free].copy(), k.copy())

    def evaluate(candidate: SurveyState):
        system = problem.linearize_survey(candidate)  # the next step's, if it is accepted
        return system[0].cost, system

    outcome = arrow_loop(state, problem.cost(state), problem.linearize_survey, evaluate,
                         max_iterations=max_iterations, relative_tolerance=relative_tolerance,
                         linearizes_on_evaluate=True)
    state, system = outcome.state, outcome.system
    if system is None:
        system = problem.linearize_survey(state)
    problem = setup = None  # its padded epochs and coupling pattern (0.2 GB of an hour)
    shared_covariance, blocks, added = arrow_covariances(system, covariances)
    led_covariance = shared_covariance[:3 * free.size, :3 * free.size]
    pose_covariances = conditional = None
    if covariances:
        conditional, pose_covariances = list(blocks), list(added)  # the lists hold views
    refined_positions = led_map.positions.copy()
    refined_covariances = survey_covariances.copy()
    for slot, row in enumerate(free):
        if reported[row]:
            refined_positions[row] = state.leds[slot]
            refined_covariances[row] = led_covariance[3 * slot:3 * slot + 3,
                                                      3 * slot:3 * slot + 3]
    corrections = [LedCorrection(int(led_map.ids[row]),
                                 refined_positions[row] - led_map.positions[row],
                                 np.sqrt(np.diag(refined_covariances[row])), int(seen[row]),
                                 bool(reported[row]))
                   for row in range(len(led_map))]
    gauge, weak = gauge_report(state.leds, led_covariance, survey_covariances[free],
                               led_map.ids[free], with_gauge=ground_truth is None)
    poses = [gtsam.Pose3(gtsam.Rot3(rotation), position)
             for rotation, position in zip(state.rotations, state.positions, strict=True)]
    return SurveyResult(led_map.with_positions(refined_positions, refined_covariances),
                        corrections, gauge, poses, pose_covariances, outcome.iterations,
                        outcome.cost, outcome.converged, outcome.reason, led_covariance,
                        conditional,
                        Intrinsics.from_vector(state.k) if calibrate else None,
                        shared_covariance[3 * free.size:, 3 * free.size:] if calibrate else None,
                        weak)

