"""Batch smoothing of a whole log: one ``Pose3`` per epoch, the QADA factors and a motion prior.

Motion prior (:mod:`qada_gtsam.factors.motion`): a random walk on SE(3) (pose variables only) or
constant velocity (pose and world-velocity variables, white-noise acceleration). Either bridges
epochs with fewer than 3 usable LEDs (or none), which still get poses. The LED map fixes the gauge.

Intrinsics (``intrinsics_mode``): ``fixed`` at the given values; ``prior``, a shared 3-vector
variable with a Gaussian prior from the receiver's calibrated values and covariance; ``free``, a
shared variable without prior: self-calibration from a moving receiver, no bench, no ground truth.
With a variable, the result holds its estimate, its marginal covariance and the observability
diagnostic (h is poorly observable without orientation change, and the diagnostic says so).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import ParameterUncertainty, graph_sensitivities, with_consider
from qada_gtsam.assessment.dark_rule import at_reference
from qada_gtsam.assessment.observability import (
    height_distance_trade,
    observability_of,
)
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation
from qada_gtsam.epoch_table import any_luminaires, epoch_sizes
from qada_gtsam.factors.level_floor import LevelFloor
from qada_gtsam.factors.motion import (
    ConstantVelocityPrior,
    MotionPrior,
    pose_key,
    velocity_key,
)
from qada_gtsam.factors.normdiff import Robust, Weighting
from qada_gtsam.graphs.epoch_factors import INTRINSICS_KEY, EpochFactors
from qada_gtsam.graphs.rss_graph import Measurement, RssSettings, RssVariables
from qada_gtsam.graphs.solver import levenberg_marquardt
from qada_gtsam.intrinsics import (
    PARAMETER_NAMES,
    PARAMETERS_BY_NAME,
    Intrinsics,
    ParameterSelection,
    ReceiverModel,
)
from qada_gtsam.per_epoch.estimate import tracking_starts
from qada_gtsam.per_epoch.noise_level import absolute_epochs
from qada_gtsam.smoothing.coarse_start import COARSE_START_EPOCHS, coarse_start
from qada_gtsam.smoothing.graph_consider import graph_smoother_sensitivities
from qada_gtsam.smoothing.leave_one_out import leave_one_out_poses
from qada_gtsam.smoothing.trajectory_estimate import TrajectoryEstimate

#: Solves of :func:`smooth_trajectory` on normalized differences with ``Sigma`` weights: the
#: first with every LED the importer kept and the weights at the measured ``t``, each later one
#: with the LEDs clear of the dark rule and the weights at the previous solve
#: (:mod:`~qada_gtsam.assessment.dark_rule`). On 20 s office logs at 1 W the first solve's
#: boresight error averaged -11.9 mm (1.5 of its std, t = -23 across 8 logs). Three: the second
#: solve's leave-one-out poses are a better reference than the first's (at 0.5 W, 8 logs of
#: seed 3001: -0.18 of the std with two solves, -0.095 with three).
REFERENCE_SOLVES = 3

#: Levenberg-Marquardt's relative tolerance in the solves before the last. Their poses are only
#: the reference at which the next solve chooses its LEDs and evaluates its weights. At this
#: tolerance the first solve of a 300 s office log (5 W) stopped after 6 steps instead of 8, its
#: poses within 1.8e-3 of their std of the converged ones (the worst of 15 001); the last solve
#: keeps the graph's 1e-12 (:func:`~qada_gtsam.graphs.solver.levenberg_marquardt`).
REFERENCE_RELATIVE_TOLERANCE = 1e-6


#: Motion prior of self-calibration: loose densities, so that the prior's pull on the poses does not
#: bias h (measured on a noise-free 10 s log at 5 W: 0.08 um with these, 1.1 um with the default
#: densities, against a std of 15 um; see RandomWalkPrior).
SELF_CALIBRATION_PRIOR = ConstantVelocityPrior(1.0, 1.0)


INTRINSICS_MODES = ("fixed", "prior", "free")


def _initial_poses(epochs: Sequence[EpochObservation], k: NDArray[np.float64],
                   receiver: ReceiverSpec, robust: Robust) -> list[gtsam.Pose3]:
    """Start poses (:func:`~qada_gtsam.per_epoch.estimate.tracking_start`) where an epoch allows
    one, held from the nearest earlier (or later) one elsewhere."""
    found = tracking_starts(epochs, receiver, k, robust)
    if all(pose is None for pose in found):
        raise ValueError("no epoch of the log has a closed-form pose (3 or more usable LEDs): "
                         "nothing to start the smoother from")
    first = next(pose for pose in found if pose is not None)
    held, last = [], first
    for pose in found:
        last = pose if pose is not None else last
        held.append(last)
    return held


def smooth_trajectory(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                      receiver: ReceiverSpec, *, intrinsics: Intrinsics | None = None,
                      reference_solves: int = REFERENCE_SOLVES,
                      reference_tolerance: float = REFERENCE_RELATIVE_TOLERANCE,
                      **options) -> TrajectoryEstimate:
    """Jointly estimate every epoch's pose of a log (:func:`smooth_once`, whose parameters
    ``options`` are), in ``reference_solves`` solves when the factors weigh normalized
    differences by ``Sigma``: each after the first starts from the previous solution, uses the
    LEDs clear of the importer's dark rule at a reference pose and evaluates the weights there
    (:data:`REFERENCE_SOLVES`, :func:`~qada_gtsam.assessment.dark_rule.at_reference`). The
    reference is each pose of the previous solve without its own epoch's measurement
    (:mod:`~qada_gtsam.smoothing.leave_one_out`) when the intrinsics are fixed and the loss is
    plain; else the previous solve's pose. The solves before the last stop at
    ``reference_tolerance`` (:data:`REFERENCE_RELATIVE_TOLERANCE`)."""
    weighted = (Weighting(options.get("weighting", Weighting.SIGMA)) is Weighting.SIGMA
                and Measurement(options.get("measurement", Measurement.NORMDIFF))
                is Measurement.NORMDIFF)
    free = options.get("intrinsics_mode", "fixed") != "fixed"
    held_out = (weighted and reference_solves >= 2 and not free
                and Robust(options.get("robust", Robust.NONE)) is Robust.NONE)
    # the solves before the last give the reference: their own covariances (C, no consider)
    before_last = {**options, "consider": None, "conditional_covariances": False,
                   "pose_covariances": True, "held_out_poses": True} if held_out else dict(options)
    before_last["relative_tolerance"] = reference_tolerance
    result = smooth_once(epochs, stamps_ns, receiver, intrinsics=intrinsics,
                         **(before_last if weighted and reference_solves >= 2 else options))
    if not weighted or reference_solves < 2:
        return result
    options.pop("initial_poses", None)
    before_last.pop("initial_poses", None)
    model = ReceiverModel(options.get("model", ReceiverModel.PAPER))
    start = ParameterSelection.of(intrinsics or receiver.intrinsics, model).fixed
    absolute = absolute_epochs(epochs, receiver, start)
    iterations = result.iterations
    used, used_weights = absolute, None
    for solve in range(1, reference_solves):
        theta = ParameterSelection.of(result.intrinsics, model).fixed if free else start
        if not held_out:
            reference = result.poses
        elif result.held_out_poses is not None and (solve > 1 or absolute is epochs):
            reference = result.held_out_poses  # the batched solve's, on the epochs it used
        else:
            reference = leave_one_out_poses(used, used_weights, result.poses,
                                            result.pose_covariances, receiver, theta)
        # what the held-out reference needed, released before the next solve (an hour's
        # covariances and selected epochs are 70 and 150 MB)
        result = replace(result, pose_covariances=None, held_out_poses=None)
        used = used_weights = None
        used, used_weights, dropped = at_reference(absolute, stamps_ns, reference, theta,
                                                   receiver.aperture_radius,
                                                   receiver.noise_correlation, raw=False)
        reference = None
        result = smooth_once(used, stamps_ns, receiver,
                             intrinsics=result.intrinsics if free else intrinsics,
                             initial_poses=result.poses, initial_velocities=result.velocities,
                             weights_mu=used_weights,
                             **(options if solve == reference_solves - 1 else before_last))
        iterations += result.iterations
        result = replace(result, dark_rule_dropped=dropped)
    return replace(result, iterations=iterations)


def smooth_once(epochs: Sequence[EpochObservation], stamps_ns: NDArray[np.int64],
                receiver: ReceiverSpec, *, intrinsics: Intrinsics | None = None,
                      prior: MotionPrior | None = None,
                      weighting: Weighting | str = Weighting.SIGMA,
                      robust: Robust | str = Robust.NONE, intrinsics_mode: str = "fixed",
                      max_iterations: int = 50, pose_covariances: bool = False,
                      relative_tolerance: float = 1e-12, held_out_poses: bool = False,
                      measurement: Measurement | str = Measurement.NORMDIFF,
                      rss: RssSettings | None = None,
                      led_map: LedMap | None = None,
                      model: ReceiverModel | str = ReceiverModel.PAPER,
                      initial_poses: Sequence[gtsam.Pose3] | None = None,
                      conditional_covariances: bool = False,
                      solver: str = "auto",
                      weights_mu: Sequence[NDArray[np.float64] | None] | None = None,
                      consider: ParameterUncertainty | None = None,
                      initial_velocities: NDArray[np.float64] | None = None,
                      level_floor: LevelFloor | None = None
                      ) -> TrajectoryEstimate:
    """One solve of every epoch's pose of a log (:func:`smooth_trajectory` repeats it).

    Parameters
    ----------
    epochs : sequence of EpochObservation
        One per timestamp, in time order (empty epochs allowed).
    stamps_ns : ndarray of int64, shape (K,)
        Strictly increasing sample times, ns.
    receiver : ReceiverSpec
    intrinsics : Intrinsics, optional
        Fixed values, or the start of the variable; default: the receiver's.
    prior : RandomWalkPrior or ConstantVelocityPrior, optional
        Motion prior (default: constant velocity with its default densities).
    weighting, robust
        As for :func:`~qada_gtsam.per_epoch.estimate.estimate_poses`.
    intrinsics_mode : {"fixed", "prior", "free"}
        See the module docstring; ``prior`` needs ``receiver.intrinsics_covariance``.
    max_iterations : int
    relative_tolerance : float
        Levenberg-Marquardt stops when a step decreases the cost by less than this fraction
        (:func:`~qada_gtsam.graphs.solver.levenberg_marquardt`).
    held_out_poses : bool
        With ``pose_covariances``, the batched smoother also returns each pose without its own
        epoch's measurement (:attr:`TrajectoryEstimate.held_out_poses`; the graph does not).
    pose_covariances : bool
        Also return every pose's marginal covariance (6x6, GTSAM's tangent ``[omega, v]``).
    measurement : {"normdiff", "rss"}
        ``rss``: RSS factors with one gain variable per LED shared by the whole log (and order
        variables, per ``rss``), started from the normalized-difference poses.
    rss : RssSettings, optional
    led_map : LedMap, optional
        For a gain prior.
    model : {"paper", "as-built"}
        Which receiver parameters a ``prior`` or ``free`` intrinsics variable holds
        (:class:`~qada_gtsam.intrinsics.ReceiverModel`); ``as-built`` with ``prior`` needs the
        receiver's ``parameter_covariance``.
    initial_poses : sequence of gtsam.Pose3, optional
        One per epoch (default: closed-form starts).
    conditional_covariances : bool
        With free intrinsics: also every pose's marginal with them held at the estimate (one more
        elimination: per-pose joint marginals with the shared variable cost 12 ms each through
        GTSAM's ``jointMarginalCovariance``, half the time of a 20 s log's calibration).
    solver : {"auto", "batched", "graph"}
        ``graph`` solves the GTSAM factor graph; ``batched`` the same problem linearized in numpy
        batches (:mod:`~qada_gtsam.smoothing.batch_smoother`, linear in the log, for the cases
        :func:`batchable` accepts); ``auto`` takes it wherever it applies.
    weights_mu : sequence of ndarray (N_i, 2) or None, optional
        Per epoch, where the factors evaluate ``Sigma`` (default: at the measured ``t``).
    initial_velocities : ndarray, shape (K, 3), optional
        With ``initial_poses`` and the constant-velocity prior: where the velocities start
        (default: at rest). A noise-free log's second solve stopped with its velocities near
        rest, the observations' cost already at rounding level.
    consider : ParameterUncertainty, optional
        With fixed intrinsics and ``pose_covariances``: the receiver file's parameter
        covariance, carried into the poses' covariances as a nuisance parameter (the consider
        form, :mod:`~qada_gtsam.assessment.consider`): ``pose_covariances`` are ``C + S P S^T``,
        ``conditional_pose_covariances`` the ``C``, and ``parameter_sensitivities`` the ``S``.
    level_floor : LevelFloor, optional
        A prior on every pose's height (and tilt): a receiver on a ground robot
        (:mod:`~qada_gtsam.factors.level_floor`).
    """
    model = ReceiverModel(model)
    if (intrinsics_mode == "free" and model is ReceiverModel.AS_BUILT and initial_poses is None
            and Measurement(measurement) is Measurement.NORMDIFF):
        # the paper's solution first, as in calibrate(): from the ideal start LM creeps
        paper = smooth_once(epochs, stamps_ns, receiver, intrinsics=intrinsics, prior=prior,
                            weighting=weighting, robust=robust, intrinsics_mode="free",
                            max_iterations=max_iterations, weights_mu=weights_mu,
                            level_floor=level_floor)
        refined = smooth_once(epochs, stamps_ns, receiver, intrinsics=paper.intrinsics,
                              prior=prior, weighting=weighting, robust=robust,
                              intrinsics_mode="free", max_iterations=max_iterations,
                              pose_covariances=pose_covariances, model=model,
                              initial_poses=paper.poses,
                              conditional_covariances=conditional_covariances,
                              weights_mu=weights_mu, level_floor=level_floor)
        return replace(refined, iterations=paper.iterations + refined.iterations)
    if intrinsics_mode not in INTRINSICS_MODES:
        raise ValueError(f"intrinsics_mode must be one of {INTRINSICS_MODES}, got {intrinsics_mode!r}")
    if consider is not None and intrinsics_mode != "fixed":
        raise ValueError("consider serves fixed intrinsics (a variable already carries its "
                         "uncertainty)")
    if intrinsics_mode == "prior" and receiver.intrinsics_covariance is None:
        raise ValueError("intrinsics_mode 'prior' needs an intrinsics_covariance in the receiver "
                         "file (a calibration result); use 'free' to self-calibrate")
    if (intrinsics_mode == "prior" and model is ReceiverModel.AS_BUILT
            and receiver.parameter_covariance is None):
        raise ValueError("an as-built prior needs the parameter_covariance of an as-built "
                         "calibration (qada calibrate --model as-built) in the receiver file")
    if Measurement(measurement) is Measurement.RSS and model is ReceiverModel.AS_BUILT:
        raise ValueError("the RSS smoother estimates the paper's parameters only; use "
                         "--measurement normdiff with --model as-built")
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if stamps.size != len(epochs):
        raise ValueError(f"{len(epochs)} epochs but {stamps.size} timestamps")
    if stamps.size < 2 or np.any(np.diff(stamps) <= 0):
        raise ValueError("timestamps must be at least two and strictly increasing")
    selection = ParameterSelection.of(intrinsics or receiver.intrinsics, model)
    k = selection.fixed
    prior = prior or ConstantVelocityPrior()
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    variable = intrinsics_mode != "fixed"
    epochs = absolute_epochs(epochs, receiver, k)
    variables = (RssVariables(rss or RssSettings(), receiver, led_map=led_map)
                 if Measurement(measurement) is Measurement.RSS else None)
    factory = EpochFactors(receiver, k, prior, Weighting(weighting), Robust(robust), variable,
                           variables, selection if variable and variables is None else None)
    if variable:
        values.insert(INTRINSICS_KEY, selection.start() if variables is None else k)
    if intrinsics_mode == "prior":
        covariance = (receiver.parameter_covariance if model is ReceiverModel.AS_BUILT
                      else receiver.intrinsics_covariance)
        graph.add(gtsam.PriorFactorVector(
            INTRINSICS_KEY, ParameterSelection.of(receiver.intrinsics, model).start(),
            gtsam.noiseModel.Gaussian.Covariance(covariance)))
    measured = epoch_sizes(epochs) > 0
    use_batch = batchable(epochs, intrinsics_mode, prior, robust, measurement)
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if solver == "batched" and not use_batch:
        raise ValueError("the batched smoother serves normalized differences with fixed "
                         "intrinsics, the constant-velocity prior, no robust loss and point "
                         "sources: use the graph smoother (--solver graph or auto)")
    if use_batch and solver != "graph":
        batched = _smooth_batched(epochs, stamps, receiver, k, prior, Weighting(weighting),
                                  initial_poses, max_iterations, pose_covariances,
                                  relative_tolerance, measured, weights_mu, initial_velocities,
                                  held_out_poses, level_floor)
        if consider is None or not pose_covariances:
            return batched
        from qada_gtsam.smoothing.batch_smoother import BatchProblem, parameter_sensitivities

        problem = BatchProblem(epochs, stamps, receiver, consider.selection.fixed, prior,
                               Weighting(weighting), weights_mu, level_floor)
        return _with_consider(batched, consider, parameter_sensitivities(
            problem, batched.poses, batched.velocities, consider.selection.estimated))
    starts = (list(initial_poses) if initial_poses is not None
              else _initial_poses(epochs, k, receiver, Robust(robust)))
    for index, (epoch, pose) in enumerate(zip(epochs, starts, strict=True)):
        values.insert(factory.initial_values(index, pose))
        if initial_velocities is not None and isinstance(prior, ConstantVelocityPrior):
            values.update(velocity_key(index), np.asarray(initial_velocities[index], float))
        dt = (stamps[index] - stamps[index - 1]) * 1e-9 if index > 0 else None
        graph.push_back(factory.factors(index, epoch, dt,
                                        None if weights_mu is None else weights_mu[index]))
        if level_floor is not None:
            graph.add(level_floor.factor(pose_key(index)))
    if variables is not None:
        new_values, priors = variables.new_variables(epochs, starts, k, values)
        values.insert(new_values)
        graph.push_back(priors)
    report = levenberg_marquardt(graph, values, max_iterations=max_iterations,
                                 relative_tolerance=relative_tolerance)
    poses = [report.values.atPose3(pose_key(index)) for index in range(len(epochs))]
    velocities = None
    if isinstance(prior, ConstantVelocityPrior):
        velocities = np.array([report.values.atVector(velocity_key(index))
                               for index in range(len(epochs))])
    marginals = (_marginals(graph, report.values, variable, selection.names)
                 if variable or pose_covariances or variables is not None else None)
    gains = None
    if variables is not None:
        gains = variables.read(report.values, np.concatenate([e.led_ids for e in epochs]),
                               marginals)
    covariances = None
    if pose_covariances:
        covariances = [None if marginals is None else marginals.marginalCovariance(pose_key(index))
                       for index in range(len(epochs))]
    if not variable:
        fixed = TrajectoryEstimate(stamps, poses, measured, report.iterations, report.final_cost,
                                   report.converged, report.reason, Intrinsics.from_vector(k),
                                   velocities=velocities, pose_covariances=covariances,
                                   gains=gains)
        if consider is None or covariances is None:
            return fixed
        considered = EpochFactors(receiver, consider.selection.fixed, prior, Weighting(weighting),
                                  Robust(robust), True, variables,
                                  consider.selection if variables is None else None)
        return _with_consider(fixed, consider, graph_smoother_sensitivities(
            considered, epochs, stamps, graph, report.values, consider, variables is not None))
    vector = report.values.atVector(INTRINSICS_KEY)
    converged, reason = report.converged, report.reason
    if vector[2] <= 0:
        converged, reason = False, "diverged: the aperture height became non-positive"
    names = selection.names if variables is None else list(PARAMETER_NAMES[:vector.size])
    estimate = (selection.intrinsics(vector) if variables is None
                else Intrinsics(float(vector[0]), float(vector[1]), float(abs(vector[2])) or 1e-12))
    covariance = (np.diag(np.full(vector.size, np.inf)) if marginals is None
                  else marginals.marginalCovariance(INTRINSICS_KEY))
    conditional = None
    if conditional_covariances and marginals is not None:
        held = _marginals(graph, report.values, True, names,
                          sigmas=_HELD_FIXED_RELATIVE_STD * np.sqrt(np.diag(covariance)))
        conditional = [None if held is None else held.marginalCovariance(pose_key(index))
                       for index in range(len(epochs))]
    trade = None
    if intrinsics_mode == "free" and "h" in names and marginals is not None:
        trade = height_distance_trade(epochs, poses, graph_sensitivities(
            graph.linearize(report.values), INTRINSICS_KEY,
            [pose_key(index) for index in range(len(epochs))], vector.size
        )[:, :, names.index("h")], estimate.h)
    return TrajectoryEstimate(stamps, poses, measured, report.iterations, report.final_cost,
                              converged, reason, estimate, covariance,
                              observability_of(covariance, estimate, receiver.aperture_radius,
                                               names, height_distance=trade),
                              velocities, covariances, gains, model.value, conditional)


SOLVERS = ("auto", "batched", "graph")


def _with_consider(estimate: TrajectoryEstimate, consider: ParameterUncertainty,
                   sensitivities: NDArray[np.float64]) -> TrajectoryEstimate:
    """``estimate`` with its pose covariances ``C + S P S^T`` (the ``C`` kept as the
    conditional ones) and the sensitivities ``S``."""
    return replace(estimate,
                   pose_covariances=with_consider(estimate.pose_covariances, sensitivities,
                                                  consider.covariance),
                   conditional_pose_covariances=list(estimate.pose_covariances),
                   parameter_sensitivities=sensitivities)


def batchable(epochs: Sequence[EpochObservation], intrinsics_mode: str, prior: MotionPrior,
              robust: Robust | str, measurement: Measurement | str) -> bool:
    """Whether the batched smoother solves this problem (its module docstring)."""
    return (intrinsics_mode == "fixed" and isinstance(prior, ConstantVelocityPrior)
            and Robust(robust) is Robust.NONE and Measurement(measurement) is Measurement.NORMDIFF
            and not any_luminaires(epochs))


def _smooth_batched(epochs: list[EpochObservation], stamps: NDArray[np.int64],
                    receiver: ReceiverSpec, k: NDArray[np.float64], prior: ConstantVelocityPrior,
                    weighting: Weighting, initial_poses: Sequence[gtsam.Pose3] | None,
                    max_iterations: int, pose_covariances: bool,
                    relative_tolerance: float, measured: NDArray[np.bool_],
                    weights_mu: Sequence[NDArray[np.float64] | None] | None = None,
                    initial_velocities: NDArray[np.float64] | None = None,
                    held_out: bool = False,
                    level_floor: LevelFloor | None = None) -> TrajectoryEstimate:
    from qada_gtsam.smoothing.batch_smoother import BatchProblem, batch_start, solve_batched

    intrinsics = Intrinsics.from_vector(k)
    starts = None
    if initial_poses is not None:
        starts = list(initial_poses)
    elif len(epochs) >= COARSE_START_EPOCHS:  # the velocities come with the states
        starts = coarse_start(epochs, stamps, receiver, intrinsics, prior, weighting,
                              level_floor=level_floor)
    if starts is None:
        starts = batch_start(epochs, receiver, intrinsics, stamps)
    solution = solve_batched(BatchProblem(epochs, stamps, receiver, k, prior, weighting,
                                          weights_mu, level_floor), starts,
                             max_iterations=max_iterations, covariances=pose_covariances,
                             relative_tolerance=relative_tolerance,
                             velocities=initial_velocities, held_out=held_out)
    return TrajectoryEstimate(stamps, solution.poses, measured, solution.iterations,
                              solution.final_cost, solution.converged, solution.reason,
                              intrinsics, velocities=solution.velocities,
                              pose_covariances=None if solution.pose_covariances is None
                              else list(solution.pose_covariances),  # views of one array
                              held_out_poses=solution.held_out_poses)


#: Standard deviation (m) of the weak prior that keeps the marginal of an unobservable intrinsic
#: computable: it shows as about this value (a third of h: flagged), while an observable h with a
#: std of 15 um moves by less than 0.03%. GTSAM's elimination rejected 0.1 m as indeterminate.
_MARGINAL_REGULARIZER_M = 1e-3
#: The same for a quadrant gain (unitless): 100%, against the 0.1-0.2% std of a bench calibration.
_MARGINAL_REGULARIZER_GAIN = 1.0
#: Prior std, relative to their marginal std, that holds the intrinsics at their estimate for the
#: conditional pose covariances.
_HELD_FIXED_RELATIVE_STD = 1e-4


def _marginals(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
               intrinsics_variable: bool, names: Sequence[str] = PARAMETER_NAMES[:3], *,
               sigmas: NDArray[np.float64] | None = None) -> gtsam.Marginals | None:
    """Marginals at the solution (None if GTSAM finds the system indeterminate).

    An unobservable intrinsic (h without orientation change) would make the elimination
    indeterminate; a weak prior on the intrinsics keeps it finite, and the diagnostic then reports
    that intrinsic as poorly observable. The graph is linearized here, once: GTSAM's own
    ``Marginals(NonlinearFactorGraph, ...)`` would hand each Python factor a copy of all values.
    """
    regularized = gtsam.NonlinearFactorGraph(graph)
    if intrinsics_variable:
        vector = values.atVector(INTRINSICS_KEY)
        if sigmas is None:
            sigmas = np.array([_MARGINAL_REGULARIZER_M if PARAMETERS_BY_NAME[name].unit == "m"
                               else _MARGINAL_REGULARIZER_GAIN for name in names])[:vector.size]
        regularized.add(gtsam.PriorFactorVector(INTRINSICS_KEY, vector,
                                                gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
    try:
        return gtsam.Marginals(regularized.linearize(values), values)
    except RuntimeError:  # gtsam.IndeterminateSystemException
        return None
