"""Calibrate from, and track, a logged receiver: the library side of ``qada calibrate`` and
``qada track`` (the commands only read files, call these and write).

Calibration of a log: ``bench`` treats every epoch as an unknown pose and estimates them with
the intrinsics (:func:`~qada_gtsam.calibration.bench.calibrate`, the paper's method, weighted);
``moving`` smooths the whole log with a shared intrinsics variable and a motion prior
(:func:`~qada_gtsam.smoothing.trajectory.smooth_trajectory`, ``intrinsics_mode="free"``).
``auto`` picks ``moving`` for a log of at least :data:`MOVING_MIN_EPOCHS` epochs sampled faster
than 1 Hz, else ``bench``. ``model="as-built"`` estimates the quadrant gains and the dead cross
too (:class:`~qada_gtsam.intrinsics.ReceiverModel`). Both commands report the fit test
(:mod:`~qada_gtsam.assessment.fit_test`) at the log's noise level: :func:`calibration_fit` and
:func:`track_fit`, a step of its own after the estimate (``with_fit=False`` leaves it out), so
that a command writes its outputs before any diagnostic runs.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace

import gtsam
import numpy as np
from numpy.typing import NDArray

from qada_gtsam.assessment.consider import (
    ParameterUncertainty,
    conditional_covariances,
    epoch_sensitivities,
    with_consider,
)
from qada_gtsam.assessment.fit_test import FitTest, residual_fit
from qada_gtsam.assessment.observability import Observability
from qada_gtsam.calibration.bench import calibrate, implausible_intrinsics
from qada_gtsam.calibration.bias import self_calibration_bias
from qada_gtsam.calibration.parameter_prior import ParameterPrior
from qada_gtsam.config import ReceiverSpec
from qada_gtsam.factors.motion import MotionPrior
from qada_gtsam.graphs.rss_graph import GainEstimate, Measurement, RssSettings, parse_choice
from qada_gtsam.imu.spec import ImuSpec
from qada_gtsam.intrinsics import Intrinsics, ParameterSelection, ReceiverModel, full_covariance
from qada_gtsam.model.observation import normdiff_whitener
from qada_gtsam.model.spot_model import differences_of_areas, predict_areas
from qada_gtsam.online.ekf import GATE_ALPHA, run_ekf
from qada_gtsam.online.graph_tracker import track_online
from qada_gtsam.per_epoch.epoch_gate import gated_epoch_poses
from qada_gtsam.per_epoch.estimate import estimate_poses
from qada_gtsam.rss_log import ImuTrack, LogEpochs, PoseTrack
from qada_gtsam.smoothing.trajectory import SELF_CALIBRATION_PRIOR, SOLVERS, smooth_trajectory

TRACK_MODES = ("epoch", "smooth", "isam2", "fixed-lag", "ekf")
CALIBRATION_KINDS = ("auto", "bench", "moving")
MOVING_MIN_EPOCHS = 50


@dataclass(frozen=True)
class CalibrationResiduals:
    """Whitened residuals ``W_j (t_j - mu_j)`` of every used observation at the solution.

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (M,)
    led_ids : ndarray of int64, shape (M,)
    whitened : ndarray, shape (M, 2)
        Unitless; about standard normal when the noise level is right.
    spots : ndarray, shape (M, 2)
        Predicted spot centres on the QPD, m.
    quadrant : ndarray, shape (M, 4)
        Per-quadrant residual of the RSS shares, ``(y_i / sum y - a_i / sum a) sqrt(xi)``
        (``a`` the model's effective areas): unit-scale noise; a model error shows as structure
        against the spot position.
    """

    stamps_ns: NDArray[np.int64]
    led_ids: NDArray[np.int64]
    whitened: NDArray[np.float64]
    spots: NDArray[np.float64] | None = None
    quadrant: NDArray[np.float64] | None = None


def calibration_residuals(data: LogEpochs, indices: list[int], poses: list[gtsam.Pose3],
                          intrinsics: Intrinsics, receiver: ReceiverSpec) -> CalibrationResiduals:
    """Residuals of the epochs ``indices`` at ``poses`` (one per index) and ``intrinsics``."""
    stamps, ids, rows, spots, shares = [], [], [], [], []
    for index, pose in zip(indices, poses, strict=True):
        epoch = data.epochs[index]
        if len(epoch) == 0:
            continue
        areas = predict_areas(pose.rotation().matrix(), np.asarray(pose.translation()),
                              epoch.led_positions, intrinsics.model_vector(),
                              receiver.aperture_radius, luminaires=epoch.luminaires)
        mu = differences_of_areas(areas.areas)[0]  # the model's mu (eq. 21 for an ideal one)
        whitener = normdiff_whitener(epoch.t, epoch.snr, receiver.noise_correlation)
        rows.append(np.einsum("nij,nj->ni", whitener, epoch.t - mu))
        ids.append(epoch.led_ids)
        stamps.append(np.full(len(epoch), data.stamps_ns[index], dtype=np.int64))
        spots.append(areas.spots)
        if epoch.raw is not None:
            observed = epoch.raw.rss / epoch.raw.rss.sum(axis=1, keepdims=True)
            predicted = areas.areas / areas.areas.sum(axis=1, keepdims=True)
            shares.append((observed - predicted) * np.sqrt(epoch.snr)[:, None])
        else:
            shares.append(np.full((len(epoch), 4), np.nan))
    if not rows:
        return CalibrationResiduals(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)),
                                    np.zeros((0, 2)), np.zeros((0, 4)))
    return CalibrationResiduals(np.concatenate(stamps), np.concatenate(ids), np.vstack(rows),
                                np.vstack(spots), np.vstack(shares))


@dataclass(frozen=True)
class LogCalibration:
    """Intrinsics estimated from a log, with their covariance and diagnostic.

    ``poses``, ``used_epochs``, ``fit_covariances`` and ``fitted_intrinsics`` are what
    :func:`calibration_fit` needs (not serialised): the solution's poses, the log's epochs they
    belong to, for a moving log their covariances with the shared parameters held fixed, and the
    intrinsics they were solved with when ``intrinsics`` differs from them. For a moving log
    ``bias_correction`` is what was added to the estimate to remove its nonlinearity bias (by
    name, in the parameters' units; :mod:`~qada_gtsam.calibration.bias`).
    """

    kind: str
    intrinsics: Intrinsics
    covariance: NDArray[np.float64]
    observability: Observability
    converged: bool
    reason: str
    iterations: int
    epochs_used: int
    residuals: CalibrationResiduals
    measurement: str = "normdiff"
    gains: GainEstimate | None = None
    model: str = ReceiverModel.PAPER.value
    fit: FitTest | None = None
    poses: tuple[gtsam.Pose3, ...] = ()
    used_epochs: tuple[int, ...] = ()
    fit_covariances: tuple[NDArray[np.float64] | None, ...] | None = None
    bias_correction: dict[str, float] | None = None
    fitted_intrinsics: Intrinsics | None = None

    def to_dict(self) -> dict:
        return {"kind": self.kind, "measurement": self.measurement, "model": self.model,
                "bias_correction": self.bias_correction,
                "gains": None if self.gains is None else self.gains.to_dict(),
                "intrinsics": self.intrinsics.to_dict(),
                "parameters": self.intrinsics.parameters_dict(),
                "parameter_names": list(self.observability.names),
                "covariance": self.covariance.tolist(),
                "covariance_m2": self.covariance[:3, :3].tolist(),
                "fit": None if self.fit is None else self.fit.to_dict(),
                "observability": self.observability.to_dict(), "converged": self.converged,
                "reason": self.reason, "iterations": self.iterations,
                "epochs_used": self.epochs_used,
                "whitened_residual_rms": float(np.sqrt(np.mean(self.residuals.whitened**2)))
                if self.residuals.whitened.size else None}


def calibrated_receiver(design: ReceiverSpec, calibration: LogCalibration) -> ReceiverSpec:
    """The receiver file ``qada calibrate`` writes: ``design`` with the estimate and its
    covariance (3x3 ``intrinsics_covariance`` for the paper's model; for the as-built one the
    7x7 ``parameter_covariance``, zero rows for what it held)."""
    if calibration.model == ReceiverModel.PAPER.value:
        return design.with_intrinsics(calibration.intrinsics, calibration.covariance)
    return design.with_intrinsics(calibration.intrinsics, parameter_covariance=full_covariance(
        calibration.observability.names, calibration.covariance))


def with_log_noise_level(data: LogEpochs) -> LogEpochs:
    """The log's epochs at its dark-quadrant noise level when the receiver file states none.

    The smoother, the online trackers and the EKF need an absolute level (their motion prior has
    units); without one they estimate it from per-epoch fits, whose variance factor absorbs any
    model error and which the fit test would not share (its leverage would then be off by the
    ratio of the two levels: chi2/dof 0.82 was seen on an ideal receiver). The dark quadrants'
    level, estimated from thousands of readings that no model enters, serves both.
    """
    level = data.noise_level
    if level is None or level.readings is None or all(e.noise_known for e in data.epochs):
        return data
    return replace(data, epochs=[epoch.with_noise_std(level.std) for epoch in data.epochs])


def calibration_kind(data: LogEpochs, kind: str = "auto") -> str:
    """The calibration a log gets (module docstring)."""
    if kind not in CALIBRATION_KINDS:
        raise ValueError(f"kind must be one of {CALIBRATION_KINDS}, got {kind!r}")
    if kind != "auto":
        return kind
    steady = data.stamps_ns.size >= MOVING_MIN_EPOCHS and np.median(np.diff(data.stamps_ns)) < 1e9
    return "moving" if steady else "bench"


def calibrate_log(data: LogEpochs, receiver: ReceiverSpec, *, kind: str = "auto",
                  weighting: str = "sigma", measurement: Measurement | str = Measurement.NORMDIFF,
                  rss: RssSettings | None = None,
                  model: ReceiverModel | str = ReceiverModel.PAPER,
                  parameter_prior: ParameterPrior | None = None,
                  with_fit: bool = True) -> LogCalibration:
    """Estimate the intrinsics from a log; ``receiver`` holds the design values they start from.

    ``model`` chooses the parameters (``as-built``: the quadrant gains and the dead cross too,
    with an optional ``parameter_prior``); the result carries the fit test unless
    ``with_fit=False`` (then :func:`calibration_fit` computes it, after the outputs are written).

    ``measurement="rss"`` estimates one gain per LED with them (``rss`` its options); the result
    then holds the gains, and the residuals stay the normalized differences' (a diagnostic).
    """
    kind = calibration_kind(data, kind)
    measurement = check_measurement(measurement)
    model = parse_choice(ReceiverModel, model, "--model")
    if kind == "bench":
        result = calibrate(data.epochs, receiver, weighting=weighting, measurement=measurement,
                           rss=rss, led_map=data.led_map, model=model,
                           parameter_prior=parameter_prior, fit_noise=data.noise_level,
                           fit_test=False)
        residuals = calibration_residuals(data, result.used_epochs, result.poses,
                                          result.intrinsics, receiver)
        calibration = LogCalibration(kind, result.intrinsics, result.covariance,
                                     result.observability, result.converged, result.reason,
                                     result.iterations, len(result.used_epochs), residuals,
                                     measurement.value, result.gains, model.value,
                                     poses=tuple(result.poses),
                                     used_epochs=tuple(result.used_epochs))
        return (replace(calibration, fit=_calibration_fit(data, receiver, calibration))
                if with_fit else calibration)
    if parameter_prior is not None:
        raise ValueError("parameter priors serve the bench calibration (--kind bench)")
    data = with_log_noise_level(data)
    result = smooth_trajectory(data.epochs, data.stamps_ns, receiver, intrinsics_mode="free",
                               prior=SELF_CALIBRATION_PRIOR, weighting=weighting,
                               measurement=measurement, rss=rss, led_map=data.led_map,
                               model=model, conditional_covariances=True)
    residuals = calibration_residuals(data, list(range(len(data.epochs))), result.poses,
                                      result.intrinsics, receiver)
    covariances = result.conditional_pose_covariances
    implausible = implausible_intrinsics(result.intrinsics.as_vector(), receiver,
                                         receiver.intrinsics)
    if result.converged and implausible is not None:  # ran off along the weak direction
        result = replace(result, converged=False, reason=implausible)
    intrinsics, correction = result.intrinsics, None
    if (measurement is Measurement.NORMDIFF and result.converged
            and not result.observability.poorly_observable):
        bias = self_calibration_bias(data.epochs, data.stamps_ns, receiver, result,
                                     SELF_CALIBRATION_PRIOR, weighting=weighting, model=model)
        selection = ParameterSelection.of(result.intrinsics, model)
        intrinsics = selection.intrinsics(selection.start() - bias)
        correction = dict(zip(result.observability.names, (-bias).tolist(), strict=True))
    calibration = LogCalibration(kind, intrinsics, result.intrinsics_covariance,
                                 result.observability, result.converged, result.reason,
                                 result.iterations, int(result.measured.sum()), residuals,
                                 measurement.value, result.gains, result.model,
                                 poses=tuple(result.poses),
                                 used_epochs=tuple(range(len(data.epochs))),
                                 fit_covariances=None if covariances is None
                                 else tuple(covariances),
                                 bias_correction=correction,
                                 fitted_intrinsics=result.intrinsics)
    return (replace(calibration, fit=_calibration_fit(data, receiver, calibration))
            if with_fit else calibration)


def calibration_fit(data: LogEpochs, receiver: ReceiverSpec,
                    calibration: LogCalibration) -> FitTest:
    """The fit test of a calibration of ``data`` (:func:`calibrate_log` with the same log and
    receiver file), computed on its own: the commands run it after writing the receiver file.

    Parameters
    ----------
    data : LogEpochs
        The log the calibration was estimated from.
    receiver : ReceiverSpec
        The receiver file it started from.
    calibration : LogCalibration

    Returns
    -------
    FitTest
    """
    if calibration.kind == "moving":
        data = with_log_noise_level(data)
    return _calibration_fit(data, receiver, calibration)


def _calibration_fit(data: LogEpochs, receiver: ReceiverSpec,
                     calibration: LogCalibration) -> FitTest:
    """:func:`calibration_fit` on the epochs the estimate used (a moving log's already at its
    noise level)."""
    names = calibration.observability.names
    epochs = [data.epochs[index] for index in calibration.used_epochs]
    if calibration.kind == "bench":  # every pose and every estimated parameter fitted
        return residual_fit(epochs, list(calibration.poses), None, calibration.intrinsics,
                            names, receiver.aperture_radius, receiver.noise_correlation,
                            data.noise_level,
                            parameters=6 * len(calibration.poses) + len(names))
    # The leverage with the intrinsics held fixed, plus one per shared parameter: freeing them
    # adds their number to the trace of the hat matrix (the poses' own marginals carry the shared
    # parameters' uncertainty and would count them once per epoch).
    return residual_fit(epochs, list(calibration.poses),
                        None if calibration.fit_covariances is None
                        else list(calibration.fit_covariances),
                        calibration.fitted_intrinsics or calibration.intrinsics, names,
                        receiver.aperture_radius, receiver.noise_correlation, data.noise_level,
                        parameters=len(names))


@dataclass(frozen=True)
class Latency:
    """Per-epoch update time of a streaming tracker (ms), where a long log shows any growth.

    Attributes
    ----------
    median, p99 : float
        Over every tracked epoch.
    first_minute_median, last_minute_median : float
        Over the epochs of the log's first and last 60 s (they overlap on a log shorter than
        2 minutes).
    cpu : Latency, optional
        The same of the updates' CPU time (:mod:`~qada_gtsam.online.update_clock`): the
        tracker's own cost, which another job on the machine does not lengthen.
    """

    median: float
    p99: float
    first_minute_median: float
    last_minute_median: float
    cpu: Latency | None = None

    @classmethod
    def of(cls, stamps_ns: NDArray[np.int64], ms_per_epoch: NDArray[np.float64],
           cpu_ms_per_epoch: NDArray[np.float64] | None = None) -> Latency | None:
        """From update times aligned with ``stamps_ns`` (NaN where an epoch had no update),
        wall and, when given, CPU."""
        tracked = np.isfinite(ms_per_epoch)
        if not tracked.any():
            return None
        seconds = (stamps_ns - stamps_ns[0]) * 1e-9
        first = tracked & (seconds <= LATENCY_WINDOW_S)
        last = tracked & (seconds >= seconds[-1] - LATENCY_WINDOW_S)
        cpu = None if cpu_ms_per_epoch is None else cls.of(stamps_ns, cpu_ms_per_epoch)
        return cls(float(np.median(ms_per_epoch[tracked])),
                   float(np.percentile(ms_per_epoch[tracked], 99)),
                   float(np.median(ms_per_epoch[first])), float(np.median(ms_per_epoch[last])),
                   cpu)

    def to_dict(self) -> dict:
        return asdict(self)


#: Length of the first and last windows of :class:`Latency`, s.
LATENCY_WINDOW_S = 60.0


@dataclass(frozen=True)
class LogTrack:
    """Poses of a log's epochs from one tracking mode.

    Attributes
    ----------
    mode : str
    stamps_ns : ndarray of int64, shape (K,)
        Every epoch of the log.
    poses : list of gtsam.Pose3 or None
        ``None`` where the mode gives no pose (per-epoch failures, before the trackers start).
    covariances : list of ndarray (6, 6) or None
        In GTSAM's tangent ``[omega, v]`` at each pose.
    seconds : float
        Wall time of the estimation.
    fit : FitTest, optional
        Goodness of fit of the normalized differences at the poses.
    latency : Latency, optional
        Per-epoch update times of the streaming modes (isam2, fixed-lag, ekf).
    warnings : tuple of str
        What the user should know about the run (one line each).
    dark_rule_dropped : int
        LED observations left out as too close to the importer's dark rule at a reference pose
        (:mod:`~qada_gtsam.assessment.dark_rule`).
    withheld : int
        Epochs whose pose was not reported because it failed a consistency test (the per-epoch
        estimator, :mod:`~qada_gtsam.per_epoch.epoch_gate`) or the tracker had diverged.
    ambiguous : int
        Per-epoch poses with a second minimum, reported with a covariance covering it.
    start_waited : int
        Epochs an online tracker did not start at because their pose could not be trusted
        (:mod:`~qada_gtsam.per_epoch.start_gate`).
    considered : tuple of str
        The receiver file's parameters whose covariance the poses' covariances carry (the
        consider form, :mod:`~qada_gtsam.assessment.consider`); empty when it states none or
        the parameters were given as exact.
    conditional_covariances : list of ndarray (6, 6) or None, optional
        The poses' covariances with the parameters held exact (the ``C`` of ``C + S P S^T``):
        the fit test's leverage. ``None`` when they equal :attr:`covariances`.
    """

    mode: str
    stamps_ns: NDArray[np.int64]
    poses: list[gtsam.Pose3 | None]
    covariances: list[NDArray[np.float64] | None]
    seconds: float
    fit: FitTest | None = None
    latency: Latency | None = None
    warnings: tuple[str, ...] = ()
    dark_rule_dropped: int = 0
    withheld: int = 0
    ambiguous: int = 0
    start_waited: int = 0
    considered: tuple[str, ...] = ()
    conditional_covariances: list[NDArray[np.float64] | None] | None = None

    @property
    def coverage(self) -> float:
        """Fraction of epochs with a pose."""
        return float(np.mean([pose is not None for pose in self.poses]))

    def track(self) -> PoseTrack:
        """The epochs with a pose as a :class:`PoseTrack`."""
        kept = [index for index, pose in enumerate(self.poses) if pose is not None]
        return PoseTrack(self.stamps_ns[kept],
                         np.array([self.poses[i].rotation().matrix() for i in kept]).reshape(-1, 3, 3),
                         np.array([np.asarray(self.poses[i].translation()) for i in kept]).reshape(-1, 3))

    def kept_covariances(self) -> list[NDArray[np.float64] | None]:
        """Covariances of the epochs with a pose (aligned with :meth:`track`)."""
        return [c for pose, c in zip(self.poses, self.covariances, strict=True) if pose is not None]


def check_measurement(measurement: str, mode: str | None = None) -> Measurement:
    """The measurement, refused when unknown or when ``mode`` (a tracking mode) cannot use it."""
    parsed = parse_choice(Measurement, measurement, "--measurement")
    if mode is not None and mode not in TRACK_MODES:
        raise ValueError(f"mode must be one of {TRACK_MODES}, got {mode!r}")
    if parsed is Measurement.RSS and mode == "ekf":
        raise ValueError("the EKF tracks normalized differences only (its state has no LED "
                         "gains): use --mode isam2 or fixed-lag to stream the raw RSS")
    return parsed


def check_solver(solver: str, mode: str, robust: str = "none",
                 measurement: str = "normdiff") -> str:
    """``solver`` if it names a smoother (:data:`~qada_gtsam.smoothing.trajectory.SOLVERS`)
    that can run with these options, else a ``ValueError`` saying so (before any work)."""
    if solver not in SOLVERS:
        raise ValueError(f"--solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    if solver != "auto" and mode != "smooth":
        raise ValueError(f"--solver chooses the smoother of --mode smooth, not of {mode}")
    if solver == "batched" and (robust != "none" or measurement != "normdiff"):
        raise ValueError("--solver batched takes neither --robust nor --measurement rss: "
                         "use --solver graph or auto")
    return solver


def epoch_gate_applies(epochs, weighting: str, robust: str, measurement: Measurement) -> bool:
    """Whether ``--mode epoch`` reports the gated estimate
    (:func:`~qada_gtsam.per_epoch.epoch_gate.gated_epoch_poses`: reweighted, tested, second
    minima covered): sigma weighting, normalized differences, no robust loss (whose exclusion
    runs its own test), point sources. Elsewhere it reports the per-epoch estimate
    (:func:`~qada_gtsam.per_epoch.estimate.estimate_poses`) where it is a good pose."""
    return (weighting == "sigma" and measurement is Measurement.NORMDIFF and robust == "none"
            and all(epoch.luminaires is None for epoch in epochs))


def track_log(data: LogEpochs, receiver: ReceiverSpec, *, mode: str = "smooth",
              intrinsics: Intrinsics | None = None, weighting: str = "sigma",
              prior: MotionPrior | None = None, lag_s: float = 1.0,
              robust: str = "none", measurement: Measurement | str = Measurement.NORMDIFF,
              rss: RssSettings | None = None, solver: str = "auto",
              with_fit: bool = True) -> LogTrack:
    """Poses of every epoch of a log with ``mode`` (one of :data:`TRACK_MODES`).

    ``robust`` (``huber`` or ``cauchy``) is the per-LED loss of the factors and of the per-epoch
    estimator, which then runs its outlier test and drops flagged epochs; for the EKF it turns on
    innovation gating (:data:`~qada_gtsam.online.ekf.GATE_ALPHA`). ``measurement="rss"``
    uses the raw RSS with LED gain variables (shared by the whole log in smooth, isam2 and
    fixed-lag; per epoch in epoch mode); the EKF has no gains in its state and refuses it.
    ``solver`` chooses the smoother of ``smooth`` (:func:`smooth_trajectory`). The result
    carries the fit test unless ``with_fit=False`` (then :func:`track_fit` computes it).

    Unless ``intrinsics`` are given (then taken as exact), the receiver file's parameter
    covariance (``parameter_covariance``, else ``intrinsics_covariance``) enters every pose's
    covariance as a nuisance parameter held at the file's values: ``C + S P S^T`` with
    ``S = d(pose) / d(theta)`` (:mod:`~qada_gtsam.assessment.consider`; the Schmidt-Kalman
    filter in ``ekf``). The fit test's leverage takes the ``C``.
    """
    measurement = check_measurement(measurement, mode)
    rss = replace(rss or RssSettings(), robust=robust) if robust != "none" else rss
    measured = {"measurement": measurement, "rss": rss, "led_map": data.led_map}
    data = with_log_noise_level(data)
    stamps = data.stamps_ns
    uncertainty = None if intrinsics is not None else ParameterUncertainty.of(receiver)
    warnings: list[str] = []
    if (uncertainty is not None and mode == "epoch"
            and measurement is Measurement.RSS):  # its per-epoch LED gains: no S here
        warnings.append("--mode epoch with --measurement rss: the poses' covariances do not "
                        "carry the receiver file's parameter covariance (the other modes do)")
        uncertainty = None
    if (uncertainty is not None and measurement is Measurement.RSS
            and (uncertainty.selection.fixed.size != 3
                 or tuple(uncertainty.selection.estimated) != (0, 1, 2))):
        warnings.append("--measurement rss carries a 3x3 covariance of um, vm, h only: the "
                        "poses' covariances do not carry this receiver file's")
        uncertainty = None
    start = time.perf_counter()
    latency, counts, sensitivities, conditional = None, {}, None, None
    if mode == "epoch" and epoch_gate_applies(data.epochs, weighting, robust, measurement):
        gated = gated_epoch_poses(data.epochs, stamps, receiver, intrinsics)
        poses, covariances = gated.poses, gated.covariances
        counts = {"withheld": gated.withheld, "ambiguous": gated.ambiguous,
                  "dark_rule_dropped": gated.dark_rule_dropped}
    elif mode == "epoch":
        results = estimate_poses(data.epochs, receiver, intrinsics=intrinsics,
                                 weighting=weighting, robust=robust, **measured)
        poses = [r.world_T_rx if r.ok else None for r in results]
        covariances = [r.covariance if r.ok else None for r in results]
    elif mode == "smooth":
        result = smooth_trajectory(data.epochs, stamps, receiver, intrinsics=intrinsics,
                                   prior=prior, weighting=weighting, robust=robust,
                                   pose_covariances=True, solver=solver, consider=uncertainty,
                                   **measured)
        poses, covariances = list(result.poses), list(result.pose_covariances)
        counts = {"dark_rule_dropped": result.dark_rule_dropped}
        conditional = result.conditional_pose_covariances
    elif mode == "ekf":
        result = run_ekf(data.epochs, stamps, receiver, intrinsics=intrinsics,
                         gate_alpha=GATE_ALPHA if robust != "none" else None,
                         consider=uncertainty)
        poses, covariances = list(result.poses), list(result.covariances)
        sensitivities = result.parameter_sensitivities
        latency = Latency.of(stamps, result.ms_per_epoch, result.cpu_ms_per_epoch)
        counts = {"dark_rule_dropped": result.dark_rule_dropped,
                  "start_waited": result.start_waited}
    else:
        result = track_online(data.epochs, stamps, receiver, mode=mode, lag_s=lag_s,
                              intrinsics=intrinsics, prior=prior, weighting=weighting,
                              robust=robust, covariances=True, consider=uncertainty,
                              **measured)
        poses, covariances = list(result.online_poses), list(result.online_covariances)
        sensitivities = result.parameter_sensitivities
        latency = Latency.of(stamps, result.ms_per_epoch, result.cpu_ms_per_epoch)
        counts = {"dark_rule_dropped": result.dark_rule_dropped,
                  "withheld": result.flagged_epochs, "start_waited": result.start_waited}
    if mode == "epoch" and uncertainty is not None:  # per epoch: C + S P S^T
        conditional = covariances
        covariances = with_consider(covariances, epoch_sensitivities(
            data.epochs, poses, uncertainty, receiver, weighting, robust), uncertainty.covariance)
    seconds = time.perf_counter() - start
    if conditional is None:
        conditional = conditional_covariances(
            covariances, sensitivities, None if uncertainty is None else uncertainty.covariance)
    fit = _pose_fit(data, receiver, poses, conditional, intrinsics) if with_fit else None
    return LogTrack(mode, stamps, poses, covariances, seconds, fit, latency,
                    warnings=tuple(warnings),
                    considered=() if uncertainty is None else tuple(uncertainty.names),
                    conditional_covariances=conditional, **counts)


def track_fit(data: LogEpochs, receiver: ReceiverSpec, track: LogTrack, *,
              intrinsics: Intrinsics | None = None) -> FitTest:
    """The fit test of a tracked log (:func:`track_log` or :func:`track_log_inertial` with the
    same log, receiver file and ``intrinsics``), computed on its own: the commands run it after
    writing the trajectory.

    Parameters
    ----------
    data : LogEpochs
        The log that was tracked.
    receiver : ReceiverSpec
    track : LogTrack
        Its poses and covariances.
    intrinsics : Intrinsics, optional
        Those the tracker used instead of the receiver file's.

    Returns
    -------
    FitTest
    """
    return _pose_fit(with_log_noise_level(data), receiver, track.poses,
                     track.conditional_covariances or track.covariances, intrinsics)


def _pose_fit(data: LogEpochs, receiver: ReceiverSpec, poses: list[gtsam.Pose3 | None],
              covariances: list[NDArray[np.float64] | None],
              intrinsics: Intrinsics | None) -> FitTest:
    """:func:`track_fit` of a log already at its noise level."""
    return residual_fit(data.epochs, poses, covariances, intrinsics or receiver.intrinsics, [],
                        receiver.aperture_radius, receiver.noise_correlation, data.noise_level,
                        parameter_covariance=None if intrinsics is not None
                        else receiver.parameter_covariance)


def track_log_inertial(data: LogEpochs, imu: ImuTrack, receiver: ReceiverSpec, spec: ImuSpec, *,
                       mode: str = "smooth", lag_s: float = 1.0,
                       intrinsics: Intrinsics | None = None, with_fit: bool = True) -> LogTrack:
    """``qada track --imu``: the IMU replaces the motion prior. ``smooth``: the batch smoother
    with GTSAM's preintegrated IMU factors
    (:func:`~qada_gtsam.inertial.graph.smooth_inertial`); ``isam2`` and ``fixed-lag``: the
    same graph tracked online; ``ekf``: the inertial error-state EKF. Then the fit test (unless
    ``with_fit=False``). The receiver file's parameter covariance enters the poses' as in
    :func:`track_log`. The stream is validated and its integration intervals planned once,
    here. Intervals it does not cover get the constant-velocity prior (the EKF holds its state
    there; its gaps are in the validation's line), and a warning says how many; skipped IMU
    samples are counted in another."""
    from qada_gtsam.imu.validation import validate_imu
    from qada_gtsam.inertial.ekf import run_inertial_ekf
    from qada_gtsam.inertial.graph import smooth_inertial, track_online_inertial
    from qada_gtsam.inertial.preintegration import MAX_IMU_GAP_SAMPLES, imu_intervals

    if mode not in ("smooth", "isam2", "fixed-lag", "ekf"):
        raise ValueError(f"--imu serves smooth, isam2, fixed-lag and ekf, not {mode!r}")
    data = with_log_noise_level(data)
    uncertainty = None if intrinsics is not None else ParameterUncertainty.of(receiver)
    validation = validate_imu(imu, spec.update_rate, MAX_IMU_GAP_SAMPLES)
    intervals = (None if mode == "ekf"  # the EKF holds its state over a gap: no intervals
                 else imu_intervals(validation.track, spec, data.stamps_ns))
    uncovered = 0 if intervals is None else intervals.uncovered
    start = time.perf_counter()
    latency = None
    if mode == "smooth":
        result = smooth_inertial(data.epochs, data.stamps_ns, receiver, validation.track, spec,
                                 intrinsics=intrinsics, intervals=intervals,
                                 consider=uncertainty)
        poses, covariances = list(result.poses), list(result.pose_covariances)
        stopped = None if result.converged else result.reason
    elif mode == "ekf":
        result = run_inertial_ekf(data.epochs, data.stamps_ns, receiver, validation.track, spec,
                                  intrinsics=intrinsics, consider=uncertainty)
        poses, covariances, stopped = list(result.poses), list(result.covariances), None
        latency = Latency.of(data.stamps_ns, result.ms_per_epoch, result.cpu_ms_per_epoch)
    else:
        result = track_online_inertial(data.epochs, data.stamps_ns, receiver, validation.track,
                                       spec, mode=mode, lag_s=lag_s, intrinsics=intrinsics,
                                       covariances=True, intervals=intervals,
                                       consider=uncertainty)
        poses, covariances = list(result.online_poses), list(result.online_covariances)
        stopped = None
        latency = Latency.of(data.stamps_ns, result.ms_per_epoch, result.cpu_ms_per_epoch)
    seconds = time.perf_counter() - start
    conditional = conditional_covariances(
        covariances, result.parameter_sensitivities,
        None if uncertainty is None else uncertainty.covariance)
    warnings = [line for line in [validation.summary()] if line]
    if uncovered:
        warnings.append(f"the IMU stream does not cover {uncovered} of "
                        f"{len(data.epochs) - 1} intervals between epochs (a gap or the stream "
                        "stopped): they use the constant-velocity prior")
    if stopped:
        warnings.append(f"the inertial smoother stopped: {stopped}")
    fit = _pose_fit(data, receiver, poses, conditional, intrinsics) if with_fit else None
    return LogTrack(mode, data.stamps_ns, poses, covariances, seconds, fit, latency,
                    warnings=tuple(warnings), dark_rule_dropped=result.dark_rule_dropped,
                    considered=() if uncertainty is None else tuple(uncertainty.names))
