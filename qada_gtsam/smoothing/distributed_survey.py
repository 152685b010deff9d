"""Building-scale surveys: each log's trajectory eliminated where the log is, the LED system on
the client (``qada survey BAG... --jobs N`` or ``--scheduler ADDRESS``).

A survey of many logs (:func:`~qada_gtsam.smoothing.map_survey.survey_map`) is block-arrow with
one band per log: the logs share only the LEDs. Each log is a :class:`LogPart`, held by a worker
(a worker's logs in one :class:`LogParts`, its Dask actor) or in this process: it reads its
log, keeps its trajectory, linearizes it with its LEDs as border variables, and for a damping
``lambda`` eliminates its band, handing back its Schur complement onto the LEDs it saw and its
reduced gradient,

    S_l = C_l - B_l^T (A_l + lambda D_l)^-1 B_l,    r_l = g_l - B_l^T (A_l + lambda D_l)^-1 g_A,l

(a few hundred numbers: no epoch leaves the worker). The client sums them with the LEDs' survey
priors, damps the sum's diagonal as :func:`~qada_gtsam.smoothing.banded_algebra.arrow_step`
damps the single system's, solves for the LEDs' step and sends it back; each part
substitutes its trajectory's step, evaluates its cost and linearizes there. The loop is the
survey's own (:func:`~qada_gtsam.graphs.solver.damped_loop`: the same acceptance, damping and
stopping rules), and so are its solves: each after the first leaves out the observations near
the importer's dark rule at each part's held-out reference, with the LEDs where the solve before
put them. It is the single process's problem, the logs joined as
:func:`~qada_gtsam.pipelines.survey.survey_logs` joins them (each log's first velocity with its
weak prior; the motion prior across the joins carries no information): the same answer.

The client holds the LED system (3M x 3M for M LEDs seen) and the parts' replies, not the logs;
the trajectories stay with their parts (:meth:`LogPart.poses`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

import gtsam
import numpy as np
import scipy.linalg
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from qada_gtsam.assessment.dark_rule import at_reference
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import ConstantVelocityPrior
from qada_gtsam.graphs.solver import DIAGONAL_FLOOR, damped_loop
from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.rss_log import LogEpochs
from qada_gtsam.smoothing.banded_algebra import schur_onto_shared
from qada_gtsam.smoothing.batch_smoother import batch_start
from qada_gtsam.smoothing.map_survey import (
    MIN_EPOCHS_SEEN,
    START_TOLERANCE,
    SURVEY_REFERENCE_SOLVES,
    SURVEY_RELATIVE_TOLERANCE,
    SurveyResult,
    held_out_reference,
    refined_leds,
    with_led_positions,
)
from qada_gtsam.smoothing.survey_gauge import gauge_report
from qada_gtsam.smoothing.survey_problem import SurveyProblem, SurveyState, survey_setup
from qada_gtsam.smoothing.trajectory import REFERENCE_RELATIVE_TOLERANCE


class LogSource(Protocol):
    """Where a part's log comes from (picklable: it travels to the worker)."""

    def load(self, led_map: LedMap, receiver: ReceiverSpec) -> LogEpochs:
        """The log's epochs, built with ``led_map``."""
        ...


@dataclass(frozen=True)
class Reduced:
    """A part's elimination at one damping: its LEDs' map rows (M_l,), Schur complement
    (3M_l, 3M_l), reduced gradient (3M_l,) and the diagonal of its own LED block (3M_l,)."""

    rows: NDArray[np.int64]
    schur: NDArray[np.float64]
    gradient: NDArray[np.float64]
    diagonal: NDArray[np.float64]


class LogPart:
    """One log's share of a distributed survey (module docstring), on a worker.

    Parameters
    ----------
    source : LogSource
    receiver : ReceiverSpec
    led_map : LedMap
        The surveyed map (the epochs are built with it; its priors stay with the client).
    position_std : float, optional
        As the survey's.
    level_floor : LevelFloor, optional
    """

    def __init__(self, source: LogSource, receiver: ReceiverSpec, led_map: LedMap, *,
                 position_std: float | None = None,
                 level_floor: LevelFloor | None = None) -> None:
        threadpool_limits(limits=1)  # one BLAS thread per worker process
        data = source.load(led_map, receiver)
        self.receiver, self.led_map = receiver, led_map
        self.position_std, self.level_floor = position_std, level_floor
        self.k = receiver.intrinsics.model_vector()
        self.stamps = data.stamps_ns
        self.epochs = absolute_epochs(data.epochs, receiver, self.k)
        self.weights = None
        starts = batch_start(self.epochs, receiver, receiver.intrinsics, self.stamps,
                             relative_tolerance=START_TOLERANCE)
        self.state = SurveyState(np.array([pose.rotation().matrix() for pose in starts]),
                                 np.array([np.asarray(pose.translation()) for pose in starts]),
                                 np.zeros((len(starts), 3)), np.zeros((0, 3)), self.k.copy())
        self.system = self.candidate = self.solved = None
        self.epochs_count = len(self.epochs)
        self._setup(led_map.positions)

    def _setup(self, positions: NDArray[np.float64]) -> None:
        """The problem on the current epochs, its LEDs at ``positions`` (N_map, 3), without the
        LEDs' priors (the client's)."""

        def problem_of(epochs, leds, weights):
            return SurveyProblem(epochs, self.stamps, self.receiver, self.k,
                                 ConstantVelocityPrior(),
                                 replace(leds, prior_information=np.zeros_like(
                                     leds.prior_information)), weights, self.level_floor)

        self.setup = survey_setup(self.epochs, self.stamps, self.receiver, self.led_map, self.k,
                                  ConstantVelocityPrior(), self.position_std,
                                  weights_mu=self.weights, problem_of=problem_of)
        self.state = replace(self.state, leds=positions[self.setup.free].copy())
        self.system = self.candidate = self.solved = None

    def rows(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The map rows of its LEDs (M_l,) and every map row's epochs seen (N_map,)."""
        return self.setup.free, self.setup.seen

    def cost(self) -> float:
        """Its cost at its state (the LEDs' priors not included)."""
        return self.setup.problem.cost(self.state)

    def linearize(self) -> None:
        """Linearize at its state (dropping a candidate)."""
        self.candidate = self.solved = None
        self.system = self.setup.problem.linearize_survey(self.state)

    def accept(self) -> None:
        """The candidate becomes the state, its linearization the system."""
        self.state, self.system = self.candidate
        self.candidate = self.solved = None

    def reduce(self, damping: float) -> Reduced | None:
        """Eliminate the band at ``damping`` (module docstring; the system is used up);
        ``None`` when the damped band is not positive definite."""
        poses, coupling, shared, shared_gradient = self.system
        self.system = None
        factor = poses.factor(damping)
        if factor is None:
            return None
        y = scipy.linalg.cho_solve_banded((factor, False), poses.gradient.reshape(-1),
                                          check_finite=False)
        self.solved = (factor, y, coupling)
        return Reduced(self.setup.free, schur_onto_shared(factor, coupling, shared),
                       shared_gradient - coupling.T @ y, np.diag(shared).copy())

    def evaluate(self, led_step: NDArray[np.float64]) -> tuple[float, float]:
        """The candidate at the LEDs' step (3M_l,): its trajectory's step substituted, its cost
        and linearization there; returns the cost and the largest trajectory step."""
        factor, y, coupling = self.solved
        self.solved = None
        pose_step = -y - (scipy.linalg.cho_solve_banded((factor, False), coupling @ led_step,
                                                        check_finite=False)
                          if led_step.size else 0.0)
        pose_step = np.asarray(pose_step).reshape(self.state.rotations.shape[0], -1)
        candidate = self.state.retract((pose_step, led_step))
        system = self.setup.problem.linearize_survey(candidate)
        self.candidate = (candidate, system)
        return system[0].cost, float(np.max(np.abs(pose_step), initial=0.0))

    def next_solve(self, positions: NDArray[np.float64]) -> int:
        """Leave out the observations near the dark rule at the held-out reference (the LEDs
        at ``positions`` (N_map, 3)) and set up the next solve; the observations left out."""
        if self.system is None:
            self.linearize()
        reference = held_out_reference(self.setup.problem, self.state, self.system)
        epochs = with_led_positions(self.setup.epochs, self.led_map, positions)
        self.system = None
        self.epochs, self.weights, dropped = at_reference(
            epochs, self.stamps, reference, self.k, self.receiver.aperture_radius,
            self.receiver.noise_correlation, raw=False)
        self._setup(positions)
        return dropped

    def poses(self) -> list[gtsam.Pose3]:
        """Its trajectory (``world_T_rx`` per epoch)."""
        return [gtsam.Pose3(gtsam.Rot3(rotation), position) for rotation, position
                in zip(self.state.rotations, self.state.positions, strict=True)]


class LogParts:
    """The :class:`LogPart` s of one worker (one Dask actor for all of its logs): each method
    is :class:`LogPart`'s for every log, in order, so that a round of the loop costs the client
    one call per worker, not one per log (on 20 hall logs of 30 s, 2 workers were 1.65 x faster
    than 1 with a call per log, 1.78 x with one per worker: BENCHMARKS.md section 11).

    Parameters
    ----------
    sources : sequence of LogSource
    receiver, led_map, position_std, level_floor
        As :class:`LogPart`'s.
    """

    def __init__(self, sources: Sequence[LogSource], receiver: ReceiverSpec, led_map: LedMap, *,
                 position_std: float | None = None,
                 level_floor: LevelFloor | None = None) -> None:
        self.parts = [LogPart(source, receiver, led_map, position_std=position_std,
                              level_floor=level_floor) for source in sources]

    def rows(self) -> list[tuple[NDArray[np.int64], NDArray[np.int64]]]:
        return [part.rows() for part in self.parts]

    def cost(self) -> list[float]:
        return [part.cost() for part in self.parts]

    def linearize(self) -> None:
        for part in self.parts:
            part.linearize()

    def accept(self) -> None:
        for part in self.parts:
            part.accept()

    def reduce(self, damping: float) -> list[Reduced | None]:
        return [part.reduce(damping) for part in self.parts]

    def evaluate(self, led_steps: Sequence[NDArray[np.float64]]) -> list[tuple[float, float]]:
        return [part.evaluate(step) for part, step in zip(self.parts, led_steps, strict=True)]

    def next_solve(self, positions: NDArray[np.float64]) -> list[int]:
        return [part.next_solve(positions) for part in self.parts]

    def poses(self) -> list[list[gtsam.Pose3]]:
        return [part.poses() for part in self.parts]


def _gathered(replies: Sequence[Any]) -> list[Any]:
    """The results of the groups' calls (a Dask actor's futures, or plain values)."""
    return [reply.result() if hasattr(reply, "result") else reply for reply in replies]


def _each_log(replies: Sequence[Any]) -> list[Any]:
    """The groups' replies (a list per group) as one list, a reply per log."""
    return [reply for group in _gathered(replies) for reply in group]


@dataclass
class _Step:
    """A step of the loop: the LEDs' (3M,), and the largest trajectory step (known once the
    parts have evaluated the candidate)."""

    leds: NDArray[np.float64]
    largest_pose: float = 0.0


@dataclass(frozen=True)
class _State:
    """The loop's state on the client: the free LEDs' positions (M, 3) and the step that made
    it (the parts hold the trajectories: of the accepted state, and of one candidate)."""

    leds: NDArray[np.float64]
    step: _Step | None = None


#: The loop's systems are held by the parts: its tokens say whose linearization it is.
_CURRENT, _CANDIDATE = "current", "candidate"


class DistributedSurvey:
    """The client's side of a distributed survey (module docstring) over ``parts`` (a
    :class:`LogParts` per worker: actors, or in this process) for ``led_map`` and its survey
    covariances (N_map, 3, 3)."""

    def __init__(self, parts: Sequence[Any], led_map: LedMap,
                 survey_covariances: NDArray[np.float64]) -> None:
        self.parts, self.led_map = list(parts), led_map
        self.survey_covariances = survey_covariances
        self.positions = led_map.positions.copy()
        self.rows()

    def rows(self) -> None:
        """The free LEDs (every LED a part sees) and each part's slots among them."""
        groups = _gathered([part.rows() for part in self.parts])
        self.group_sizes = [len(group) for group in groups]
        replies = [reply for group in groups for reply in group]
        self.seen = np.sum([seen for _, seen in replies], axis=0)
        self.free = np.flatnonzero(self.seen > 0)
        slot_of = np.full(len(self.led_map), -1)
        slot_of[self.free] = np.arange(self.free.size)
        self.part_coordinates = [(3 * slot_of[rows][:, None] + np.arange(3)).reshape(-1)
                                 for rows, _ in replies]
        self.information = np.linalg.inv(self.survey_covariances[self.free])

    def _prior(self, leds: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        """The LEDs' survey priors: cost and gradient (3M,)."""
        offset = leds - self.led_map.positions[self.free]
        gradient = np.einsum("mij,mj->mi", self.information, offset).reshape(-1)
        return 0.5 * float(np.einsum("mi,mij,mj->", offset, self.information, offset)), gradient

    def system(self, leds: NDArray[np.float64], damping: float):
        """The parts' eliminations summed with the priors at ``leds``: the LEDs' damped Schur
        complement (3M, 3M) and gradient (3M,), or ``None`` when a part's band is not positive
        definite at this damping."""
        reduced = _each_log([part.reduce(damping) for part in self.parts])
        if any(reply is None for reply in reduced):
            return None
        schur = (scipy.linalg.block_diag(*self.information) if self.free.size
                 else np.zeros((0, 0)))
        diagonal = np.diag(schur).copy()
        _, gradient = self._prior(leds)
        for reply, index in zip(reduced, self.part_coordinates, strict=True):
            schur[np.ix_(index, index)] += reply.schur
            diagonal[index] += reply.diagonal
            gradient[index] += reply.gradient
        schur[np.diag_indices_from(schur)] += damping * np.maximum(diagonal, DIAGONAL_FLOOR)
        return schur, gradient

    def solve(self, relative_tolerance: float, max_iterations: int):
        """One Levenberg-Marquardt solve (module docstring) from the parts' states; leaves the
        parts linearized at the solution."""
        current = _State(self.positions[self.free].copy())
        held = {"current": current, "pending": None}
        cost = sum(_each_log([part.cost() for part in self.parts])) + self._prior(
            current.leds)[0]

        def linearize(state: _State) -> str:
            _gathered([part.linearize() for part in self.parts])
            return _CURRENT

        def solve(system: str, damping: float) -> _Step | None:
            if system == _CANDIDATE:  # the loop accepted the candidate: the parts' state too
                _gathered([part.accept() for part in self.parts])
                held["current"] = held["pending"]
            solved = self.system(held["current"].leds, damping)
            if solved is None:
                return None
            schur, gradient = solved
            if not gradient.size:
                return _Step(np.zeros(0))
            try:
                return _Step(scipy.linalg.solve(schur, -gradient, assume_a="pos"))
            except (np.linalg.LinAlgError, scipy.linalg.LinAlgWarning):
                return None

        def evaluate(candidate: _State) -> tuple[float, str]:
            held["pending"] = candidate
            step = candidate.step
            steps = [step.leds[index] for index in self.part_coordinates]
            bounds = np.cumsum([0, *self.group_sizes])
            replies = _each_log([part.evaluate(steps[start:stop]) for part, start, stop
                                 in zip(self.parts, bounds[:-1], bounds[1:], strict=True)])
            step.largest_pose = max((largest for _, largest in replies), default=0.0)
            return sum(cost for cost, _ in replies) + self._prior(candidate.leds)[0], _CANDIDATE

        outcome = damped_loop(
            current, cost, linearize=linearize, solve=solve,
            retract=lambda state, step: _State(state.leds + step.leds.reshape(-1, 3), step),
            evaluate=evaluate,
            largest_step=lambda step: float(max(step.largest_pose,
                                                np.max(np.abs(step.leds), initial=0.0))),
            consumes_system=True, linearizes_on_evaluate=True, max_iterations=max_iterations,
            relative_tolerance=relative_tolerance)
        if outcome.state is held["pending"] and held["current"] is not held["pending"]:
            _gathered([part.accept() for part in self.parts])  # the last step was accepted
        else:  # a rejected candidate, or a consumed system: linearize at the solution
            linearize(outcome.state)
        self.positions = self.positions.copy()
        self.positions[self.free] = outcome.state.leds
        return outcome


def survey_distributed(parts: Sequence[Any], led_map: LedMap, *,
                       position_std: float | None = None,
                       min_epochs_seen: int = MIN_EPOCHS_SEEN, max_iterations: int = 50,
                       relative_tolerance: float = SURVEY_RELATIVE_TOLERANCE,
                       reference_solves: int = SURVEY_REFERENCE_SOLVES,
                       reference_tolerance: float = REFERENCE_RELATIVE_TOLERANCE) -> SurveyResult:
    """The survey of the logs held by ``parts`` (:class:`LogParts`, or their Dask actors), as
    :func:`~qada_gtsam.smoothing.map_survey.survey_map` solves them joined. The result has the
    refined map, the LEDs' joint covariance, gauge and weak directions; the poses stay with the
    parts (its ``poses`` is empty)."""
    survey_covariances = led_map.survey_covariances(position_std)
    client = DistributedSurvey(parts, led_map, survey_covariances)
    iterations, dropped = 0, 0
    for solve in range(reference_solves):
        last = solve == reference_solves - 1
        outcome = client.solve(relative_tolerance if last else reference_tolerance,
                               max_iterations)
        iterations += outcome.iterations
        if last:
            break
        dropped = sum(_each_log([part.next_solve(client.positions) for part in client.parts]))
        client.rows()
    schur, _ = client.system(client.positions[client.free], 0.0)  # at the solution
    led_covariance = np.linalg.inv(schur)
    free = client.free
    refined_map, corrections = refined_leds(led_map, free, client.seen, survey_covariances,
                                            client.positions[free], led_covariance,
                                            min_epochs_seen)
    gauge, weak = gauge_report(client.positions[free], led_covariance, survey_covariances[free],
                               led_map.ids[free])
    return SurveyResult(refined_map, corrections, gauge, [], None, iterations, outcome.cost,
                        outcome.converged, outcome.reason, led_covariance,
                        weak_directions=weak, dark_rule_dropped=dropped)


def dask_parts(client, sources: Sequence[LogSource], receiver: ReceiverSpec, led_map: LedMap, *,
               position_std: float | None = None,
               level_floor: LevelFloor | None = None) -> list[Any]:
    """A :class:`LogParts` actor on each worker of the Dask ``client``, the sources dealt to
    them round-robin (each log read where it is)."""
    workers = sorted(client.scheduler_info()["workers"])
    if not workers:
        raise ValueError("the Dask cluster has no workers")
    futures = [client.submit(LogParts, list(sources[index::len(workers)]), receiver, led_map,
                             position_std=position_std, level_floor=level_floor, actor=True,
                             workers=[worker], pure=False)
               for index, worker in enumerate(workers) if sources[index::len(workers)]]
    return [future.result() for future in futures]


def local_parts(sources: Sequence[LogSource], receiver: ReceiverSpec, led_map: LedMap, *,
                position_std: float | None = None,
                level_floor: LevelFloor | None = None) -> list[LogParts]:
    """The sources' :class:`LogParts` in this process (one group)."""
    return [LogParts(sources, receiver, led_map, position_std=position_std,
                     level_floor=level_floor)]
