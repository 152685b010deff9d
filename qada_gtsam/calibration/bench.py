"""Self-calibration of the receiver's parameters with unknown poses (paper section 3.1, eq. 26-28).

One ``Pose3`` per epoch and one shared intrinsics variable: ``k = [um, vm, h]`` for the paper's
model, or every parameter of the set for the receiver as built (``model="as-built"``: quadrant
gains relative to quadrant 1 and the dead cross too; :mod:`qada_gtsam.intrinsics`). The LED map
fixes the gauge. Poses start from the closed-form solution with the design intrinsics, the
parameters from the design values. Feasibility (section 3.2): at least 2 poses with at least 4
usable LEDs each.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.covariance import shared_parameter_covariance
from qada_gtsam.assessment.fit_test import FitTest, residual_fit
from qada_gtsam.assessment.observability import Observability, observability_of
from qada_gtsam.calibration.parameter_prior import ParameterPrior
from qada_gtsam.config import LedMap, ReceiverSpec
from qada_gtsam.epoch import EpochObservation, NoiseLevel
from qada_gtsam.factors.normdiff import NormDiffModel, Robust, Weighting
from qada_gtsam.factors.normdiff_factors import pose_intrinsics_factor
from qada_gtsam.graphs.rss_graph import (
    GainEstimate,
    Measurement,
    RssSettings,
    RssVariables,
    noise_std_estimate,
    solve_rss_graph,
)
from qada_gtsam.graphs.solver import SolveReport, levenberg_marquardt
from qada_gtsam.intrinsics import (
    Intrinsics,
    ParameterSelection,
    ReceiverModel,
    full_covariance,
)
from qada_gtsam.model.measurement import predict_mu
from qada_gtsam.per_epoch.start import initial_pose

INTRINSICS_KEY = gtsam.symbol("k", 0)
MIN_POSES = 2
MIN_LEDS_PER_POSE = 4
#: Plausible aperture heights relative to the design value: outside, a calibration has diverged.
PLAUSIBLE_HEIGHT_RATIO = (0.5, 2.0)


def implausible_intrinsics(k: NDArray[np.float64], receiver: ReceiverSpec,
                           design: Intrinsics) -> str | None:
    """Why calibrated intrinsics ``[um, vm, h]`` cannot describe the receiver, or ``None``.

    The aperture must lie over the QPD with room for a whole spot (``|km| < r_qpd - l``) and the
    height within ``PLAUSIBLE_HEIGHT_RATIO`` of the design value; an estimate outside has wandered
    along a weakly determined direction (seen at low SNR) and is reported as a failure.
    """
    limit = receiver.qpd_radius - receiver.aperture_radius
    if np.hypot(k[0], k[1]) >= limit:
        return (f"diverged: implausible misalignment |km| = {np.hypot(k[0], k[1]) * 1e3:.2f} mm "
                f">= r_qpd - l = {limit * 1e3:.2f} mm")
    low, high = PLAUSIBLE_HEIGHT_RATIO
    if not low * design.h <= k[2] <= high * design.h:
        return (f"diverged: implausible aperture height {k[2] * 1e3:.3f} mm (design "
                f"{design.h * 1e3:.3f} mm)")
    return None


def pose_key(index: int) -> int:
    """Key of the pose of epoch ``index``."""
    return gtsam.symbol("x", index)


@dataclass(frozen=True)
class CalibrationResult:
    """Result of :func:`calibrate`.

    Attributes
    ----------
    intrinsics : Intrinsics
        Every parameter (the ones not estimated at their start values).
    covariance : ndarray, shape (E, E)
        Of the estimated parameters (``observability.names``: ``[um, vm, h]`` in m^2 for the
        paper's model, all seven of ``theta`` for the as-built one).
    poses : list of gtsam.Pose3
        ``world_T_rx`` of every used epoch.
    used_epochs : list of int
        Indices (into the input) of the epochs used; the others had too few usable LEDs.
    iterations : int
    final_cost : float
    converged : bool
    reason : str
    residual_rms : float
        RMS of the ``sigma``-whitened residual (about 1 when the noise level is right).
    variance_factor : float
        Applied to ``covariance`` when the noise level is unknown.
    observability : Observability
    measurement : str
        ``normdiff`` or ``rss``.
    gains : GainEstimate, optional
        The LED gains (and Lambertian orders) an RSS calibration estimated with the intrinsics.
    model : str
        ``paper`` or ``as-built``.
    fit : FitTest, optional
        Goodness of fit of the normalized differences (:mod:`~qada_gtsam.assessment.fit_test`).
    """

    intrinsics: Intrinsics
    covariance: NDArray[np.float64]
    poses: list[gtsam.Pose3]
    used_epochs: list[int]
    iterations: int
    final_cost: float
    converged: bool
    reason: str
    residual_rms: float
    variance_factor: float
    observability: Observability
    measurement: str = "normdiff"
    gains: GainEstimate | None = None
    model: str = ReceiverModel.PAPER.value
    fit: FitTest | None = None

    @property
    def parameter_covariance(self) -> NDArray[np.float64] | None:
        """Covariance over the whole ``theta`` (7x7, zero where not estimated), or ``None`` for
        the paper's model."""
        if self.model == ReceiverModel.PAPER.value:
            return None
        return full_covariance(self.observability.names, self.covariance)

    def to_dict(self) -> dict:
        """Plain data for YAML/JSON (poses as translation and quaternion ``[x, y, z, w]``)."""
        poses = []
        for pose in self.poses:
            q = pose.rotation().toQuaternion()
            poses.append({"translation_m": [float(v) for v in pose.translation()],
                          "quaternion_xyzw": [q.x(), q.y(), q.z(), q.w()]})
        return {"intrinsics": self.intrinsics.to_dict(), "model": self.model,
                "parameters": self.intrinsics.parameters_dict(),
                "parameter_names": list(self.observability.names),
                "covariance": self.covariance.tolist(),
                "fit": None if self.fit is None else self.fit.to_dict(),
                "poses": poses, "used_epochs": self.used_epochs, "iterations": self.iterations,
                "final_cost": self.final_cost, "converged": self.converged, "reason": self.reason,
                "residual_rms": self.residual_rms, "variance_factor": self.variance_factor,
                "observability": self.observability.to_dict(), "measurement": self.measurement,
                "gains": None if self.gains is None else self.gains.to_dict()}


def calibrate(epochs: Sequence[EpochObservation], receiver: ReceiverSpec, *,
              initial_intrinsics: Intrinsics | None = None,
              weighting: Weighting | str = Weighting.SIGMA, robust: Robust | str = Robust.NONE,
              initial_poses: Sequence[gtsam.Pose3] | None = None,
              max_iterations: int = 300, measurement: Measurement | str = Measurement.NORMDIFF,
              rss: RssSettings | None = None, led_map: LedMap | None = None,
              model: ReceiverModel | str = ReceiverModel.PAPER,
              parameter_prior: ParameterPrior | None = None,
              fit_noise: NoiseLevel | None = None, fit_test: bool = True) -> CalibrationResult:
    """Jointly estimate the intrinsics and every epoch's pose from normalized differences, or
    from the raw RSS with the LED gains.

    Parameters
    ----------
    epochs : sequence of EpochObservation
        One per pose; epochs with fewer than 4 usable LEDs are skipped (listed in the result).
    receiver : ReceiverSpec
        Aperture and noise correlation; its intrinsics are the design values unless
        ``initial_intrinsics`` is given.
    initial_intrinsics : Intrinsics, optional
        Start of ``k``.
    weighting : {"sigma", "unweighted"}
        ``unweighted`` is the paper's eq. 26.
    robust : {"none", "huber", "cauchy"}
    initial_poses : sequence of gtsam.Pose3, optional
        One per epoch; default: closed form with the initial intrinsics.
    max_iterations : int
        Weakly observable draws (flagged by the observability diagnostic) converge slowly along
        their flat direction: 100 iterations were seen not to suffice on the paper's bench at 45 dB.
    measurement : {"normdiff", "rss"}
        ``rss``: the raw quad-tuples with one gain variable per LED
        (:mod:`~qada_gtsam.graphs.rss_graph`), started from the normalized-difference
        calibration; ``weighting`` then concerns that start only.
    rss : RssSettings, optional
        Options of the RSS measurement.
    led_map : LedMap, optional
        The map, for a gain prior (``rss.gain_prior``).
    model : {"paper", "as-built"}
        Which of the receiver's parameters to estimate (:class:`~qada_gtsam.intrinsics.ReceiverModel`);
        the others stay at the values of ``initial_intrinsics`` (or the receiver's).
    parameter_prior : ParameterPrior, optional
        Gaussian priors on estimated parameters (e.g. a datasheet's gain tolerance).
    fit_noise : NoiseLevel, optional
        The noise level of the fit test when the epochs' SNRs are relative (a log's dark
        quadrants); default: the epochs' own level, if absolute.
    fit_test : bool
        Compute the fit test (``False``: the result's ``fit`` is ``None``, for a caller that
        runs it after writing its outputs).

    Raises
    ------
    ValueError
        With fewer than 2 epochs of at least 4 usable LEDs, or when no epoch can be initialized.
    """
    start = initial_intrinsics or receiver.intrinsics
    used = [index for index, epoch in enumerate(epochs) if len(epoch) >= MIN_LEDS_PER_POSE]
    if len(used) < MIN_POSES:
        counts = [len(epoch) for epoch in epochs]
        raise ValueError(f"self-calibration needs at least {MIN_POSES} poses with at least "
                         f"{MIN_LEDS_PER_POSE} usable LEDs each (paper section 3.2); usable LEDs "
                         f"per epoch: {counts}. Record more poses or bring more LEDs into view.")
    model = ReceiverModel(model)
    if model is not ReceiverModel.PAPER and Measurement(measurement) is not Measurement.NORMDIFF:
        raise ValueError("the RSS calibration estimates the paper's parameters only; use "
                         "--measurement normdiff with --model as-built")
    solve_start, iterations = start, 0
    if model is ReceiverModel.AS_BUILT and initial_poses is None:
        # Start from the paper's solution: from the ideal start LM creeps along a curved valley
        # (141 iterations seen on a 200-pose bench, against 16 + 7 this way; same minimum).
        paper = _solve(epochs, used, receiver, ParameterSelection.of(start, ReceiverModel.PAPER),
                       start, None, Weighting(weighting), Robust(robust), None, max_iterations)
        initial_poses = [None] * len(epochs)
        for slot, index in enumerate(used):
            initial_poses[index] = paper.values.atPose3(pose_key(slot))
        solve_start = paper.selection.intrinsics(paper.values.atVector(INTRINSICS_KEY))
        iterations = paper.iterations
    selection = ParameterSelection.of(solve_start, model)
    solved = _solve(epochs, used, receiver, selection, start, initial_poses, Weighting(weighting),
                    Robust(robust), parameter_prior, max_iterations)
    report = solved.report
    estimated = report.values.atVector(INTRINSICS_KEY)
    k = selection.full(estimated)
    poses = [report.values.atPose3(pose_key(slot)) for slot in range(len(used))]
    covariance, factor, rms = _intrinsics_covariance(solved.graph, report.values, solved.models,
                                                     poses, k)
    converged, reason = report.converged, report.reason
    implausible = implausible_intrinsics(k, receiver, start)
    if implausible:
        converged, reason = False, implausible
    intrinsics = selection.intrinsics(estimated)
    fit = None if not fit_test else residual_fit(
        [epochs[index] for index in used], poses, None, intrinsics, selection.names,
        receiver.aperture_radius, receiver.noise_correlation, fit_noise,
        parameters=6 * len(used) + len(selection.estimated))
    result = CalibrationResult(intrinsics, covariance, poses, used,
                               iterations + report.iterations, report.final_cost, converged,
                               reason, rms, factor,
                               observability_of(covariance, intrinsics, receiver.aperture_radius,
                                                selection.names),
                               model=model.value, fit=fit)
    if Measurement(measurement) is Measurement.NORMDIFF:
        return result
    return _refine_with_rss(result, [epochs[index] for index in used], receiver, start,
                            rss or RssSettings(), led_map, max_iterations)


@dataclass(frozen=True)
class _Solved:
    """A calibration graph and its solution (:func:`_solve`)."""

    graph: gtsam.NonlinearFactorGraph
    models: list[NormDiffModel]
    report: SolveReport
    selection: ParameterSelection

    @property
    def values(self) -> gtsam.Values:
        return self.report.values

    @property
    def iterations(self) -> int:
        return self.report.iterations


def _solve(epochs: Sequence[EpochObservation], used: list[int], receiver: ReceiverSpec,
           selection: ParameterSelection, design: Intrinsics,
           initial_poses: Sequence[gtsam.Pose3 | None] | None, weighting: Weighting,
           robust: Robust, parameter_prior: ParameterPrior | None, max_iterations: int) -> _Solved:
    """Build the calibration graph of the ``used`` epochs over ``selection`` and solve it; poses
    start from ``initial_poses`` (one per epoch) or the closed form at ``design``."""
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    values.insert(INTRINSICS_KEY, selection.start())
    if parameter_prior is not None:
        graph.add(parameter_prior.factor(INTRINSICS_KEY, selection))
    models = []
    for slot, index in enumerate(used):
        epoch = epochs[index]
        if initial_poses is not None:
            pose = initial_poses[index]
        else:
            pose, why = initial_pose(epoch, design.model_vector(), receiver.aperture_radius)
            if pose is None:
                raise ValueError(f"epoch {index}: cannot initialize its pose ({why})")
        values.insert(pose_key(slot), pose)
        model = NormDiffModel(epoch, receiver.aperture_radius, receiver.noise_correlation,
                              weighting, robust)
        models.append(model)
        graph.add(pose_intrinsics_factor(pose_key(slot), INTRINSICS_KEY, model, selection))
    report = levenberg_marquardt(graph, values, max_iterations=max_iterations)
    return _Solved(graph, models, report, selection)


def _refine_with_rss(start: CalibrationResult, epochs: list[EpochObservation],
                     receiver: ReceiverSpec, design: Intrinsics, settings: RssSettings,
                     led_map: LedMap | None, max_iterations: int) -> CalibrationResult:
    """The RSS calibration from the normalized-difference one: poses, intrinsics, log gains (and
    orders) jointly, one RSS factor per epoch; covariance from the graph's marginals."""
    noise_std = noise_std_estimate(epochs, start.variance_factor)
    if noise_std is not None:  # the gain priors weigh against the RSS at the absolute scale
        epochs = [epoch.with_noise_std(noise_std) for epoch in epochs]
    variables = RssVariables(settings, receiver, led_map=led_map)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    k = start.intrinsics.as_vector()
    values.insert(INTRINSICS_KEY, k)
    for slot, (epoch, pose) in enumerate(zip(epochs, start.poses, strict=True)):
        values.insert(pose_key(slot), pose)
        graph.add(variables.factor(epoch, pose_key(slot), intrinsics_key=INTRINSICS_KEY))
    solution = solve_rss_graph(variables, graph, values, epochs, start.poses, k, max_iterations)
    report, factor, marginals = solution.report, solution.variance_factor, solution.marginals
    k = report.values.atVector(INTRINSICS_KEY)
    covariance = (np.full((3, 3), np.inf) if marginals is None
                  else factor * marginals.marginalCovariance(INTRINSICS_KEY))
    converged, reason = report.converged, report.reason
    implausible = implausible_intrinsics(k, receiver, design)
    if implausible:
        converged, reason = False, implausible
    intrinsics = Intrinsics(float(k[0]), float(k[1]), float(abs(k[2])) or 1e-12)
    rows = sum(4 * len(epoch) for epoch in epochs)
    led_ids = np.concatenate([epoch.led_ids for epoch in epochs])
    return CalibrationResult(
        intrinsics, covariance, [report.values.atPose3(pose_key(slot)) for slot in range(len(epochs))],
        start.used_epochs, start.iterations + report.iterations, report.final_cost, converged,
        reason, float(np.sqrt(2.0 * report.final_cost / rows)), factor,
        observability_of(covariance, intrinsics, receiver.aperture_radius), Measurement.RSS.value,
        variables.read(report.values, led_ids, marginals, factor))


def _intrinsics_covariance(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                           models: list[NormDiffModel], poses: list[gtsam.Pose3],
                           k: NDArray[np.float64]) -> tuple[NDArray[np.float64], float, float]:
    """Parameter block of the weighted or sandwich covariance, the variance factor and the RMS
    of the sigma-whitened residual: per-epoch Jacobian blocks and a Schur complement, linear in
    the number of poses (:func:`shared_parameter_covariance`)."""
    pose_blocks, shared_blocks = [], []
    for index in range(graph.size()):  # one factor per epoch, keys (pose, intrinsics)
        factor = graph.at(index)
        if factor.size() != 2:  # a parameter prior: its information is the graph's business
            continue
        matrix, _ = factor.linearize(values).jacobian()
        pose_blocks.append(matrix[:, :6])
        shared_blocks.append(matrix[:, 6:])
    mus = [predict_mu(pose.rotation().matrix(), np.asarray(pose.translation()),
                      model.epoch.led_positions, k, model.aperture_radius,
                      luminaires=model.epoch.luminaires).mu
           for model, pose in zip(models, poses, strict=True)]
    covariance, factor, residual = shared_parameter_covariance(pose_blocks, shared_blocks,
                                                               models, mus)
    return covariance, factor, float(np.sqrt(np.mean(residual**2)))
