"""The survey's problem (:mod:`~qada_gtsam.smoothing.map_survey`): the batch smoother's
trajectory with the seen LEDs' world positions as variables, its block-arrow linearization and
the covariances from it.

The normal matrix is block-arrow: the epochs' banded part ``A`` (9 unknowns each, bandwidth 17),
the LEDs' block-diagonal part ``C`` (3 per LED) and their coupling ``B``, stored sparse (each
epoch's rows hold the LEDs it saw). The QADA factors' Jacobian with respect to an LED's position
comes from the measurement model
(:func:`~qada_gtsam.model.measurement.d_mu_d_led_positions`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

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
from qada_gtsam.model.measurement import d_mu_d_led_positions
from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.smoothing.banded_algebra import (
    arrow_shared_part,
    arrow_step,
    marginal_blocks,
)
from qada_gtsam.smoothing.batch_smoother import BatchProblem, BatchState
from qada_gtsam.smoothing.survey_coupling import CouplingPattern, summed_by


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
class LedVariables:
    """The survey's LED variables on a trajectory problem.

    ``led_rows`` (K, N) is each padded observation's row in the map (-1 on padding); ``free``
    the M map rows refined, with their prior information ``(M, 3, 3)`` around ``surveyed``
    (M, 3), m; ``position_priors`` optional ``(world_t_rx (K, 3), information (K,))`` per epoch
    (0 information: no prior); ``calibrate`` makes the model vector ``[um, vm, h]`` a variable
    too (free: no prior).
    """

    led_rows: NDArray[np.int64]
    free: NDArray[np.int64]
    surveyed: NDArray[np.float64]
    prior_information: NDArray[np.float64]
    position_priors: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    calibrate: bool = False


class SurveyTerms:
    """The LED variables' terms on a banded trajectory problem (a mixin: the problem gives
    ``count``, ``block`` (unknowns per epoch, the pose's 6 first), ``padded``, ``base_cost`` and
    ``base_linearize(state, on_chunk)``, whose chunks' pose Jacobians are for the pose of
    ``state.rotations``; its QADA factors read the LEDs from :meth:`led_positions`)."""

    def _with_leds(self, leds: LedVariables) -> None:
        self.calibrate = leds.calibrate
        variable = np.full(int(leds.led_rows.max(initial=-1)) + 2, -1, dtype=np.int64)
        variable[leds.free] = np.arange(leds.free.size)
        self.variable_of = np.where(self.padded.mask, variable[leds.led_rows], -1)  # (K, N)
        self.pattern = CouplingPattern.of(self.variable_of, leds.free.size,
                                          3 if leds.calibrate else 0, self.block)
        self.surveyed = leds.surveyed
        self.prior_information = leds.prior_information
        self.position_priors = leds.position_priors

    def led_positions(self, state, rows: slice) -> NDArray[np.float64]:
        """The LEDs' world positions in the epochs ``rows`` (B, N, 3): the free ones the
        state's."""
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

    def cost(self, state) -> float:
        return self.base_cost(state) + 0.5 * self._prior_terms(state)

    def linearize_survey(self, state):
        """The arrow system: the epochs' :class:`BatchSystem` (priors included), their coupling
        ``B`` (bK, S) to the shared variables (the LEDs' 3M coordinates, then with ``calibrate``
        the model vector's 3) as a sparse matrix (each epoch's rows hold only the LEDs it saw),
        the shared block ``C`` (S, S) and its gradient (S,)."""
        count, leds = self.count, state.leds.shape[0]
        parameters = 3 if self.calibrate else 0
        coupling_k = np.zeros((count, self.block, parameters))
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

        system = self.base_linearize(state, on_chunk)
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


class SurveyProblem(SurveyTerms, BatchProblem):
    """The batch smoother's problem with the free LEDs' positions as variables (``leds``);
    ``weights_mu`` is where ``Sigma`` is evaluated (default: at the measured ``t``; a bound
    evaluates it at the predicted ``mu``); ``level_floor`` a prior on every pose's height and
    tilt (:mod:`~qada_gtsam.factors.level_floor`)."""

    def __init__(self, epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                 receiver: ReceiverSpec, k: NDArray[np.float64], prior: ConstantVelocityPrior,
                 leds: LedVariables, weights_mu=None,
                 level_floor: LevelFloor | None = None) -> None:
        BatchProblem.__init__(self, epochs, stamps_ns, receiver, k, prior, Weighting.SIGMA,
                              weights_mu, level_floor)
        self._with_leds(leds)

    def model_vector(self, state: SurveyState) -> NDArray[np.float64]:
        return state.k if self.calibrate else self.k

    def base_cost(self, state: SurveyState) -> float:
        return BatchProblem.cost(self, state)

    def base_linearize(self, state: SurveyState, on_chunk):
        return BatchProblem.linearize(self, state, on_chunk, model_jacobian=self.calibrate)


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
                 level_floor: LevelFloor | None = None, problem_of=None,
                 log_starts: Sequence[int] = (0,)) -> SurveySetup:
    """The survey problem of :func:`survey_map` (its parameters), with ``Sigma`` evaluated at
    ``weights_mu`` where given (per epoch, :func:`~qada_gtsam.per_epoch.padding.pad_epochs`);
    ``problem_of(epochs, leds, weights_mu)`` builds another problem on the same
    :class:`LedVariables` (default: :class:`SurveyProblem` with ``prior`` and ``level_floor``);
    ``log_starts`` are the epochs that begin a log (each with the first-velocity prior)."""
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
    leds = LedVariables(led_rows, free, led_map.positions[free], information, priors, calibrate)
    if problem_of is None:
        problem = SurveyProblem(epochs, stamps_ns, receiver, k, prior, leds, weights_mu,
                                level_floor)
    else:
        problem = problem_of(epochs, leds, weights_mu)
    if hasattr(problem, "join_logs"):
        problem.join_logs(log_starts)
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
